"""affordgrasp: open-vocabulary, task-oriented 6-DoF grasping in clutter."""

__version__ = "0.1.0"
