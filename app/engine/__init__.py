"""Numeric core: everything that runs inside the control loop (SI units, no I/O, no global state)."""
