"""hmcl: experiment dashboard for a hybrid mock circulatory loop (H-MCL)."""

__version__ = "0.1.0"
