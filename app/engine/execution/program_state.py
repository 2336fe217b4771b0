"""The state a step program carries between steps: the virtual patient, the references, the controller, G_c.

`ProgramState` builds it for one design and controller and puts it at its initial state: the patient
settled with the HeartMate 3 (`start_patient`), or, without a patient, the rig pressures of the first
explicit references (`set_rig_pressures`); `initial_plant_state(plant_params)` is the rig state that set-up
assumes (a simulated rig starts there). `loop_step` is the program's part of the engine's one step: the
patient advances with the measured pump flow and gives w, ẇ and the beat flag, the controller turns the
sensor frame and w into an actuator frame. The plant is not here: it is whatever the driver talks to.
"""

from typing import NamedTuple

import numpy as np
from numba import njit

from app.engine import frames as F
from app.engine.control import controller as C, level_ilc, mimo
from app.engine.control.reference import filter_step, new_state, pressure_filter
from app.engine.limits import ENGINE_STEP_S
from app.engine.physiology import patient
from app.engine.physiology.pump import flow_step_m3_s
from app.engine.plant import rig
from app.engine.plant.backflow import pinch_slide_for_conductance
from app.units import mmhg_to_pa, rpm_to_hz

NO_PATIENT_CYCLE_S = 1.0
"""Cycle length the controller is given without a patient, s (the level law then holds the valve)."""


class ProgramArrays(NamedTuple):
    """Every mutable array of a step program (kept between steps)."""

    patient: np.ndarray
    """Virtual patient state (patient.X_*)."""
    patient_out: np.ndarray
    """Virtual patient outputs of the last step (patient.Y_*)."""
    refs: np.ndarray
    """Reference frame (controller.R_*)."""
    control: np.ndarray
    """Controller state (controller.C_*)."""
    history: np.ndarray
    """Controller history ring (level_ilc)."""
    learning: np.ndarray
    """Pressure learning memory over the cardiac phase (pressure_learning), Pa/s."""
    filter_ad: np.ndarray
    """Discrete G_c1 = G_c2 state transition (reference.DiscreteFilter.ad)."""
    filter_bd: np.ndarray
    """Discrete G_c1 = G_c2 input vector (reference.DiscreteFilter.bd)."""
    filter_lv: np.ndarray
    """G_c1 filter state."""
    filter_ao: np.ndarray
    """G_c2 filter state."""
    counters: np.ndarray
    """int64 [program steps run]: the reference filters start from the first step's measured pressures."""


@njit(cache=True, inline="always")
def loop_step(kind, design, gains, rig_nominal, patient_on, patient_params, hr_bpm, explicit_refs, dt_s, sensors,
              patient_state, patient_out, refs, control, history, learning, actuators):
    """The engine's step: sensor frame in, actuator frame out (written in place); same code paced or not.

    patient_on: the virtual patient advances with the measured pump flow and gives w, ẇ and the beat;
    otherwise explicit_refs (a tuple: p_LV, p_AO in Pa absolute, h_AO in m) are the references, ẇ = 0
    (reference-step experiments, MODEL.md §10 item 1). The level target is h_dmd (Table 2.4) with a
    patient.
    """
    if patient_on:
        new_beat = patient.patient_step(patient_state, patient_params, sensors[F.S_Q_PUMP], hr_bpm, dt_s,
                                        patient_out)
        refs[C.R_W_LV] = patient_out[patient.Y_P_LV_ABS_PA]
        refs[C.R_W_AO] = patient_out[patient.Y_P_AO_ABS_PA]
        refs[C.R_W_H] = rig_nominal.level_target_m
        refs[C.R_DW_LV] = patient_out[patient.Y_DP_LV_PA_S]
        refs[C.R_DW_AO] = patient_out[patient.Y_DP_AO_PA_S]
        refs[C.R_CYCLE_S] = 60.0 / hr_bpm
        refs[C.R_NEW_BEAT] = 1.0 if new_beat else 0.0
    else:
        refs[C.R_W_LV] = explicit_refs[0]
        refs[C.R_W_AO] = explicit_refs[1]
        refs[C.R_W_H] = explicit_refs[2]
        refs[C.R_DW_LV] = 0.0
        refs[C.R_DW_AO] = 0.0
        refs[C.R_CYCLE_S] = NO_PATIENT_CYCLE_S
        refs[C.R_NEW_BEAT] = 0.0
    C.controller_step(kind, design, gains, rig_nominal, dt_s, sensors, refs, control, history, learning, actuators)


@njit(cache=True, inline="always")
def step_with_references(kind, design, gains, rig_nominal, patient_on, patient_params, hr_bpm, explicit_refs, dt_s,
                         sensors, patient_state, patient_out, refs, control, history, learning, filter_ad, filter_bd,
                         filter_lv, filter_ao, counters, actuators):
    """loop_step, then the reference filters y_ref = G_c w of the characteristic error (at rest at the measured
    pressures on the first step); returns (y_ref LV, y_ref AO) in Pa absolute. patient_state .. counters: the
    ProgramArrays, each array passed (safety.frame_arrays says why)."""
    loop_step(kind, design, gains, rig_nominal, patient_on, patient_params, hr_bpm, explicit_refs, dt_s, sensors,
              patient_state, patient_out, refs, control, history, learning, actuators)
    if counters[0] == 0:  # G_c at rest at the rig's measured pressures, whatever the rig was set to
        filter_lv[:] = sensors[F.S_P_LV]
        filter_ao[:] = sensors[F.S_P_AO]
    counters[0] += 1
    yref_lv = filter_step(filter_ad, filter_bd, filter_lv, refs[C.R_W_LV])
    yref_ao = filter_step(filter_ad, filter_bd, filter_ao, refs[C.R_W_AO])
    return yref_lv, yref_ao


@njit(cache=True)
def _settle_patient(x, p, hm3, n_Hz, hr_bpm, dt_s, n_steps, y, last_q_p, last_head, q_p):
    """Patient + HeartMate 3 without the rig for n_steps from pump flow q_p (as heart_sim couples them);
    returns the final Q_p.

    The last len(last_q_p) steps' pump flow and head P_AO − P_LV (m³/s, Pa) are written out.
    """
    n_last = last_q_p.shape[0]
    for i in range(n_steps):
        patient.patient_step(x, p, q_p, hr_bpm, dt_s, y)
        q_p = flow_step_m3_s(hm3, n_Hz, q_p, y[patient.Y_P_AO_PA] - y[patient.Y_P_LV_PA], dt_s)
        j = i - (n_steps - n_last)
        if j >= 0:
            last_q_p[j] = q_p
            last_head[j] = y[patient.Y_P_AO_PA] - y[patient.Y_P_LV_PA]
    return q_p


def periodic_level_cycle_m(q_p_m3_s: np.ndarray, head_Pa: np.ndarray, area_m2: float, dt_s: float) -> np.ndarray:
    """AO level excursion over one cycle, zero mean, m, with the backflow a constant conductance.

    The pinch valve held for the beat passes Q_hv ≈ Q̄_p H/H̄ (the level law's model, (2.62)), so
    h(t) − h̄ = ∫(Q_p − Q_hv) dt / A minus its mean: where the level of the periodic closed loop stands
    in each phase of the beat.
    """
    q_back = np.mean(q_p_m3_s) * head_Pa / np.mean(head_Pa)
    excursion = np.cumsum(q_p_m3_s - q_back) * dt_s / area_m2
    return excursion - np.mean(excursion)


class ProgramState:
    """A step program's set-up and state for one design and controller (module docstring)."""

    def __init__(self, design: str, controller: str, gains: C.ControlGains, rig_nominal, poles,
                 dt_s: float = ENGINE_STEP_S):
        """A program at rest with the levels on target; `start_patient` (or, without a patient, `set_rig_pressures`)
        then puts it at its initial state."""
        self.design, self.controller, self.dt_s = design, controller, dt_s
        self.kind, self.design_code = C.CONTROLLERS[controller], rig.DESIGNS[design]
        self.gains, self.rig_nominal = gains, rig_nominal
        control, history, learning = C.new_controller_state(dt_s)
        filt = pressure_filter(poles, dt_s)
        self.arrays = ProgramArrays(
            patient=np.zeros(patient.N_STATES), patient_out=np.zeros(patient.N_OUTPUTS),
            refs=np.zeros(C.N_REFERENCES), control=control, history=history, learning=learning,
            filter_ad=filt.ad, filter_bd=filt.bd,
            filter_lv=new_state(filt), filter_ao=new_state(filt), counters=np.zeros(1, dtype=np.int64))
        self.plant = rig.initial_state(rig_nominal, rig_nominal.level_target_m, 0.0)
        """The rig state the set-up assumes (rig.I_*): where a simulated rig starts."""
        self.patient_started = False
        self.predicted_speed_Hz = np.nan

    def start_patient(self, patient_set, params, hr_bpm: float, speed_rpm: float, settle_beats: int,
                      volume_change_m3: float = 0.0) -> None:
        """Start at the periodic state: the patient (with volume_change_m3 of blood given, closed circulation: see
        patient.infuse) after settle_beats beats with the HeartMate 3 alone
        (as heart_sim couples them), the rig's pressures and pump flow where the patient is, and, on the
        atraumatic design, the AO level at its phase of the periodic level cycle (mean on target) with
        that cycle in the level law's history and the valve factor β at its pulsation factor
        (level_ilc.pulsation_factor at the balancing slide), so the first beat starts from a balanced valve."""
        x = self.arrays.patient
        x[:] = patient_set.initial_state()
        if volume_change_m3 != 0.0:
            patient.infuse(x, volume_change_m3)
        y = self.arrays.patient_out
        n_cycle = int(round(60.0 / hr_bpm / self.dt_s))
        last_q_p, last_head = np.zeros(n_cycle), np.zeros(n_cycle)
        q_p = _settle_patient(x, params, self.rig_nominal.hm3, rpm_to_hz(speed_rpm), float(hr_bpm), self.dt_s,
                              settle_beats * n_cycle, y, last_q_p, last_head, 0.0)  # from rest; q_p given: one compile
        self.set_rig_pressures(y[patient.Y_P_LV_ABS_PA], y[patient.Y_P_AO_ABS_PA])
        plant = self.plant
        plant[rig.I_Q_P] = q_p
        if self.design_code == rig.DESIGN_ATRAUMATIC:
            target = self.rig_nominal.level_target_m
            cycle = target + periodic_level_cycle_m(last_q_p, last_head, self.rig_nominal.area_m2, self.dt_s)
            plant[rig.I_H_AO] = cycle[-1]
            plant[rig.I_H_LV] = 2.0 * target - cycle[-1]
            q_back = np.mean(last_q_p) * last_head / np.mean(last_head)
            plant[rig.I_Q_BACK] = q_back[-1]
            control = self.arrays.control
            speed_Hz = rpm_to_hz(speed_rpm)
            control[C.C_HIST_POS], control[C.C_HIST_FILL] = level_ilc.history_load(
                self.arrays.history, cycle, last_q_p, last_head, q_back, speed_Hz)
            control[C.C_SPEED_AT_UPDATE] = speed_Hz
            mean_head = np.mean(last_head)
            x_balanced = pinch_slide_for_conductance(self.rig_nominal, np.mean(last_q_p) / mean_head, mean_head)
            control[C.C_BETA] = level_ilc.pulsation_factor(self.rig_nominal, x_balanced, last_head, self.dt_s)
        self.patient_started = True

    def predict_operating_point(self, params, hr_bpm: float, speed_rpm: float, q_p_m3_s: float | None = None) -> None:
        """Level-law feedforward of a set-point change (atraumatic design): the patient model, from its present
        state, run with the HeartMate 3's nominal model for PREDICT_BEATS beats at the new parameters and
        speed (the engine knows them in advance); the last beat's mean pump flow and mean head go into the
        reference frame (R_FF_*), where the level law takes them when the pump speed changes, with the change
        of the pinch line's pulsation factor from the last measured cycle's heads to the predicted ones."""
        x, y = self.arrays.patient.copy(), self.arrays.patient_out.copy()
        n_cycle = int(round(60.0 / hr_bpm / self.dt_s))
        q_p, head = np.zeros(n_cycle), np.zeros(n_cycle)
        _settle_patient(x, params, self.rig_nominal.hm3, rpm_to_hz(speed_rpm), float(hr_bpm), self.dt_s,
                        PREDICT_BEATS * n_cycle, y, q_p, head,
                        float(self.plant[rig.I_Q_P] if q_p_m3_s is None else q_p_m3_s))
        control, history = self.arrays.control, self.arrays.history
        n_last = min(n_cycle, int(control[C.C_HIST_FILL]))
        last = history[level_ilc.HIST_HEAD, (int(control[C.C_HIST_POS]) - 1 - np.arange(n_last)) % history.shape[1]]
        x_hv = control[C.C_X_HV]
        ratio = (level_ilc.pulsation_factor(self.rig_nominal, x_hv, head, self.dt_s)
                 / level_ilc.pulsation_factor(self.rig_nominal, x_hv, np.ascontiguousarray(last[::-1]),
                                              self.dt_s)) if n_last > 0 else 1.0  # contiguous: one specialisation
        refs = self.arrays.refs
        refs[C.R_FF_SPEED], refs[C.R_FF_Q_P], refs[C.R_FF_HEAD] = rpm_to_hz(speed_rpm), np.mean(q_p), np.mean(head)
        refs[C.R_FF_BETA_RATIO] = ratio
        self.predicted_speed_Hz = rpm_to_hz(speed_rpm)

    def prepare_set_points(self, patient_params, hr_bpm: float, speed_rpm: float, patient_on: bool,
                           q_p_m3_s: float | None = None) -> None:
        """Before the loop runs at new set-points: on the atraumatic design, a pump-speed change gets the level
        law's feedforward (`predict_operating_point`, from pump flow q_p_m3_s, default the plant's)."""
        if (self.design_code == rig.DESIGN_ATRAUMATIC and patient_on and self.patient_started
                and not abs(rpm_to_hz(speed_rpm) - self.predicted_speed_Hz) <= level_ilc.SPEED_TRIGGER_HZ):
            self.predict_operating_point(patient_params, hr_bpm, speed_rpm, q_p_m3_s)

    def set_rig_pressures(self, p_lv_Pa: float, p_ao_Pa: float) -> None:
        """Initial reservoir pressures (absolute) the set-up assumes."""
        self.plant[rig.I_P_LV] = p_lv_Pa
        self.plant[rig.I_P_AO] = p_ao_Pa


RAMP_CHUNK_STEPS = 20
"""During a ramp the set-points are re-read every this many steps (10 ms at 2 kHz)."""

SETTLE_BEATS = 10
"""Beats the patient runs with the HeartMate 3 alone before the closed loop starts (initial state)."""

PREDICT_BEATS = 3
"""Beats the level-law feedforward runs the patient ahead at a new set-point (`predict_operating_point`)."""


def gains_for(settings, rig_nominal, controller: str, dt_s: float = ENGINE_STEP_S) -> C.ControlGains:
    """ControlGains of a controller (CONTROLLERS name) from a protocol's ControllerSettings (Table 3.2 poles, level
    law, SISO head, pressure learning); the SISO pressure PI is tuned only for siso, the learning and the level trim
    run only in mimo-ff."""
    return C.control_gains(settings.reference_poles, rig_nominal, settings.level_law.kp, settings.level_law.ki,
                           mmhg_to_pa(settings.siso.design_head_mmHg), dt_s, siso_tuned=controller == "siso",
                           learning=settings.pressure_learning if controller == "mimo-ff" else None,
                           level_trim_1_s=mimo.LEVEL_TRIM_RATE_1_S if controller == "mimo-ff" else 0.0)
