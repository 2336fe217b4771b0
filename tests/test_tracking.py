"""Issue 14: `mimo-ff` (reference feedforward + learning over the cardiac phase) tracks the patient itself on the
thesis-rig realism. Fast runs (fast.run_fast, the engine's one step) against the bounds of the issue's table
(protocols/tracking_targets.py), a ±10 % mismatch, the learning switched off mid-run, heart-rate steps and the
partial -> full step."""

import functools
import sys
from pathlib import Path

import numpy as np
import pytest

from app.engine.execution.fast import RunResult, run_fast
from app.engine.plant.realism import MISMATCHED_FIELDS
from app.engine.protocols.tracking_targets import SEEDS, TRACKING_TARGETS, window_failures
from app.units import pa_to_mmhg

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "scripts"))
import validate  # noqa: E402

DESIGNS = validate.DESIGNS
RECOVERY_BEATS = 10
"""Issue 14: after a rate change the error is back under its target within this many beats."""


def protocol(name: str, learning: bool = True, duration_s: float | None = None):
    """protocols/NAME.yaml on the thesis-rig, mimo-ff's learning on or off (validate.load_case); duration_s stretches
    a one-segment protocol (its analysis window then the last 10 s)."""
    p = validate.load_case(name, validate.REALISM, learning)
    if duration_s is not None:
        (segment,) = p.segments
        analysis = segment.analysis.model_copy(update={"start_s": duration_s - 10.0, "end_s": duration_s})
        p = p.model_copy(update={"segments": [segment.model_copy(update={"duration_s": duration_s,
                                                                          "analysis": analysis})]})
    return p


@functools.lru_cache(maxsize=None)
def windows(case: str, design: str, controller: str, seed: int) -> list:
    """The analysis windows of one run (which must end as planned)."""
    result = run_fast(protocol(case), design, controller, seed, keep_rows=False)
    assert result.state == "stopped", result.fault_cause
    return result.windows


def beat_rmse_mmHg(result: RunResult, signal: str = "lv") -> tuple[np.ndarray, np.ndarray]:
    """(start time s, e RMSE mmHg) of every complete beat of a run: e = w − measured pressure."""
    e = pa_to_mmhg(result.column(f"w_{signal}_Pa") - result.column(f"sensor_p_{signal}_Pa"))
    starts = np.nonzero(result.column("new_beat") > 0.0)[0]
    t = result.column("t_s")
    return t[starts[:-1]], np.array([np.sqrt(np.mean(e[a:b] ** 2)) for a, b in zip(starts[:-1], starts[1:])])


@pytest.mark.parametrize("case", list(TRACKING_TARGETS))
@pytest.mark.parametrize("design", DESIGNS)
def test_issue_table_on_seeds_0_to_4(case, design):
    """Every window, seeds 0-4: LV/AO e RMSE and LV e max within the issue's table, valves saturated <= 0.5 %, the
    level in its band, the pinch valve steady, e* no worse than mimo's (tracking_targets.window_failures)."""
    failures = []
    for seed in SEEDS:
        for ours, theirs in zip(windows(case, design, "mimo-ff", seed), windows(case, design, "mimo", seed)):
            failures += [f"seed {seed} {ours['name']}: {f}"
                         for f in window_failures(case, design, ours["metrics"], theirs["metrics"])]
    assert not failures


@pytest.mark.parametrize("design", DESIGNS)
@pytest.mark.parametrize("sign", (1.0, -1.0))
def test_stable_at_ten_percent_mismatch(design, sign):
    """Every mismatched plant parameter at ±10 % (alternating signs, both ways), 60 s at partial support, 91 bpm: no
    trip, the learnt memory off its bound, the error not growing over the last 40 s, and far below mimo-ff
    without learning."""
    def mismatched(params):
        return params._replace(**{name: getattr(params, name) * (1.0 + 0.1 * sign * (-1.0) ** i)
                                  for i, name in enumerate(MISMATCHED_FIELDS)})

    learnt = run_fast(protocol("partial-91", duration_s=60.0), design, "mimo-ff", 0, plant_params=mismatched)
    plain = run_fast(protocol("partial-91", learning=False, duration_s=60.0), design, "mimo-ff", 0,
                     plant_params=mismatched, keep_rows=False)
    assert learnt.state == plain.state == "stopped", learnt.fault_cause or plain.fault_cause
    t, rmse = beat_rmse_mmHg(learnt)
    middle, last = rmse[(t >= 20.0) & (t < 40.0)], rmse[t >= 40.0]
    assert np.max(last) <= 1.1 * np.max(middle) + 0.05
    assert learnt.windows[0]["metrics"]["p_lv"]["e_rmse_mmHg"] < 0.5 * plain.windows[0]["metrics"]["p_lv"]["e_rmse_mmHg"]


@pytest.mark.parametrize("realism", ["ideal", "default", "thesis-rig"])
def test_learning_stays_converged_for_two_minutes_on_every_rig(realism):
    """120 s at partial support, 91 bpm, on each realism profile (a loop lag of 10 to 20 ms against one lead): the
    per-beat LV e RMSE of the last 40 s no higher than over 40-80 s (+ 0.05 mmHg), and under the partial-91 target."""
    p = protocol("partial-91", duration_s=120.0)
    p = p.model_copy(update={"realism": p.realism.model_copy(update={"profile": realism})})
    result = run_fast(p, "atraumatic", "mimo-ff", 0)
    assert result.state == "stopped", result.fault_cause
    t, rmse = beat_rmse_mmHg(result)
    assert np.max(rmse[t >= 80.0]) <= np.max(rmse[(t >= 40.0) & (t < 80.0)]) + 0.05
    assert np.max(rmse[t >= 40.0]) <= TRACKING_TARGETS["partial-91"].lv_e_rmse_mmHg


@pytest.mark.parametrize("design", DESIGNS)
def test_learning_switched_off_mid_run(design):
    """Learning on for 15 s, then off (live change): no trip, and from two beats after the switch the loop is plain
    mimo-ff again: its per-beat LV e RMSE within 10 % (+ 0.05 mmHg of noise) of a run that never learnt."""
    base = protocol("partial-91", duration_s=30.0)
    switched = run_fast(base, design, "mimo-ff", 0, changes=[(15.0, "pressure_learning", False)])
    never = run_fast(protocol("partial-91", learning=False, duration_s=30.0), design, "mimo-ff", 0)
    assert switched.state == never.state == "stopped"
    assert any(e.kind == "parameter" and e.name == "pressure_learning" for e in switched.events)
    t, ours = beat_rmse_mmHg(switched)
    t_never, theirs = beat_rmse_mmHg(never)
    off_s = next(e.t_s for e in switched.events if e.kind == "parameter")
    assert np.all(ours[(t > 5.0) & (t < off_s - 1.0)] <= TRACKING_TARGETS["partial-91"].lv_e_rmse_mmHg)
    after = t > off_s + 2.0 * 60.0 / 91.0
    n = min(np.count_nonzero(after), np.count_nonzero(t_never > off_s + 2.0 * 60.0 / 91.0))
    assert n > 10
    np.testing.assert_array_less(np.abs(ours[after][:n] - theirs[t_never > off_s + 2.0 * 60.0 / 91.0][:n]),
                                 0.1 * theirs[t_never > off_s + 2.0 * 60.0 / 91.0][:n] + 0.05)


@pytest.mark.parametrize("design", DESIGNS)
def test_rate_steps_recover_within_ten_beats(design):
    """hr-steps (60 -> 91 -> 120 bpm, stepped): after each step the per-beat LV e RMSE is under the hr-steps target
    from the tenth beat on, and no beat of the transient exceeds the plain feedforward's worst steady beat at 120
    bpm by more than half (the memory is cleared, not misapplied)."""
    result = run_fast(protocol("hr-steps"), design, "mimo-ff", 0)
    assert result.state == "stopped", result.fault_cause
    plain = run_fast(protocol("partial-120", learning=False), design, "mimo-ff", 0)
    _, plain_rmse = beat_rmse_mmHg(plain)
    t, rmse = beat_rmse_mmHg(result)
    target = TRACKING_TARGETS["hr-steps"].lv_e_rmse_mmHg
    for step_s in (20.0, 40.0):
        after = rmse[(t >= step_s) & (t < step_s + 20.0)]
        assert np.all(after[RECOVERY_BEATS - 1:] <= target), after
        assert np.max(after[:RECOVERY_BEATS]) <= 1.5 * np.max(plain_rmse[len(plain_rmse) // 2:])


@pytest.mark.parametrize("design", DESIGNS)
def test_partial_to_full_step(design):
    """partial -> full support at 5 s (4450 -> 5450 rpm, the ESPVR at once): no trip, valves in range; within ten
    beats of the step the LV and AO per-beat e RMSE are under the full-support targets, and stay there."""
    result = run_fast(protocol("partial-to-full-step"), design, "mimo-ff", 0)
    assert result.state == "stopped", result.fault_cause
    target = TRACKING_TARGETS["full-91"]
    for signal, bound in (("lv", target.lv_e_rmse_mmHg), ("ao", target.ao_e_rmse_mmHg)):
        t, rmse = beat_rmse_mmHg(result, signal)
        after = rmse[t >= 5.0]
        assert np.all(after[RECOVERY_BEATS:] <= bound), (signal, after)
    full = next(w["metrics"] for w in result.windows if w["name"] == "full")
    assert max(full["saturated_fraction"]["valve_lv"], full["saturated_fraction"]["valve_ao"]) <= 0.005
