"""Layout of the sensor and actuator frames exchanged with a driver (the hardware interface's state and command).

Frames are float64 numpy arrays of fixed length, indexed by the constants below, SI units. A sensor
frame also carries a validity bit field (bit i set: signal i valid) in a separate integer, as the
UDP target reports it. Pressures are the reservoirs' absolute air pressures (the thesis's outputs
y1, y2, MODEL.md §2.1); levels are fluid heights above the reservoir floor.
"""

from numba import njit

SENSOR_SIGNALS = (
    ("t_s", "s"),                # driver time stamp of the frame
    ("p_lv_Pa", "Pa"),           # LV reservoir air pressure, absolute
    ("p_ao_Pa", "Pa"),           # AO reservoir air pressure, absolute
    ("h_lv_m", "m"),             # LV reservoir fluid level
    ("h_ao_m", "m"),             # AO reservoir fluid level
    ("q_pump_m3_s", "m3/s"),     # blood-pump flow Q_p (Sonoflow CO.55)
    ("q_back_m3_s", "m3/s"),     # backflow: gear pump or pinch-valve line
    ("x_hv_steps", "steps"),     # pinch-valve slide as the stepper reports it
    ("pump_speed_Hz", "1/s"),    # blood-pump speed
    ("blood_temp_K", "K"),       # Pt100 in the heating dome
    ("estop_in", "1"),           # hardware E-stop input: 1 pressed
)
S_T, S_P_LV, S_P_AO, S_H_LV, S_H_AO, S_Q_PUMP, S_Q_BACK, S_X_HV, S_SPEED, S_TEMP, S_ESTOP = range(len(SENSOR_SIGNALS))
N_SENSORS = len(SENSOR_SIGNALS)
ALL_VALID = (1 << N_SENSORS) - 1
"""Validity bit field with every signal valid."""

ACTUATOR_SIGNALS = (
    ("x_pv_lv", "1"),              # LV pneumatic valve slide, normalised −1 (vacuum) .. 1 (supply)
    ("x_pv_ao", "1"),              # AO pneumatic valve slide
    ("u_gp_V", "V"),               # gear-pump voltage (state-of-the-art design)
    ("x_hv_steps", "steps"),       # pinch-valve slide set-point (atraumatic design)
    ("safety_valves_open", "1"),   # 1: pneumatics connected to the reservoirs
    ("pump_speed_Hz", "1/s"),      # blood-pump speed set-point
    ("safe_state", "1"),           # 1: the supervisor holds the rig in its safe state
)
A_X_PV_LV, A_X_PV_AO, A_U_GP, A_X_HV, A_SAFETY_OPEN, A_SPEED, A_SAFE = range(len(ACTUATOR_SIGNALS))
N_ACTUATORS = len(ACTUATOR_SIGNALS)


@njit(cache=True)
def make_safe(command):
    """Turn an actuator frame into the rig's safe state in place (issue 4): safety valves closed, both
    pneumatic valves neutral, gear pump at 0 V; the pinch valve and the blood-pump speed keep their value."""
    command[A_X_PV_LV] = 0.0
    command[A_X_PV_AO] = 0.0
    command[A_U_GP] = 0.0
    command[A_SAFETY_OPEN] = 0.0
    command[A_SAFE] = 1.0
