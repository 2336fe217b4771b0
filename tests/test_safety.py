"""Safety supervisor: every fault class trips in the step it appears, latches, and yields the safe state."""

import math

import numpy as np
import pytest

from app.engine import frames as F
from app.engine.execution.safety import SafetyLimits, SafetySupervisor
from app.units import gauge_mmhg_to_abs_pa, lmin_to_m3s, mm_to_m, rpm_to_hz

DT_S = 0.5e-3


def nominal_frame(step=0):
    """A plausible frame: pressures with a little variation each step so nothing looks frozen."""
    frame = np.zeros(F.N_SENSORS)
    wiggle = 0.1 * math.sin(step)
    frame[F.S_T] = step * DT_S
    frame[F.S_P_LV] = gauge_mmhg_to_abs_pa(10.0 + wiggle)
    frame[F.S_P_AO] = gauge_mmhg_to_abs_pa(80.0 + wiggle)
    frame[F.S_H_LV] = mm_to_m(35.0 + wiggle)
    frame[F.S_H_AO] = mm_to_m(35.0 - wiggle)
    frame[F.S_Q_PUMP] = lmin_to_m3s(2.3 + wiggle)
    frame[F.S_Q_BACK] = lmin_to_m3s(2.3)
    frame[F.S_X_HV] = 1193.0
    frame[F.S_SPEED] = rpm_to_hz(4450.0)
    frame[F.S_TEMP] = 310.15
    return frame


def nominal_command():
    command = np.zeros(F.N_ACTUATORS)
    command[[F.A_X_PV_LV, F.A_X_PV_AO, F.A_U_GP, F.A_X_HV, F.A_SAFETY_OPEN, F.A_SPEED]] = (
        0.2, -0.1, 1.0, 1180.0, 1.0, rpm_to_hz(4450.0))
    return command


def run_nominal(supervisor, steps):
    for step in range(steps):
        assert supervisor.check(step * DT_S, nominal_frame(step), F.ALL_VALID) is None


def assert_safe_state(command, x_hv_steps, speed_Hz):
    assert command[F.A_X_PV_LV] == 0.0 and command[F.A_X_PV_AO] == 0.0
    assert command[F.A_U_GP] == 0.0
    assert command[F.A_SAFETY_OPEN] == 0.0
    assert command[F.A_SAFE] == 1.0
    assert command[F.A_X_HV] == x_hv_steps
    assert command[F.A_SPEED] == pytest.approx(speed_Hz)


def test_nominal_frames_pass_and_commands_go_through():
    supervisor = SafetySupervisor()
    run_nominal(supervisor, 100)
    command = nominal_command()
    supervisor.apply(0.05, command)
    np.testing.assert_array_equal(command, nominal_command())
    assert supervisor.warnings() == [] and not supervisor.tripped


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_pressure_trips_in_one_step_into_the_safe_state(value):
    supervisor = SafetySupervisor()
    run_nominal(supervisor, 10)
    supervisor.apply(0.0, nominal_command())
    frame = nominal_frame(10)
    frame[F.S_P_LV] = value
    trip = supervisor.check(10 * DT_S, frame, F.ALL_VALID)
    assert trip is not None and trip.signal == "p_lv_Pa" and "NaN or infinite" in trip.cause
    command = nominal_command()
    command[F.A_X_PV_LV] = 1.0
    supervisor.apply(10 * DT_S, command)
    assert_safe_state(command, 1193.0, rpm_to_hz(4450.0))


def test_level_beyond_trip_limit_trips_and_names_the_value():
    supervisor = SafetySupervisor()
    run_nominal(supervisor, 10)
    frame = nominal_frame(10)
    frame[F.S_H_AO] = mm_to_m(56.0)
    frame[F.S_H_LV] = mm_to_m(35.5)  # keep the step small so the rate check is not what fires
    supervisor.arrays.previous[F.S_H_AO] = mm_to_m(55.5)
    trip = supervisor.check(10 * DT_S, frame, F.ALL_VALID)
    assert trip.cause == "process value beyond its trip limit"
    assert trip.detail == "h_ao_m = 56.0 mm"


def test_level_in_the_warning_band_warns_without_tripping():
    supervisor = SafetySupervisor()
    level_mm = 45.0
    for step in range(400):  # 0.5 mm per step stays under the 2 mm rate limit
        frame = nominal_frame(step)
        level_mm = min(level_mm + 0.5, 47.0)
        frame[F.S_H_AO] = mm_to_m(level_mm + 0.01 * math.sin(step))
        assert supervisor.check(step * DT_S, frame, F.ALL_VALID) is None
    assert supervisor.warnings() == ["h_ao_m"]


def test_implausible_rate_of_change_trips():
    supervisor = SafetySupervisor()
    run_nominal(supervisor, 5)
    frame = nominal_frame(5)
    frame[F.S_P_AO] = gauge_mmhg_to_abs_pa(80.0 + 20.0)  # 20 mmHg in 0.5 ms
    assert supervisor.check(5 * DT_S, frame, F.ALL_VALID).cause == "implausible rate of change"


def test_rate_limit_scales_with_the_periods_since_the_last_frame():
    """After two lost frames the same 20 mmHg change spans 3 periods (6.7 mmHg each): credible; 50 is not."""
    supervisor = SafetySupervisor()
    run_nominal(supervisor, 5)
    for missing in (5, 6):
        assert supervisor.check(missing * DT_S, None, F.ALL_VALID) is None
    frame = nominal_frame(7)
    frame[F.S_P_AO] = gauge_mmhg_to_abs_pa(80.0 + 20.0)
    assert supervisor.check(7 * DT_S, frame, F.ALL_VALID) is None
    frame = nominal_frame(8)
    frame[F.S_P_AO] = gauge_mmhg_to_abs_pa(80.0 + 20.0 + 50.0)
    assert supervisor.check(8 * DT_S, frame, F.ALL_VALID).cause == "implausible rate of change"


def test_frozen_sensor_trips_after_its_window():
    limits = SafetyLimits(frozen_steps=50)
    supervisor = SafetySupervisor(limits)
    frame = nominal_frame(0)
    for step in range(51):  # the first reading, then 50 repeats of it
        varying = nominal_frame(step)
        varying[F.S_P_LV] = frame[F.S_P_LV]
        trip = supervisor.check(step * DT_S, varying, F.ALL_VALID)
        if step < 50:
            assert trip is None
    assert trip is not None and trip.cause == "sensor value frozen" and trip.signal == "p_lv_Pa"


def test_watchdog_trips_after_three_missing_periods():
    supervisor = SafetySupervisor()
    run_nominal(supervisor, 5)
    assert supervisor.check(5 * DT_S, None, 0) is None
    assert supervisor.check(6 * DT_S, None, 0) is None
    trip = supervisor.check(7 * DT_S, None, 0)
    assert trip.cause == "watchdog" and "3 periods" in trip.detail


def test_invalid_bit_counts_towards_the_watchdog():
    supervisor = SafetySupervisor()
    run_nominal(supervisor, 5)
    invalid = F.ALL_VALID & ~(1 << F.S_P_AO)
    trips = [supervisor.check((5 + k) * DT_S, nominal_frame(5 + k), invalid) for k in range(3)]
    assert trips[:2] == [None, None] and trips[2].cause == "watchdog" and trips[2].signal == "p_ao_Pa"


def test_estop_takes_effect_in_the_next_step_and_latches_until_acknowledged():
    supervisor = SafetySupervisor()
    run_nominal(supervisor, 5)
    supervisor.apply(0.0, nominal_command())
    supervisor.estop("operator alice")
    trip = supervisor.check(5 * DT_S, nominal_frame(5), F.ALL_VALID)
    assert trip.cause == "E-stop" and "alice" in trip.detail
    for step in range(6, 20):  # healthy frames do not clear a latched trip
        supervisor.check(step * DT_S, nominal_frame(step), F.ALL_VALID)
        command = nominal_command()
        supervisor.apply(step * DT_S, command)
        assert_safe_state(command, 1193.0, rpm_to_hz(4450.0))
    assert supervisor.acknowledge() is trip
    run_nominal(supervisor, 10)
    command = nominal_command()
    supervisor.apply(0.0, command)
    np.testing.assert_array_equal(command, nominal_command())


def test_hardware_estop_input_trips():
    supervisor = SafetySupervisor()
    frame = nominal_frame(0)
    frame[F.S_ESTOP] = 1.0
    assert supervisor.check(0.0, frame, F.ALL_VALID).signal == "estop_in"


def test_commands_are_clamped_to_table_3_1_and_counted():
    supervisor = SafetySupervisor()
    run_nominal(supervisor, 2)
    command = nominal_command()
    command[F.A_U_GP] = 5.0
    command[F.A_X_HV] = 1500.0
    command[F.A_X_PV_AO] = -1.4
    supervisor.apply(0.0, command)
    assert command[F.A_U_GP] == 3.3 and command[F.A_X_HV] == 1300.0 and command[F.A_X_PV_AO] == -1.0
    assert supervisor.clamp_counts[F.A_U_GP] == 1 and supervisor.clamp_counts[F.A_X_HV] == 1
    assert supervisor.clamp_counts[F.A_X_PV_LV] == 0 and not supervisor.tripped


def test_non_finite_command_is_a_controller_fault_sent_out_as_the_safe_state():
    supervisor = SafetySupervisor()
    run_nominal(supervisor, 2)
    supervisor.apply(0.0, nominal_command())
    command = nominal_command()
    command[F.A_X_PV_LV] = math.nan
    supervisor.apply(DT_S, command)
    assert supervisor.trip.cause == "controller fault" and supervisor.trip.signal == "x_pv_lv"
    assert_safe_state(command, 1193.0, rpm_to_hz(4450.0))


def test_blood_temperature_is_checked_only_in_blood_mode():
    frame = nominal_frame(0)
    frame[F.S_TEMP] = 273.15 + 41.0
    assert SafetySupervisor(SafetyLimits(blood_mode=False)).check(0.0, frame, F.ALL_VALID) is None
    trip = SafetySupervisor(SafetyLimits(blood_mode=True)).check(0.0, frame, F.ALL_VALID)
    assert trip.signal == "blood_temp_K" and trip.detail == "blood_temp_K = 41.0 °C"
