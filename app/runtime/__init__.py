"""Run-time around the engine: the engine process, the run manager (records, recordings, events), run metrics."""
