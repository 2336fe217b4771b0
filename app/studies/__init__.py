"""Studies: parameter sweeps and virtual cohorts over the patient or the closed loop (study.py: the file and its
members; runner.py: running them)."""
