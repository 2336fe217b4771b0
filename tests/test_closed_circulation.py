"""Closed circulation and LV suction of the virtual patient (issue 13 item 2): conservation, congestion, suction."""

import numpy as np
import pytest

from app.engine.physiology import patient
from app.engine.physiology.heart_sim import simulate, summarize, summary_clinical
from app.engine.physiology.patient_params import load_patient_set, patient_set_with_overrides
from app.engine.physiology.suction import count_suction_beats, suction_beat_starts
from app.units import lmin_to_m3s, m3_to_ml, pa_to_mmhg


def clinical(name, duration_s=60.0, **kwargs):
    return summary_clinical(summarize(simulate(load_patient_set(name), 91.0, duration_s, **kwargs)))


def test_blood_volume_is_conserved_to_a_microlitre_over_60_s_with_any_pump_flow():
    ps = load_patient_set("hf-partial")
    p, x = ps.kernel_params(), ps.initial_state()
    assert p.closed_circulation == 1.0
    y = np.zeros(patient.N_OUTPUTS)
    rng = np.random.default_rng(5)
    flows = lmin_to_m3s(2.3 + 3.0 * rng.standard_normal(120_000))  # an erratic pump, backflow included
    stored0 = patient.stored_volume_m3(x, p)
    for q in flows:
        patient.patient_step(x, p, q, 91.0, 0.5e-3, y)
    assert y[patient.Y_BOUNDARY_M3] == 0.0
    assert abs(m3_to_ml(y[patient.Y_STORED_VOLUME_M3] - stored0)) <= 1e-6


@pytest.mark.parametrize("name", ["hf-partial", "hf-full", "hypovolemia"])
def test_heart_sim_reports_a_closed_balance_within_a_microlitre(name):
    s = clinical(name, speed_rpm=7000.0)
    assert abs(s["total_volume_drift_mL"]) <= 1e-6


def test_a_slower_pump_congests_the_lungs_and_a_faster_one_unloads_them():
    lap = [clinical("hf-full", speed_rpm=speed)["mean_p_la_mmHg"] for speed in (3000.0, 4450.0, 5450.0, 6500.0)]
    assert np.all(np.diff(lap) < -0.5), lap


def test_pump_off_in_full_support_is_congestion_not_only_shock():
    off = clinical("hf-full", pump_on=False)
    on = clinical("hf-full")
    assert off["cardiac_output_L_min"] < 0.7 * on["cardiac_output_L_min"]
    assert off["mean_p_la_mmHg"] > on["mean_p_la_mmHg"] + 8.0


def test_open_circulation_keeps_its_boundary_pressures():
    ps = patient_set_with_overrides("hf-partial", {"circulation": "open"})
    r = simulate(ps, 91.0, 10.0)
    assert pa_to_mmhg(r.p_sv_Pa) == pytest.approx(10.0) and pa_to_mmhg(r.p_pv_Pa) == pytest.approx(
        ps.parameters.p_pv_mmHg)


def test_suction_obstructs_the_inlet_when_the_lv_empties():
    r = simulate(load_patient_set("hypovolemia"), 91.0, 30.0, speed_rpm=7000.0)
    sucking = r.suction_r_Pa_s_per_m3 > 0.0
    assert sucking.any()
    # the suction resistor acts only below the threshold on the cavity pressure (Simaan 2009 eq. 8) and the
    # pump inlet then sees less than the cavity: the LV pressure the rig follows drops below 1 mmHg
    assert pa_to_mmhg(r.p_lv_Pa[sucking]).max() < 1.0
    assert summarize(r).suction_beats == 10
    assert clinical("hypovolemia", speed_rpm=4450.0)["suction_beats"] == 0


def test_suction_resistance_follows_simaan_eq_8():
    p = load_patient_set("hf-full").kernel_params()
    threshold = p.suction_threshold_Pa
    assert patient.suction_resistance(p, threshold + 1.0) == 0.0
    below = patient.suction_resistance(p, threshold - 133.322)  # 1 mmHg below: α · 1 mmHg = 3.5 mmHg·s/mL
    assert pa_to_mmhg(below) * 1e-6 == pytest.approx(3.5)


def test_suction_beat_counter_known_answers():
    new_beat = np.zeros(12, dtype=bool)
    new_beat[[0, 4, 8]] = True
    suction = np.zeros(12)
    assert count_suction_beats(new_beat, suction) == 0
    suction[[5, 6, 11]] = 1.0
    assert list(suction_beat_starts(new_beat, suction)) == [4, 8]
    late = np.zeros(12, dtype=bool)
    late[6] = True  # the stream starts inside a beat: its first samples count as one beat from index 0
    suction[:] = 0.0
    suction[1] = 1.0
    assert list(suction_beat_starts(late, suction)) == [0]
    with pytest.raises(ValueError, match="shape"):
        count_suction_beats(new_beat, suction[:5])


def test_physiological_relaxation_of_the_thesis_conditions():
    for name in ("hf-partial", "hf-full"):
        s = clinical(name, duration_s=20.0)
        assert -1.8 * s["dp_lv_max_mmHg_s"] < s["dp_lv_min_mmHg_s"] < 0.0, name
