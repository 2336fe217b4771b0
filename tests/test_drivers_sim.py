"""The simulated-rig driver: fault injection, safe state, driver specs (its equality with the unpaced chunk: test_one_step)."""

import math

import numpy as np
import pytest

from app.drivers.base import open_driver
from app.drivers.sim import FaultSpec, SimDriver, parse_fault
from app.drivers.udp import UdpDriver
from app.engine import frames as F
from app.engine.plant import rig
from app.engine.physiology.patient_params import load_patient_set
from app.engine.protocols.protocol import ControllerSettings
from app.engine.plant.realism import DEFAULT_REALISM, IDEAL
from app.units import gauge_mmhg_to_abs_pa, mm_to_m, rpm_to_hz

SPEED_RPM = 5000.0


def _command(x_pv_lv=0.0, x_pv_ao=0.0, u_gp=0.0, x_hv=0.0, speed_Hz=rpm_to_hz(SPEED_RPM)):
    command = np.zeros(F.N_ACTUATORS)
    command[[F.A_X_PV_LV, F.A_X_PV_AO, F.A_U_GP, F.A_X_HV, F.A_SAFETY_OPEN, F.A_SPEED]] = (
        x_pv_lv, x_pv_ao, u_gp, x_hv, 1.0, speed_Hz)
    return command


def _run(driver, n_steps, command):
    """n_steps of read + write with one command: (frames, validity) arrays."""
    frames, valid = np.empty((n_steps, F.N_SENSORS)), np.empty(n_steps, dtype=np.int64)
    for k in range(n_steps):
        sensors, valid[k] = driver.read()
        frames[k] = sensors
        driver.write(command)
    return frames, valid


def test_fault_kinds_against_a_fault_free_twin():
    """Each fault acts on its signal only, from its onset (in the measurement's time) until its end."""
    faults = [parse_fault("p_lv_Pa:nan@0.02"), parse_fault("p_ao_Pa:stuck@0.03"),
              parse_fault("h_ao_m:offset@0.01..0.05:0.002"), parse_fault("q_pump_m3_s:dropout@0.04..0.06"),
              FaultSpec("h_lv_m", "stuck", 0.07, value=0.02)]
    command = _command(x_pv_lv=0.2, x_pv_ao=-0.1, u_gp=1.0)
    clean, clean_valid = _run(SimDriver("sota", seed=5), 200, command)
    faulty, faulty_valid = _run(SimDriver("sota", seed=5, faults=faults), 200, command)
    t = clean[:, F.S_T]
    assert np.array_equal(t, faulty[:, F.S_T])

    def during(start, end=math.inf):
        return (t >= start - 1e-9) & (t < end - 1e-9)

    nan, stuck, offset, dropout, held = (during(0.02), during(0.03), during(0.01, 0.05), during(0.04, 0.06),
                                         during(0.07))
    assert np.isnan(faulty[nan, F.S_P_LV]).all() and np.array_equal(faulty[~nan, F.S_P_LV], clean[~nan, F.S_P_LV])
    onset = np.argmax(stuck)
    assert (faulty[stuck, F.S_P_AO] == clean[onset, F.S_P_AO]).all()
    assert np.ptp(clean[stuck, F.S_P_AO]) > 0.0
    assert np.array_equal(faulty[~stuck, F.S_P_AO], clean[~stuck, F.S_P_AO])
    assert np.allclose(faulty[offset, F.S_H_AO] - clean[offset, F.S_H_AO], 0.002, rtol=0, atol=1e-15)
    assert np.array_equal(faulty[~offset, F.S_H_AO], clean[~offset, F.S_H_AO])
    bit = 1 << F.S_Q_PUMP
    assert (faulty_valid[dropout] == F.ALL_VALID & ~bit).all() and np.isnan(faulty[dropout, F.S_Q_PUMP]).all()
    assert (faulty_valid[~dropout] == F.ALL_VALID).all() and (clean_valid == F.ALL_VALID).all()
    assert (faulty[held, F.S_H_LV] == 0.02).all()
    others = [F.S_Q_BACK, F.S_X_HV, F.S_SPEED, F.S_TEMP]
    assert np.array_equal(faulty[:, others], clean[:, others])


@pytest.mark.parametrize("text, message", [
    ("p_lv_Pa:melt@1", "fault kind 'melt' is unknown"),
    ("p_xx:nan@1", "fault signal 'p_xx' is unknown"),
    ("t_s:nan@1", "fault signal 't_s' is unknown"),
    ("p_lv_Pa:nan@-1", "fault time -1 s is outside"),
    ("p_lv_Pa:nan@2..1", "fault end 1 s is outside"),
    ("p_lv_Pa:offset@1", "needs a value"),
    ("p_lv_Pa:nan@1:5", "takes no value"),
    ("p_lv_Pa:offset@1:inf", "fault value inf is outside"),
    ("p_lv_Pa:offset@soon:1", "not a number"),
    ("p_lv_Pa@1", "is not SIGNAL:KIND@T_S"),
])
def test_bad_fault_specs_are_refused_with_the_reason(text, message):
    with pytest.raises(ValueError, match=message):
        parse_fault(text)


def test_safe_state_shuts_the_air_paths_and_holds_pinch_valve_and_speed():
    """A frame with A_SAFE: no air flows into either reservoir (ṁ = 0, safety valves shut), the gear pump
    stops, the pinch-valve count and pump speed hold their last command."""
    driver = SimDriver("atraumatic", seed=2, realism=IDEAL)
    running = _command(x_pv_lv=0.5, x_pv_ao=0.5, x_hv=1100.0)
    _run(driver, 20, running)
    assert driver.plant[rig.I_MDOT_LV] > 0.0
    safe = _command(x_pv_lv=0.9, x_hv=200.0, speed_Hz=10.0)
    safe[F.A_SAFE] = 1.0
    driver.write(safe)
    sensors, _ = driver.read()
    assert driver.plant[rig.I_MDOT_LV] == 0.0 and driver.plant[rig.I_MDOT_AO] == 0.0
    assert sensors[F.S_X_HV] == 1100.0 and sensors[F.S_SPEED] == rpm_to_hz(SPEED_RPM)
    assert driver.applied[F.A_SAFETY_OPEN] == 0.0 and driver.applied[F.A_U_GP] == 0.0


def test_non_finite_command_is_refused_and_the_last_one_holds():
    driver = SimDriver("sota", seed=1)
    good = _command(x_pv_lv=0.1, u_gp=1.5)
    _run(driver, 3, good)
    bad = good.copy()
    bad[F.A_U_GP] = math.nan
    driver.write(bad)
    assert driver.stats()["refused"] == 1
    assert np.array_equal(driver.applied, good)


def test_open_driver_parses_specs():
    assert isinstance(open_driver("sim", design="atraumatic", seed=3), SimDriver)
    udp = open_driver("udp://127.0.0.1:5005")
    assert isinstance(udp, UdpDriver) and udp.address == ("127.0.0.1", 5005)


@pytest.mark.parametrize("spec, message", [
    ("simulated", "driver 'simulated' is unknown"),
    ("udp://localhost:5005", "not an IP address literal"),
    ("udp://::1:5005", "not an IPv4 address"),
    ("udp://127.0.0.1:0", "port '0' is outside the allowed range 1-65535"),
    ("udp://127.0.0.1:70000", "port '70000' is outside"),
    ("udp://127.0.0.1", "is not HOST:PORT"),
])
def test_open_driver_refuses_bad_specs(spec, message):
    with pytest.raises(ValueError, match=message):
        open_driver(spec)
