"""Run records (SQLite) and crash-safe time-series recordings of the engine's telemetry."""

PRIVATE_FILE_MODE = 0o600
"""Mode of every data file the store writes (database, recordings, latch): readable by its owner only."""
