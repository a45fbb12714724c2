"""Scene plugins (entry points ``needle_ompl.scenes``) and the shipped scenes (*.yaml)."""
