"""Timing statistics of the engine loop: percentiles, missed cycles, overrun policy, GC counting."""

import gc

import numpy as np
import pytest

from app.engine.execution.timing import DurationStats, LoopTiming, OverrunPolicy

DT_S = 0.5e-3


def test_percentiles_match_numpy_within_bin_resolution():
    rng = np.random.default_rng(1)
    samples = rng.lognormal(mean=np.log(20e-6), sigma=0.6, size=50_000)
    stats = DurationStats()
    for value in samples:
        stats.add(float(value))
    for q in (50, 99, 99.9):
        assert stats.percentile_s(q) == pytest.approx(np.percentile(samples, q), rel=0.025)
    summary = stats.summary_us()
    assert summary["max_us"] == pytest.approx(samples.max() * 1e6)
    assert summary["min_us"] == pytest.approx(samples.min() * 1e6)
    assert summary["mean_us"] == pytest.approx(samples.mean() * 1e6)


def test_injected_slow_step_counts_the_right_missed_cycles():
    timing = LoopTiming(DT_S)
    for step in range(100):
        timing.record(20e-6, 5e-6, step * DT_S)
    timing.record(20e-6, 2.2e-3, 100 * DT_S)  # started 2.2 ms late: 4 whole periods lost
    assert timing.missed_deadlines == 1
    assert timing.missed_cycles == 4
    assert timing.last_overrun_t_s == pytest.approx(100 * DT_S)
    assert timing.summary()["lateness"]["max_us"] == pytest.approx(2200.0)


def test_lateness_under_one_period_is_not_a_miss():
    timing = LoopTiming(DT_S)
    timing.record(20e-6, 0.49e-3, 0.0)
    assert timing.missed_deadlines == 0 and timing.missed_cycles == 0


def test_overrun_policy_faults_only_beyond_its_budget():
    policy = OverrunPolicy(max_missed_cycles=3, window_steps=1000)
    tolerated = LoopTiming(DT_S, policy)
    for step in range(3000):  # one missed cycle per window of 1000 steps: within budget
        tolerated.record(20e-6, 0.6e-3 if step % 1000 == 500 else 0.0, step * DT_S)
    assert tolerated.missed_cycles == 3 and not tolerated.overrun_fault

    violated = LoopTiming(DT_S, policy)
    for step in range(1000):  # four missed cycles in one window: fault
        violated.record(20e-6, 0.6e-3 if step in (10, 20, 30, 40) else 0.0, step * DT_S)
    assert violated.overrun_fault


def test_garbage_collections_during_a_run_are_counted():
    timing = LoopTiming(DT_S)
    timing.watch_gc()
    try:
        gc.collect()
        gc.collect()
    finally:
        timing.unwatch_gc()
    gc.collect()
    assert timing.gc_collections == 2


def test_overrun_policy_window_slides_over_its_boundaries():
    """40 missed cycles in 20 consecutive steps fault a 20-per-2000-steps policy wherever they fall."""
    for first in (0, 1990, 3999):
        timing = LoopTiming(DT_S, OverrunPolicy(max_missed_cycles=20, window_steps=2000))
        for step in range(first + 40):
            timing.record(1e-5, 2.2 * DT_S if step >= first and step < first + 20 else 0.0, step * DT_S)
        assert timing.missed_cycles == 40 and timing.overrun_fault, first


def test_overrun_policy_forgets_misses_older_than_its_window():
    timing = LoopTiming(DT_S, OverrunPolicy(max_missed_cycles=20, window_steps=2000))
    for step in range(10_000):
        timing.record(1e-5, 4.5 * DT_S if step % 2001 == 0 else 0.0, step * DT_S)  # 4 cycles every 2001 steps
    assert timing.missed_cycles == 20 and not timing.overrun_fault
