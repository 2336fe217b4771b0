"""Closed loop in simulation: patient -> references w -> controller -> simulated rig (with realism) -> Q_p back.

Per 0.5 ms step k (DESIGN.md data flow):

    1. the sensors read the plant state s_k (`realism.measure`: noise, offsets, quantisation);
    2. `loop_step` — the engine's one step, the same code with hardware: the virtual patient advances
       with the pump flow the controller sees, gives w, ẇ and the beat flag; the controller turns the
       sensor frame (delayed by `Realism.delay_steps`) and w into an actuator frame;
    3. the metrics compare w_k and y_ref,k = G_c w (reference.py) with the measured y_k (as the thesis
       did with its sensors, section 2.4.2) and accumulate over the segment's analysis window;
    4. the simulated rig advances to s_{k+1} with the actuator frame (rig.rig_step on the mismatched
       plant parameters, whose spools lag by Realism.valve_time_constant_s).

The loop runs in numba chunk by chunk (`simulate_chunk`); a chunk holds its set-points constant
(patient parameters, heart rate, pump speed, explicit reference pressures). `ClosedLoop` drives the
chunks, keeps every state between them, draws the noise, and records each step.
"""

import time
from typing import NamedTuple

import numpy as np
from numba import njit

from app.engine import frames as F
from app.engine.plant.backflow import pinch_slide_for_conductance
from app.engine.execution import metrics
from app.engine.physiology import patient
from app.engine.plant import realism as R, rig
from app.engine.control import controller as C, level_ilc
from app.engine.control.reference import filter_step, new_state, pressure_filter
from app.engine.limits import ENGINE_STEP_S
from app.engine.physiology.patient_params import load_patient_set
from app.engine.protocols.protocol import Schedule
from app.engine.physiology.pump import flow_step_m3_s
from app.engine.plant.rig_params import NOMINAL_RIG, PINCH_VALVE_RIG
from app.units import mmhg_to_pa, rpm_to_hz

# Columns of the per-step record.
(REC_T, REC_W_LV, REC_W_AO, REC_Y_LV, REC_Y_AO, REC_YREF_LV, REC_YREF_AO, REC_H_LV, REC_H_AO, REC_Q_P, REC_Q_BACK,
 REC_X_HV, REC_X_PV_LV, REC_X_PV_AO, REC_U_GP, REC_MDOT_LV, REC_MDOT_AO, REC_SAT_LV, REC_SAT_AO, REC_SAT_BACK,
 REC_NEW_BEAT, REC_BACK_TARGET, REC_P_LV_TRUE, REC_P_AO_TRUE, REC_H_AO_TRUE) = range(25)
"""t (s); w, y, y_ref for LV and AO (Pa absolute); measured levels (m) and flows (m³/s); pinch-valve
slide command (steps); valve slide commands; U_gp command (V); commanded air mass flows (kg/s);
saturation flags; beat flag; the level law's backflow target (m³/s); the plant's true pressures (Pa
absolute) and AO level (m), before sensor errors."""
N_RECORD = 25
NO_PATIENT_CYCLE_S = 1.0
"""Cycle length the controller is given without a patient, s (the level law then holds the valve)."""
RECORD_NAMES = ("t_s", "w_lv_Pa", "w_ao_Pa", "y_lv_Pa", "y_ao_Pa", "y_ref_lv_Pa", "y_ref_ao_Pa", "h_lv_m",
                "h_ao_m", "q_pump_m3_s", "q_back_m3_s", "x_hv_steps", "x_pv_lv", "x_pv_ao", "u_gp_V",
                "mdot_lv_kg_s", "mdot_ao_kg_s", "sat_lv", "sat_ao", "sat_back", "new_beat", "back_target_m3_s",
                "p_lv_true_Pa", "p_ao_true_Pa", "h_ao_true_m")


class LoopArrays(NamedTuple):
    """Every mutable array of a closed loop (kept between chunks)."""

    plant: np.ndarray
    """Simulated rig state (rig.I_*)."""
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
    sensor_ring: np.ndarray
    """(delay_steps + 1, N_SENSORS) sensor frames; row k % len is the frame measured at step k."""
    actuators: np.ndarray
    """Actuator frame (frames.A_*)."""
    offsets: np.ndarray
    """Pressure-sensor offsets (LV, AO), Pa."""
    filter_ad: np.ndarray
    """Discrete G_c1 = G_c2 state transition (reference.DiscreteFilter.ad)."""
    filter_bd: np.ndarray
    """Discrete G_c1 = G_c2 input vector (reference.DiscreteFilter.bd)."""
    filter_lv: np.ndarray
    """G_c1 filter state."""
    filter_ao: np.ndarray
    """G_c2 filter state."""
    accumulator: np.ndarray
    """Metrics accumulator of the current analysis window (metrics.accumulate)."""
    counters: np.ndarray
    """int64 [steps run]."""


@njit(cache=True)
def loop_step(kind, design, gains, rig_nominal, patient_on, patient_params, hr_bpm, explicit_refs, dt_s, sensors,
              patient_state, patient_out, refs, control, history, actuators):
    """The engine's step: sensor frame in, actuator frame out (written in place); same code paced or not.

    patient_on: the virtual patient advances with the measured pump flow and gives w, ẇ and the beat;
    otherwise explicit_refs (p_LV, p_AO in Pa absolute, h_AO in m) are the references, ẇ = 0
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
    C.controller_step(kind, design, gains, rig_nominal, dt_s, sensors, refs, control, history, actuators)


@njit(cache=True)
def step_with_references(kind, design, gains, rig_nominal, patient_on, patient_params, hr_bpm, explicit_refs, dt_s,
                         sensors, arrays, actuators):
    """loop_step on a LoopArrays, then the reference filters y_ref = G_c w of the characteristic error;
    returns (y_ref LV, y_ref AO) in Pa absolute. What both the fast closed loop and the engine's program run."""
    loop_step(kind, design, gains, rig_nominal, patient_on, patient_params, hr_bpm, explicit_refs, dt_s, sensors,
              arrays.patient, arrays.patient_out, arrays.refs, arrays.control, arrays.history, actuators)
    refs = arrays.refs
    yref_lv = filter_step(arrays.filter_ad, arrays.filter_bd, arrays.filter_lv, refs[C.R_W_LV])
    yref_ao = filter_step(arrays.filter_ad, arrays.filter_bd, arrays.filter_ao, refs[C.R_W_AO])
    return yref_lv, yref_ao


@njit(cache=True)
def simulate_chunk(n_steps, kind, design, gains, rig_nominal, plant_params, realism, patient_on, patient_params,
                   hr_bpm, speed_Hz, explicit_refs, in_window, dt_s, noise, arrays, record):
    """Run n_steps of the closed loop (module docstring); record[i] gets step i's signals (REC_*)."""
    ring = arrays.sensor_ring
    n_ring = ring.shape[0]
    acts = arrays.actuators
    for i in range(n_steps):
        k = arrays.counters[0]
        fresh = ring[k % n_ring]
        R.measure(arrays.plant, realism, arrays.offsets, noise[i], fresh)
        fresh[F.S_T] = k * dt_s
        fresh[F.S_X_HV] = acts[F.A_X_HV]
        fresh[F.S_SPEED] = speed_Hz
        seen = ring[(k - realism.delay_steps) % n_ring] if k >= realism.delay_steps else fresh
        yref_lv, yref_ao = step_with_references(kind, design, gains, rig_nominal, patient_on, patient_params, hr_bpm,
                                                explicit_refs, dt_s, seen, arrays, acts)
        refs = arrays.refs
        ctl = arrays.control
        x_hv = acts[F.A_X_HV] if design == rig.DESIGN_ATRAUMATIC else 0.0
        if in_window:
            metrics.accumulate(arrays.accumulator, refs[C.R_W_LV], fresh[F.S_P_LV], yref_lv, refs[C.R_W_AO],
                               fresh[F.S_P_AO], yref_ao, fresh[F.S_H_AO], x_hv, fresh[F.S_Q_PUMP],
                               fresh[F.S_Q_BACK], ctl[C.C_SAT_LV] != 0.0, ctl[C.C_SAT_AO] != 0.0,
                               ctl[C.C_SAT_BACK] != 0.0)
        rec = record[i]
        rec[REC_T] = k * dt_s
        rec[REC_W_LV] = refs[C.R_W_LV]
        rec[REC_W_AO] = refs[C.R_W_AO]
        rec[REC_Y_LV] = fresh[F.S_P_LV]
        rec[REC_Y_AO] = fresh[F.S_P_AO]
        rec[REC_YREF_LV] = yref_lv
        rec[REC_YREF_AO] = yref_ao
        rec[REC_H_LV] = fresh[F.S_H_LV]
        rec[REC_H_AO] = fresh[F.S_H_AO]
        rec[REC_Q_P] = fresh[F.S_Q_PUMP]
        rec[REC_Q_BACK] = fresh[F.S_Q_BACK]
        rec[REC_X_HV] = x_hv
        rec[REC_X_PV_LV] = acts[F.A_X_PV_LV]
        rec[REC_X_PV_AO] = acts[F.A_X_PV_AO]
        rec[REC_U_GP] = acts[F.A_U_GP] if design == rig.DESIGN_SOTA else 0.0
        rec[REC_MDOT_LV] = ctl[C.C_MDOT_LV]
        rec[REC_MDOT_AO] = ctl[C.C_MDOT_AO]
        rec[REC_SAT_LV] = ctl[C.C_SAT_LV]
        rec[REC_SAT_AO] = ctl[C.C_SAT_AO]
        rec[REC_SAT_BACK] = ctl[C.C_SAT_BACK]
        rec[REC_NEW_BEAT] = refs[C.R_NEW_BEAT]
        rec[REC_BACK_TARGET] = ctl[C.C_BACK_TARGET]
        rec[REC_P_LV_TRUE] = arrays.plant[rig.I_P_LV]
        rec[REC_P_AO_TRUE] = arrays.plant[rig.I_P_AO]
        rec[REC_H_AO_TRUE] = arrays.plant[rig.I_H_AO]
        backflow = acts[F.A_U_GP] if design == rig.DESIGN_SOTA else acts[F.A_X_HV]
        rig.rig_step(arrays.plant, plant_params, design, acts[F.A_X_PV_LV], acts[F.A_X_PV_AO], True, backflow,
                     speed_Hz, dt_s)
        arrays.counters[0] = k + 1


@njit(cache=True)
def _settle_patient(x, p, hm3, n_Hz, hr_bpm, dt_s, n_steps, y, last_q_p, last_head, q_p=0.0):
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


class ClosedLoop:
    """One simulated closed-loop run: holds the set-up, all states, the noise generator and the record."""

    def __init__(self, design: str, controller: str, gains: C.ControlGains, rig_nominal, poles,
                 realism: R.Realism = R.DEFAULT_REALISM, seed: int = 0, dt_s: float = ENGINE_STEP_S):
        """A loop with the plant drawn from realism and seed, levels on target, at rest; `start_patient` (or,
        without a patient, `set_rig_pressures`) then puts it at its initial state."""
        self.design, self.controller, self.dt_s = design, controller, dt_s
        self.kind, self.design_code = C.CONTROLLERS[controller], C.DESIGNS[design]
        self.gains, self.rig_nominal, self.realism = gains, rig_nominal, realism
        self.rng = np.random.default_rng(seed)
        self.plant_params = R.plant_rig(rig_nominal, realism, self.rng)
        control, history = C.new_controller_state(dt_s)
        filt = pressure_filter(poles, dt_s)
        self.arrays = LoopArrays(
            plant=rig.initial_state(self.plant_params, rig_nominal.level_target_m, 0.0),
            patient=np.zeros(patient.N_STATES), patient_out=np.zeros(patient.N_OUTPUTS),
            refs=np.zeros(C.N_REFERENCES), control=control, history=history,
            sensor_ring=np.zeros((realism.delay_steps + 1, F.N_SENSORS)), actuators=np.zeros(F.N_ACTUATORS),
            offsets=R.pressure_offsets_Pa(realism, self.rng), filter_ad=filt.ad, filter_bd=filt.bd,
            filter_lv=new_state(filt), filter_ao=new_state(filt), accumulator=metrics.new_accumulator(),
            counters=np.zeros(1, dtype=np.int64))
        self.patient_started = False
        self.predicted_speed_Hz = np.nan
        self.records: list[np.ndarray] = []

    def start_patient(self, patient_set, params, hr_bpm: float, speed_rpm: float, settle_beats: int) -> None:
        """Start at the periodic state: the patient after settle_beats beats with the HeartMate 3 alone
        (as heart_sim couples them), the rig's pressures and pump flow where the patient is, and, on the
        atraumatic design, the AO level at its phase of the periodic level cycle (mean on target) with
        that cycle in the level law's history and the valve factor β at its pulsation factor
        (level_ilc.pulsation_factor at the balancing slide), so the first beat starts from a balanced valve."""
        x = self.arrays.patient
        x[:] = patient_set.initial_state()
        y = self.arrays.patient_out
        n_cycle = int(round(60.0 / hr_bpm / self.dt_s))
        last_q_p, last_head = np.zeros(n_cycle), np.zeros(n_cycle)
        q_p = _settle_patient(x, params, self.plant_params.hm3, rpm_to_hz(speed_rpm), float(hr_bpm), self.dt_s,
                              settle_beats * n_cycle, y, last_q_p, last_head)
        self.set_rig_pressures(y[patient.Y_P_LV_ABS_PA], y[patient.Y_P_AO_ABS_PA])
        plant = self.arrays.plant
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
                        float(self.arrays.plant[rig.I_Q_P] if q_p_m3_s is None else q_p_m3_s))
        control, history = self.arrays.control, self.arrays.history
        n_last = min(n_cycle, int(control[C.C_HIST_FILL]))
        last = history[level_ilc.HIST_HEAD, (int(control[C.C_HIST_POS]) - 1 - np.arange(n_last)) % history.shape[1]]
        x_hv = control[C.C_X_HV]
        ratio = (level_ilc.pulsation_factor(self.rig_nominal, x_hv, head, self.dt_s)
                 / level_ilc.pulsation_factor(self.rig_nominal, x_hv, last[::-1], self.dt_s)) if n_last > 0 else 1.0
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
        """Initial reservoir pressures (absolute), with the reference filters at rest there."""
        self.arrays.plant[rig.I_P_LV] = p_lv_Pa
        self.arrays.plant[rig.I_P_AO] = p_ao_Pa
        self.arrays.filter_lv[:] = p_lv_Pa
        self.arrays.filter_ao[:] = p_ao_Pa

    @property
    def steps(self) -> int:
        """Steps run so far."""
        return int(self.arrays.counters[0])

    def run(self, n_steps: int, patient_params, hr_bpm: float, speed_rpm: float, in_window: bool,
            explicit_refs=None) -> None:
        """Run n_steps with these set-points held and record them. explicit_refs: (p_LV Pa abs, p_AO Pa abs,
        h_AO m) instead of the patient (patient_params then only fixes the kernel's types)."""
        self.prepare_set_points(patient_params, hr_bpm, speed_rpm, explicit_refs is None)
        noise = self.rng.standard_normal((n_steps, R.N_NOISE))
        record = np.empty((n_steps, N_RECORD))
        refs = np.full(3, np.nan) if explicit_refs is None else np.asarray(explicit_refs, dtype=np.float64)
        simulate_chunk(n_steps, self.kind, self.design_code, self.gains, self.rig_nominal, self.plant_params,
                       self.realism, explicit_refs is None, patient_params, float(hr_bpm), rpm_to_hz(speed_rpm),
                       refs, bool(in_window), self.dt_s, noise, self.arrays, record)
        self.records.append(record)

    def window_metrics(self) -> dict:
        """Metrics of the analysis window accumulated since the last call (metrics.finish), then reset."""
        result = metrics.finish(self.arrays.accumulator, self.dt_s, self.design, self.rig_nominal.level_target_m)
        metrics.reset(self.arrays.accumulator)
        return result

    def record(self) -> dict:
        """Every recorded step as arrays by name (RECORD_NAMES)."""
        data = np.concatenate(self.records) if self.records else np.empty((0, N_RECORD))
        return {name: data[:, i] for i, name in enumerate(RECORD_NAMES)}


RAMP_CHUNK_STEPS = 20
"""During a ramp the set-points are re-read every this many steps (10 ms at 2 kHz)."""

PACED_CHUNK_STEPS = 40
"""A paced run advances in chunks of this many steps (20 ms) and waits for the wall clock in between."""

SETTLE_BEATS = 10
"""Beats the patient runs with the HeartMate 3 alone before the closed loop starts (initial state)."""

PREDICT_BEATS = 3
"""Beats the level-law feedforward runs the patient ahead at a new set-point (`predict_operating_point`)."""


class SegmentResult(NamedTuple):
    """Metrics of one segment's analysis window (MODEL.md §9, metrics.finish)."""

    name: str
    start_s: float
    """Start of the analysis window in protocol time, s."""
    end_s: float
    """End of the analysis window in protocol time, s."""
    metrics: dict


class RunResult(NamedTuple):
    """A protocol run in simulation."""

    protocol: str
    design: str
    controller: str
    segments: list
    """SegmentResult per segment with an analysis window, in order."""
    record: dict
    """Every step's signals by name (RECORD_NAMES)."""
    plant_params: tuple
    """The mismatched RigParams the simulated rig ran with."""


def rig_for_design(design: str):
    """The nominal RigParams of a design (the atraumatic line runs through the pinch valve, section 2.1)."""
    return NOMINAL_RIG if design == "sota" else PINCH_VALVE_RIG


def gains_for(settings, rig_nominal, dt_s: float = ENGINE_STEP_S) -> C.ControlGains:
    """ControlGains from a protocol's ControllerSettings (Table 3.2 poles, level law, SISO head)."""
    return C.control_gains(settings.reference_poles, rig_nominal, settings.level_law.kp, settings.level_law.ki,
                           mmhg_to_pa(settings.siso.design_head_mmHg), dt_s)


def run_protocol(protocol, design: str | None = None, controller: str | None = None, seed: int | None = None,
                 rig_nominal=None, paced: bool = False, dt_s: float = ENGINE_STEP_S) -> RunResult:
    """Run a validated protocol (protocol.Protocol); design, controller and seed override its own.

    rig_nominal: the controller's RigParams (default: `rig_for_design`); the plant is drawn around it.
    paced: hold simulated time to wall-clock time (chunks of PACED_CHUNK_STEPS); else as fast as it runs.
    """
    design = design or protocol.rig
    controller = controller or protocol.controller.kind
    seed = protocol.realism.seed if seed is None else seed
    rig_nominal = rig_for_design(design) if rig_nominal is None else rig_nominal
    poles = protocol.controller.reference_poles
    loop = ClosedLoop(design, controller, gains_for(protocol.controller, rig_nominal, dt_s), rig_nominal, poles,
                      protocol.realism.realism(), seed, dt_s)
    schedule = Schedule(protocol)
    first = schedule.at(0.0)
    if first.patient_params is None:
        loop.set_rig_pressures(*first.references_abs_Pa_m[:2])
    type_params = next((s.kernel_params() for s in (schedule.at(t).patient_set for t in schedule.breakpoints_s)
                        if s is not None), None) or load_patient_set("partial").kernel_params()
    windows = {name: (start, end) for name, start, end in schedule.analysis_windows_s()}
    results = []
    n_total = int(round(schedule.duration_s / dt_s))
    breakpoints = sorted({int(round(t / dt_s)) for t in schedule.breakpoints_s} | {n_total})
    wall_start = time.monotonic()
    for k0, k1 in zip(breakpoints[:-1], breakpoints[1:]):
        k = k0
        while k < k1:
            point = schedule.at(k * dt_s)
            n = min(RAMP_CHUNK_STEPS, k1 - k) if schedule.ramping(k * dt_s) else k1 - k
            if paced:
                n = min(n, PACED_CHUNK_STEPS)
                time.sleep(max(0.0, k * dt_s - (time.monotonic() - wall_start)))
            if point.patient_params is not None and not loop.patient_started:
                loop.start_patient(point.patient_set, point.patient_params, point.hr_bpm, point.pump_speed_rpm,
                                   SETTLE_BEATS)
            if point.patient_params is None:
                loop.run(n, type_params, 60.0, point.pump_speed_rpm, point.in_analysis, point.references_abs_Pa_m)
            else:
                loop.run(n, point.patient_params, point.hr_bpm, point.pump_speed_rpm, point.in_analysis)
            k += n
            name = point.segment_name
            if point.in_analysis and name in windows and k == int(round(windows[name][1] / dt_s)):
                results.append(SegmentResult(name, windows[name][0], windows[name][1], loop.window_metrics()))
    return RunResult(protocol.name, design, controller, results, loop.record(), loop.plant_params)


_ERROR_KEYS = ("e_rmse_mmHg", "e_max_mmHg", "e_star_rmse_mmHg", "e_star_max_mmHg")


def segment_metrics_schema(m: dict) -> dict:
    """A segment's metrics in the run schema of issue 3 (the one the API serves), clinical units."""
    out = {
        "p_lv": {k: m["p_lv"][k] for k in _ERROR_KEYS},
        "p_ao": {k: m["p_ao"][k] for k in _ERROR_KEYS},
        "h_ao": {k: m["h_ao"][k] for k in ("mean_mm", "std_mm", "max_dev_pct")},
    }
    if m["x_hv"] is not None:
        out["x_hv"] = {k: m["x_hv"][k] for k in ("mean_steps", "std_steps")}
    out["q_pump"] = {k: m["q_pump"][k] for k in ("mean_L_min", "min_L_min")}
    out["q_back"] = {"mean_L_min": m["q_back"]["mean_L_min"]}
    out["saturated_fraction"] = dict(m["saturated_fraction"])
    return out


def run_summary(result: RunResult) -> dict:
    """{protocol, design, controller, segments: [{name, start_s, end_s, metrics}]} of a run (issue 3 schema)."""
    return {
        "protocol": result.protocol, "design": result.design, "controller": result.controller,
        "segments": [{"name": s.name, "start_s": s.start_s, "end_s": s.end_s,
                      "metrics": segment_metrics_schema(s.metrics)} for s in result.segments],
    }
