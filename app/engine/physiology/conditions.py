"""The condition library checked against its own targets: each shipped condition names what it must reach.

A condition (`patient_params.PatientSet` with `targets`) is simulated with the HeartMate 3
(`heart_sim`) at its default heart rate and pump speed, or at a target's own speed / rate, and every
target's quantity (a key of `heart_sim.summary_clinical`) is compared with its band. Used by the
tests, `scripts/validate.py` and `GET /api/v1/conditions`.
"""

from typing import NamedTuple

from app.engine.physiology.heart_sim import simulate, summarize, summary_clinical
from app.engine.physiology.patient_params import CONDITION_NAMES, PatientSet, Target, load_patient_set

SETTLE_S = 60.0
"""Simulated time before the summary window at the default operating point, s (the closed circulation's
venous volumes start at the fitted steady state)."""
SHIFTED_SETTLE_S = 60.0
"""Simulated time when a target moves the operating point (pump speed, heart rate): the blood volume
redistributes between the systemic veins and the lungs with time constants of about 10 s."""
SUMMARY_BEATS = 10
"""Beats the summary averages over (as `hmcl simulate`)."""


class TargetResult(NamedTuple):
    """One target of a condition beside what the model reaches."""

    target: Target
    value: float
    met: bool


def operating_point(condition: PatientSet, target: Target) -> tuple[float, float]:
    """(heart rate bpm, pump speed rpm) at which the target is evaluated."""
    hr = condition.default_heart_rate_bpm if target.hr_bpm is None else target.hr_bpm
    speed = condition.default_pump_speed_rpm if target.speed_rpm is None else target.speed_rpm
    return hr, speed


def hemodynamics(condition: PatientSet, hr_bpm: float, speed_rpm: float, duration_s: float) -> dict:
    """`summary_clinical` of the last SUMMARY_BEATS beats after duration_s at the given operating point."""
    return summary_clinical(summarize(simulate(condition, hr_bpm, duration_s, speed_rpm=speed_rpm), SUMMARY_BEATS))


def evaluate(condition: PatientSet) -> list[TargetResult]:
    """Every target of the condition with the value reached (one simulation per operating point)."""
    cache = {}
    results = []
    for target in condition.targets:
        point = operating_point(condition, target)
        if point not in cache:
            shifted = point != (condition.default_heart_rate_bpm, condition.default_pump_speed_rpm)
            cache[point] = hemodynamics(condition, *point, SHIFTED_SETTLE_S if shifted else SETTLE_S)
        value = float(cache[point][target.quantity])
        results.append(TargetResult(target, value, target.low <= value <= target.high))
    return results


def library() -> list[PatientSet]:
    """The shipped conditions in CONDITION_NAMES order."""
    return [load_patient_set(name) for name in CONDITION_NAMES]
