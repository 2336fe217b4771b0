"""Run machinery: the step program, the engine loop, the safety supervisor, timing, telemetry and metrics."""
