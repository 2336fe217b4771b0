"""Experiment protocols: the validated YAML schema and its schedule of set-points over time."""
