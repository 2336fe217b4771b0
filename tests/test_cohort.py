"""The many-patient kernel (issue 17, vectorised kernel): each member's summary equals the single-patient path's,
members with other heart rates, conditions, suction, open and closed circulation included, volume conserved."""

import math

import numba
import pytest

from app.engine.physiology.cohort import BLOCK, CohortMember, simulate_cohort
from app.engine.physiology.heart_sim import simulate, summarize
from app.engine.physiology.patient_params import load_patient_set, patient_set_with_overrides

REL = 1e-12
"""Relative tolerance of the means and RMS values: the kernel sums the window's samples one after another, numpy's
mean pairwise (the states themselves are the same bit for bit: extremes and counts are compared exactly)."""

EXACT = ("p_lv_max_Pa", "p_lv_min_Pa", "p_ao_max_Pa", "p_ao_min_Pa", "min_q_pump_m3_s", "aortic_valve_open_beats",
         "suction_beats", "dp_lv_max_Pa_s", "dp_lv_min_Pa_s", "lag_lv_max_Pa", "lag_ao_max_Pa", "window_beats",
         "beats", "volume_drift_m3")


def single(member: CohortMember, duration_s: float):
    return summarize(simulate(member.patient_set, member.hr_bpm, duration_s, member.speed_rpm,
                              contractility=member.contractility, systemic_resistance=member.systemic_resistance,
                              blood_volume_change_m3=member.blood_volume_change_m3))


def members():
    partial, full = load_patient_set("hf-partial"), load_patient_set("hf-full")
    open_partial = patient_set_with_overrides("hf-partial", {"circulation": "open"})
    return [
        CohortMember(partial, 91.0, 4450.0),
        CohortMember(partial, 62.0, 6200.0, contractility=0.8, systemic_resistance=1.25, blood_volume_change_m3=3e-4),
        CohortMember(full, 128.0, 7000.0, contractility=0.7, systemic_resistance=0.8, blood_volume_change_m3=-3e-4),
        CohortMember(load_patient_set("hypovolemia"), 100.0, 8000.0),  # sucked every beat
        CohortMember(open_partial, 75.0, 3000.0, contractility=1.3),  # open circulation, the valve opens
        CohortMember(load_patient_set("exercise"), 140.0, 5600.0),
    ]


def assert_same(got, want):
    for name, a, b in zip(want._fields, got, want):
        if name == "suction_beat_times_s":
            assert a is None
        elif name in EXACT:
            assert a == b, (name, a, b)
        else:
            assert math.isclose(a, b, rel_tol=REL, abs_tol=1e-300), (name, a, b)


def test_every_member_equals_the_single_patient_path():
    duration_s = 12.0
    cohort = members()
    results = simulate_cohort(cohort, duration_s)
    wanted = [single(m, duration_s) for m in cohort]
    for got, want in zip(results, wanted):
        assert_same(got, want)
    assert len({w.beats for w in wanted}) == len(cohort)  # six heart rates: six beat lengths
    assert any(w.suction_beats == 10 for w in wanted) and any(0 < w.suction_beats < 10 for w in wanted)
    assert any(w.aortic_valve_open_beats == 10 for w in wanted) and any(w.aortic_valve_open_beats == 0 for w in wanted)
    assert not cohort[4].patient_set.closed and cohort[1].patient_set.closed


def test_a_member_s_result_does_not_depend_on_its_block_its_neighbours_or_the_threads():
    cohort = members()
    many = [cohort[i % len(cohort)] for i in range(BLOCK + 5)]  # two blocks, the second padded
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        alone = simulate_cohort(many, 12.0)
    finally:
        numba.set_num_threads(threads)
    together = simulate_cohort(many, 12.0)
    assert together == alone
    assert all(r == together[i % len(cohort)] for i, r in enumerate(together))


def test_volume_is_conserved_per_member_over_60_s():
    cohort = [m for m in members() if m.patient_set.closed] + [members()[4]]
    for member, result in zip(cohort, simulate_cohort(cohort, 60.0)):
        assert abs(result.volume_drift_m3) <= 1e-12  # 1e-6 mL
        assert result.volume_drift_m3 == single(member, 60.0).volume_drift_m3


def test_members_that_cannot_run_get_their_error_and_the_others_run():
    partial = load_patient_set("hf-partial")
    open_partial = patient_set_with_overrides("hf-partial", {"circulation": "open"})
    results = simulate_cohort([CohortMember(partial, 30.0, 4450.0), CohortMember(open_partial, 91.0, 4450.0,
                                                                                  blood_volume_change_m3=1e-4),
                               CohortMember(load_patient_set("simaan2009"), 75.0, 4000.0),
                               CohortMember(partial, 91.0, 4450.0)], 8.0)
    assert str(results[0]) == "the run holds 3 complete beats, 10 are needed"
    assert "open circulation" in str(results[1]) and "Colacino model only" in str(results[2])
    assert_same(results[3], single(CohortMember(partial, 91.0, 4450.0), 8.0))
    with pytest.raises(ValueError, match="3 complete beats"):
        single(CohortMember(partial, 30.0, 4450.0), 8.0)
