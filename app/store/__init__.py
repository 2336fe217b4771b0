"""Run records (SQLite) and crash-safe time-series recordings of the engine's telemetry."""
