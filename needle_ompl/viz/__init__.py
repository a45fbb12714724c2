"""Figures and viewers (matplotlib with the Agg backend; meshcat scenes)."""
