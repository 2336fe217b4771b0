"""Issue 14's targets for the best controller (`mimo-ff`) on the `thesis-rig` realism: absolute error e = w − y.

Per case (protocol file in protocols/, both designs, seeds 0-4, analysis windows of `hmcl run --json`), the
bounds in mmHg on the LV e RMSE, the AO e RMSE and the LV e max (None: not bounded). With them, for every
window: each actuator saturated in at most MAX_SATURATED_FRACTION of the steps, the AO level's mean within LEVEL_BANDS_MM,
the pinch valve's std within MAX_PINCH_STD_STEPS, and e* RMSE no worse than `mimo`'s (E_STAR_SLACK). e* is the error from a controller's own reference behaviour:
G_c w for `mimo` (reference.py), w itself for `mimo-ff`, whose feedforward ẇ makes y = w the ideal closed loop;
so mimo-ff's e* is its e.
`window_failures` checks one window; used by scripts/tracking_table.py and tests/test_tracking.py.
"""

from typing import NamedTuple

from app.engine.plant.rig_params import RigParams
from app.units import m_to_mm


class TrackingTarget(NamedTuple):
    """Bounds on one analysis window's absolute error, mmHg."""

    lv_e_rmse_mmHg: float
    ao_e_rmse_mmHg: float
    lv_e_max_mmHg: float | None


TRACKING_TARGETS = {
    "partial-91": TrackingTarget(1.0, 0.5, 4.0),
    "partial-120": TrackingTarget(1.2, 0.6, 5.0),
    "full-91": TrackingTarget(0.6, 0.4, 2.5),
    "hr-steps": TrackingTarget(1.2, 0.6, None),
}
"""Issue 14's table: protocol name -> bounds on every analysis window of it."""

SEEDS = range(5)
"""Seeds the targets hold on (issue 14: seeds 0-4)."""

MAX_SATURATED_FRACTION = 0.005
"""Largest fraction of a window's steps any valve (LV, AO, pinch) may spend saturated (issue 14: ≤ 0.5 %). The
gear pump is no valve: it stands at 0 V whenever the pump flow falls below what it leaks standing (mimo.py),
a fifth of the steps at partial support with `mimo` too."""
VALVES = ("valve_lv", "valve_ao", "pinch_valve")
"""Saturation counters (metrics.ACTUATOR_NAMES) MAX_SATURATED_FRACTION bounds."""

LEVEL_TARGET_MM = m_to_mm(RigParams().level_target_m)
"""AO level target h_dmd, mm (Table 2.4)."""

LEVEL_BANDS_MM = {"sota": 0.35, "atraumatic": 1.0}
"""AO level bands around the target, window mean, mm (issue 14, 'today's bands': state of the art ± 1 %,
atraumatic ± 1 mm). On the thesis-rig the level sensor's 0.25 mm noise alone puts the largest deviation of a
10 s window at about 1 mm (3 %, `mimo` too), so the band holds the mean, not the extreme."""

MAX_PINCH_STD_STEPS = 3.0
"""Pinch valve's slide std over a window, steps (atraumatic design)."""

E_STAR_SLACK = 1.02
"""mimo-ff's e* RMSE may exceed mimo's on the same seed by this factor at most (2 %: the noise of one 10 s window;
the noise floor alone is 0.2-0.25 mmHg)."""


def valve_saturation(metrics: dict) -> float:
    """The largest saturated fraction of a window's valves (VALVES), −."""
    return max(f for name, f in metrics["saturated_fraction"].items() if name in VALVES)


def window_failures(case: str, design: str, metrics: dict, mimo_metrics: dict | None) -> list[str]:
    """Which of issue 14's bounds one window of mimo-ff misses (empty: all met)."""
    target = TRACKING_TARGETS[case]
    lv, ao = metrics["p_lv"], metrics["p_ao"]
    failures = []
    if lv["e_rmse_mmHg"] > target.lv_e_rmse_mmHg:
        failures.append(f"LV e RMSE {lv['e_rmse_mmHg']:.3f} > {target.lv_e_rmse_mmHg}")
    if ao["e_rmse_mmHg"] > target.ao_e_rmse_mmHg:
        failures.append(f"AO e RMSE {ao['e_rmse_mmHg']:.3f} > {target.ao_e_rmse_mmHg}")
    if target.lv_e_max_mmHg is not None and lv["e_max_mmHg"] > target.lv_e_max_mmHg:
        failures.append(f"LV e max {lv['e_max_mmHg']:.3f} > {target.lv_e_max_mmHg}")
    worst_sat = valve_saturation(metrics)
    if worst_sat > MAX_SATURATED_FRACTION:
        failures.append(f"valve saturated {worst_sat:.4f} > {MAX_SATURATED_FRACTION}")
    level_mm = metrics["h_ao"]["mean_mm"]
    if abs(level_mm - LEVEL_TARGET_MM) > LEVEL_BANDS_MM[design]:
        failures.append(f"level mean {level_mm:.2f} mm outside {LEVEL_TARGET_MM} ± {LEVEL_BANDS_MM[design]}")
    if design == "atraumatic" and metrics["x_hv"]["std_steps"] > MAX_PINCH_STD_STEPS:
        failures.append(f"pinch std {metrics['x_hv']['std_steps']:.2f} > {MAX_PINCH_STD_STEPS}")
    if mimo_metrics is not None:
        for signal in ("p_lv", "p_ao"):
            ours, theirs = metrics[signal]["e_rmse_mmHg"], mimo_metrics[signal]["e_star_rmse_mmHg"]
            if ours > E_STAR_SLACK * theirs:
                failures.append(f"{signal} e* {ours:.3f} > mimo's {theirs:.3f}")
    return failures
