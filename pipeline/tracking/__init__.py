"""Experiment tracking: MLflow runs and callbacks, the Ray run's tracker, the model
registry, and the figures a run logs."""
