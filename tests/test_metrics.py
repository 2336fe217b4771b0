"""Error measures and statistics of an analysis window (MODEL.md §9), streaming and offline."""

import math

import numpy as np
import pytest

from app.engine.control.reference import ReferencePoles, pressure_filter
from app.engine.execution.metrics import (
    MetricSignals,
    accumulate,
    characteristic_reference,
    finish,
    new_accumulator,
    per_beat_metrics,
    reset,
    window_metrics,
)
from app.units import PA_PER_MMHG, lmin_to_m3s, mm_to_m

DT = 0.5e-3


def signals(n, **given):
    """Quiet defaults (no error, level on target, constant flows) with the given arrays replaced."""
    zeros = np.zeros(n)
    base = dict(w_p_lv_Pa=zeros, y_p_lv_Pa=zeros, y_ref_p_lv_Pa=zeros, w_p_ao_Pa=zeros, y_p_ao_Pa=zeros,
                y_ref_p_ao_Pa=zeros, h_ao_m=np.full(n, mm_to_m(35.0)), x_hv_steps=np.full(n, 1193.0),
                q_pump_m3_s=np.full(n, lmin_to_m3s(2.3)), q_back_m3_s=np.full(n, lmin_to_m3s(2.3)),
                saturated=np.zeros((n, 3), dtype=bool))
    base.update(given)
    return MetricSignals(**base)


def stream(s: MetricSignals):
    acc = new_accumulator()
    for k in range(len(s.h_ao_m)):
        accumulate(acc, s.w_p_lv_Pa[k], s.y_p_lv_Pa[k], s.y_ref_p_lv_Pa[k], s.w_p_ao_Pa[k], s.y_p_ao_Pa[k],
                   s.y_ref_p_ao_Pa[k], s.h_ao_m[k], s.x_hv_steps[k], s.q_pump_m3_s[k], s.q_back_m3_s[k],
                   s.saturated[k, 0], s.saturated[k, 1], s.saturated[k, 2])
    return acc


def test_sine_error_has_rmse_amplitude_over_root_two_and_max_amplitude():
    n = 4000  # 2 s, four whole periods of 2 Hz
    t = np.arange(n) * DT
    amplitude_Pa = 8.0 * PA_PER_MMHG
    w = 80.0 * PA_PER_MMHG + amplitude_Pa * np.sin(2 * np.pi * 2.0 * t)
    y = np.full(n, 80.0 * PA_PER_MMHG)
    m = window_metrics(signals(n, w_p_lv_Pa=w, y_p_lv_Pa=y, y_ref_p_lv_Pa=y), DT, "atraumatic")
    assert m["p_lv"]["e_rmse_mmHg"] == pytest.approx(8.0 / math.sqrt(2.0), rel=1e-9)
    assert m["p_lv"]["e_max_mmHg"] == pytest.approx(8.0, rel=1e-9)
    assert m["p_lv"]["e_star_rmse_mmHg"] == 0.0
    assert m["p_ao"]["e_rmse_mmHg"] == 0.0


def test_constant_offset_gives_rmse_and_max_equal_to_the_offset():
    n = 1000
    y = np.full(n, 100.0 * PA_PER_MMHG)
    m = window_metrics(signals(n, w_p_ao_Pa=y + 2.5 * PA_PER_MMHG, y_p_ao_Pa=y,
                               y_ref_p_ao_Pa=y - 1.5 * PA_PER_MMHG), DT, "sota")
    assert m["p_ao"]["e_rmse_mmHg"] == pytest.approx(2.5) and m["p_ao"]["e_max_mmHg"] == pytest.approx(2.5)
    assert m["p_ao"]["e_star_rmse_mmHg"] == pytest.approx(1.5)
    assert m["p_ao"]["e_star_max_mmHg"] == pytest.approx(1.5)
    assert m["duration_s"] == pytest.approx(0.5)


def test_level_valve_flow_and_saturation_statistics():
    n = 2000
    t = np.arange(n) * DT
    h = mm_to_m(35.0 + 2.1 * np.sin(2 * np.pi * 1.0 * t))
    x_hv = np.where(t < 0.5, 1190.0, 1196.0)
    q_pump = lmin_to_m3s(2.3 + 2.1 * np.sin(2 * np.pi * 1.0 * t))
    saturated = np.zeros((n, 3), dtype=bool)
    saturated[: n // 4, 0] = True
    saturated[:10, 2] = True
    m = window_metrics(signals(n, h_ao_m=h, x_hv_steps=x_hv, q_pump_m3_s=q_pump,
                               q_back_m3_s=np.full(n, lmin_to_m3s(-0.3)), saturated=saturated),
                       DT, "atraumatic")
    assert m["h_ao"]["mean_mm"] == pytest.approx(35.0, abs=1e-9)
    assert m["h_ao"]["std_mm"] == pytest.approx(2.1 / math.sqrt(2.0), rel=1e-9)
    assert m["h_ao"]["max_dev_mm"] == pytest.approx(2.1, rel=1e-9)
    assert m["h_ao"]["max_dev_pct"] == pytest.approx(6.0, rel=1e-9)  # 2.1 mm of 35 mm
    assert m["x_hv"] == pytest.approx({"mean_steps": 1193.0, "std_steps": 3.0})
    assert m["q_pump"]["mean_L_min"] == pytest.approx(2.3)
    assert m["q_pump"]["min_L_min"] == pytest.approx(2.3 - 2.1, rel=1e-9)
    assert m["q_back"]["mean_L_min"] == pytest.approx(-0.3)
    assert m["saturated_fraction"] == pytest.approx({"valve_lv": 0.25, "valve_ao": 0.0, "pinch_valve": 0.005})


def test_state_of_the_art_design_has_no_pinch_valve():
    m = window_metrics(signals(10), DT, "sota")
    assert m["x_hv"] is None and set(m["saturated_fraction"]) == {"valve_lv", "valve_ao", "gear_pump"}


def test_streaming_equals_offline_on_random_signals():
    rng = np.random.default_rng(7)
    n = 5000
    s = signals(n, **{name: rng.normal(1e4, 500.0, n) for name in
                      ("w_p_lv_Pa", "y_p_lv_Pa", "y_ref_p_lv_Pa", "w_p_ao_Pa", "y_p_ao_Pa", "y_ref_p_ao_Pa")},
                h_ao_m=rng.normal(0.035, 3e-4, n), x_hv_steps=rng.normal(1127.0, 2.0, n),
                q_pump_m3_s=rng.normal(7e-5, 1e-5, n), q_back_m3_s=rng.normal(7e-5, 1e-5, n),
                saturated=rng.random((n, 3)) < 0.1)
    offline = window_metrics(s, DT, "atraumatic")
    streamed = finish(stream(s), DT, "atraumatic")
    assert streamed["n_samples"] == offline["n_samples"] == n
    for group, values in offline.items():
        if isinstance(values, dict):
            assert streamed[group] == pytest.approx(values, rel=1e-9), group


def test_streaming_variance_is_stable_for_a_large_mean_and_tiny_spread():
    rng = np.random.default_rng(3)
    h = 0.035 + rng.normal(0.0, 1e-7, 200_000)
    acc = new_accumulator()
    for x in h:
        accumulate(acc, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, x, 0.0, 0.0, 0.0, False, False, False)
    assert finish(acc, DT, "sota")["h_ao"]["std_mm"] == pytest.approx(np.std(h) * 1e3, rel=1e-6)


def test_reset_starts_a_fresh_window():
    s = signals(100, w_p_lv_Pa=np.full(100, 5.0 * PA_PER_MMHG))
    acc = stream(s)
    reset(acc)
    with pytest.raises(ValueError, match="no samples"):
        finish(acc, DT, "sota")
    quiet = finish(stream(signals(100)), DT, "sota")
    assert quiet["p_lv"]["e_max_mmHg"] == 0.0


def test_per_beat_split_at_beat_starts():
    n = 3000
    error = np.repeat([1.0, 2.0, 3.0], 1000) * PA_PER_MMHG
    s = signals(n, w_p_lv_Pa=error)
    beats = per_beat_metrics(s, [0, 1000, 2000], DT, "sota")  # the last, incomplete beat is left out
    assert [b["start_index"] for b in beats] == [0, 1000]
    assert [b["p_lv"]["e_rmse_mmHg"] for b in beats] == pytest.approx([1.0, 2.0])
    assert all(b["n_samples"] == 1000 for b in beats)
    with pytest.raises(ValueError):
        per_beat_metrics(s, [0, 1000, 1000], DT, "sota")


def test_characteristic_reference_is_the_first_order_step_response():
    n = 400
    w = np.where(np.arange(n) < 100, 80.0, 90.0) * PA_PER_MMHG
    y_ref = characteristic_reference(w, pressure_filter(ReferencePoles()))
    assert y_ref[:101] == pytest.approx(80.0 * PA_PER_MMHG)
    k = np.arange(101, n)
    expected = (80.0 + 10.0 * (1.0 - np.exp(-120.0 * (k - 100) * DT))) * PA_PER_MMHG
    assert y_ref[101:] == pytest.approx(expected, rel=1e-12)


def test_unknown_design_is_rejected():
    with pytest.raises(ValueError, match="design"):
        window_metrics(signals(5), DT, "hybrid")
