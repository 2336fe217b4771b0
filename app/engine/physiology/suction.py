"""LV suction counted per beat from a stream of patient outputs (issue 13; Simaan et al. 2009 eq. 8).

The patient kernel flags suction with the suction resistance R_k (`patient.Y_SUCTION_R_PA_S_PER_M3`,
> 0 while the cavity pressure is below the threshold and the inlet is obstructed). A beat is a
suction beat when the flag is raised in any of its steps. Pure functions over recorded arrays, so
the run metrics and the safety warning (with the beat's start time) count the same way.
"""

import numpy as np


def suction_beat_starts(new_beat: np.ndarray, suction_r: np.ndarray) -> np.ndarray:
    """Indices of the samples at which each suction beat starts.

    new_beat: per step, true in the step in which a beat started (`patient.Y_NEW_BEAT`); suction_r: per
    step, the suction resistance R_k, Pa·s/m³. Steps before the first beat start belong to a beat that
    starts at index 0.
    """
    new_beat = np.asarray(new_beat, dtype=bool)
    sucking = np.asarray(suction_r) > 0.0
    if new_beat.shape != sucking.shape:
        raise ValueError(f"new_beat and suction_r differ in shape: {new_beat.shape} vs {sucking.shape}")
    starts = np.flatnonzero(new_beat)
    if starts.size == 0 or starts[0] != 0:
        starts = np.concatenate(([0], starts))
    any_in_beat = np.logical_or.reduceat(sucking, starts) if sucking.size else np.zeros(0, dtype=bool)
    return starts[any_in_beat]


def count_suction_beats(new_beat: np.ndarray, suction_r: np.ndarray) -> int:
    """Number of beats with suction in the stream (see `suction_beat_starts`)."""
    return int(suction_beat_starts(new_beat, suction_r).size)
