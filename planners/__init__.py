"""Planner plugins (entry points ``needle_ompl.planners``): factories ``(si, problem)``."""
