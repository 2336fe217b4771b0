"""Simaan et al. 2009 left heart (PATIENT.md §3) as an integrator/valve cross-check against the paper."""

import numpy as np
import pytest

from app.engine.physiology.heart_sim import simulate, summarize
from app.engine.physiology.patient_params import load_patient_set
from app.units import m3s_to_lmin, pa_to_mmhg


@pytest.fixture(scope="module")
def no_pump_75():
    r = simulate(load_patient_set("simaan2009"), 75.0, 20.0, pump_on=False)
    return r, summarize(r)


def test_published_aortic_pressure_and_cardiac_output(no_pump_75):
    _, s = no_pump_75
    assert pa_to_mmhg(s.p_ao_max_Pa) == pytest.approx(117.0, abs=3.0)
    assert pa_to_mmhg(s.p_ao_min_Pa) == pytest.approx(77.0, abs=3.0)
    assert pa_to_mmhg(s.mean_p_ao_Pa) == pytest.approx(99.0, abs=3.0)
    assert m3s_to_lmin(s.cardiac_output_m3_s) == pytest.approx(5.21, abs=0.2)
    assert s.mean_q_pump_m3_s == 0.0 and s.aortic_valve_open_beats == 10


def test_stroke_volume_and_closed_loop_volume(no_pump_75):
    r, s = no_pump_75
    last = slice(r.beat_start[-2], r.beat_start[-1])
    stroke_mL = np.ptp(r.v_lv_m3[last]) * 1e6
    assert stroke_mL == pytest.approx(69.5, abs=3.0)  # paper: SV 69.5 mL
    ejected_mL = r.q_aortic_valve_m3_s[last].sum() * (r.t_s[1] - r.t_s[0]) * 1e6
    assert ejected_mL == pytest.approx(stroke_mL, abs=0.1)  # the reported valve flow is the one integrated
    assert abs(s.volume_drift_m3) * 1e6 < 1e-6  # closed loop: the stored volume is invariant


def test_step_size_convergence():
    coarse = summarize(simulate(load_patient_set("simaan2009"), 75.0, 12.0, pump_on=False, dt_s=0.5e-3))
    fine = summarize(simulate(load_patient_set("simaan2009"), 75.0, 12.0, pump_on=False, dt_s=0.125e-3))
    assert abs(pa_to_mmhg(coarse.mean_p_ao_Pa - fine.mean_p_ao_Pa)) < 0.5
    assert abs(pa_to_mmhg(coarse.p_ao_max_Pa - fine.p_ao_max_Pa)) < 1.0


def test_heartmate3_takes_over_aortic_valve_flow_and_unloads_the_atrium(no_pump_75):
    _, unassisted = no_pump_75
    s = summarize(simulate(load_patient_set("simaan2009"), 75.0, 20.0))
    assert m3s_to_lmin(s.mean_q_pump_m3_s) > 1.0
    assert s.mean_q_aortic_valve_m3_s < unassisted.mean_q_aortic_valve_m3_s
    assert s.mean_p_la_Pa < unassisted.mean_p_la_Pa
    assert s.mean_p_ao_Pa > unassisted.mean_p_ao_Pa
    assert s.cardiac_output_m3_s > unassisted.cardiac_output_m3_s
