"""A protocol as the engine's step program: virtual patient + controller, fed by real sensor frames.

`ProtocolProgram` is the program the engine's one step runs (execution/step.py) between the safety
supervisor's check of the sensor frame and its guard of the actuator frame. It holds a
`program_state.ProgramState` for its states (patient, controller, reference filters) and set-up (the
patient settled with the HeartMate 3, the level law's history), but not its plant: the plant is
whatever the driver talks to. Its compiled part is `program_step`: `program_state.step_with_references`
(patient with the measured pump flow -> w, ẇ -> controller -> actuator frame, then y_ref = G_c w) and
this program's telemetry columns.

Set-points come from the protocol's schedule, re-read (`prepare`) at its breakpoints and every
`program_state.RAMP_CHUNK_STEPS` steps during a ramp; between two re-reads they are constant, so an
unpaced run computes the steps in between as one compiled chunk (`steps_until_refresh`). Live changes
from an operator (`change`) override the schedule for the rest of the run, ramped at the rates of
`limits.LIVE_PARAMETERS` where a step would be unsafe.
"""

import math
from typing import Any

import numpy as np
from numba import njit

from app.engine.execution import program_state as PS
from app.engine import frames as F
from app.engine.physiology import patient
from app.engine.control import controller as C
from app.engine.control.reference import ReferencePoles
from app.engine.limits import CONDITION_RAMP_S, ENGINE_STEP_S, LIVE_PARAMETERS
from app.engine.physiology.patient_params import load_patient_set, modulated
from app.engine.plant.rig_params import rig_for_design
from app.engine.protocols.protocol import Schedule
from app.units import ml_to_m3, rpm_to_hz

PROGRAM_SIGNALS = (
    ("w_lv_Pa", "Pa"), ("w_ao_Pa", "Pa"), ("w_h_ao_m", "m"), ("y_ref_lv_Pa", "Pa"), ("y_ref_ao_Pa", "Pa"),
    ("hr_bpm", "bpm"), ("new_beat", "1"), ("segment_index", "1"), ("in_analysis", "1"),
    ("mdot_lv_kg_s", "kg/s"), ("mdot_ao_kg_s", "kg/s"), ("sat_lv", "1"), ("sat_ao", "1"), ("sat_back", "1"),
    ("back_target_m3_s", "m3/s"), ("v_lv_m3", "m3"), ("suction_r_Pa_s_m3", "Pa.s/m3"),
)
"""Telemetry columns of the program (after the engine's sensor and actuator columns); suction_r_Pa_s_m3 is the
patient's inlet-obstruction resistance, > 0 while the LV sucks (physiology/suction.py)."""
(P_W_LV, P_W_AO, P_W_H, P_YREF_LV, P_YREF_AO, P_HR, P_NEW_BEAT, P_SEGMENT, P_IN_ANALYSIS, P_MDOT_LV, P_MDOT_AO,
 P_SAT_LV, P_SAT_AO, P_SAT_BACK, P_BACK_TARGET, P_V_LV, P_SUCTION) = range(len(PROGRAM_SIGNALS))

LIVE_CONDITIONS = ("partial", "full")
"""Conditions an operator may switch to during a run (the calibrated sets of app/engine/physiology/data/patients)."""


SETPOINT_FIELDS = ("kind", "design", "gains", "rig_nominal", "patient_on", "patient_params", "hr_bpm", "speed_Hz",
                   "explicit_refs", "segment_index", "in_analysis", "dt_s")
"""The tuple `ProtocolProgram.setpoints` hands the compiled step, in this order (constant between re-reads).
explicit_refs is a tuple of three floats, not an array: the step binds the set-points every period, and numba
counts an array's references at each binding (safety.frame_arrays)."""

NO_EXPLICIT_REFERENCES = (math.nan, math.nan, math.nan)
"""explicit_refs of a segment with a virtual patient."""


@njit(cache=True, inline="always")
def program_step(setpoints, sensors, patient_state, patient_out, refs, control, history, learning, filter_ad,
                 filter_bd, filter_lv, filter_ao, counters, actuators, row):
    """The program's part of one step: references, controller (actuators written in place), its telemetry columns.
    patient_state .. counters: the ProgramArrays, each array passed (safety.frame_arrays says why)."""
    kind, design, gains, rig_nominal, patient_on, patient_params, hr_bpm, speed_Hz, explicit_refs, segment_index, \
        in_analysis, dt_s = setpoints
    row[P_YREF_LV], row[P_YREF_AO] = PS.step_with_references(
        kind, design, gains, rig_nominal, patient_on, patient_params, hr_bpm, explicit_refs, dt_s, sensors,
        patient_state, patient_out, refs, control, history, learning, filter_ad, filter_bd, filter_lv, filter_ao,
        counters, actuators)
    actuators[F.A_SPEED] = speed_Hz
    actuators[F.A_SAFETY_OPEN] = 1.0
    row[P_W_LV] = refs[C.R_W_LV]
    row[P_W_AO] = refs[C.R_W_AO]
    row[P_W_H] = refs[C.R_W_H]
    row[P_HR] = hr_bpm
    row[P_NEW_BEAT] = refs[C.R_NEW_BEAT]
    row[P_SEGMENT] = segment_index
    row[P_IN_ANALYSIS] = in_analysis
    row[P_MDOT_LV] = control[C.C_MDOT_LV]
    row[P_MDOT_AO] = control[C.C_MDOT_AO]
    row[P_SAT_LV] = control[C.C_SAT_LV]
    row[P_SAT_AO] = control[C.C_SAT_AO]
    row[P_SAT_BACK] = control[C.C_SAT_BACK]
    row[P_BACK_TARGET] = control[C.C_BACK_TARGET]
    row[P_V_LV] = patient_out[patient.Y_V_LV_M3] if patient_on else np.nan
    row[P_SUCTION] = patient_out[patient.Y_SUCTION_R_PA_S_PER_M3] if patient_on else 0.0


def _steps_to(t_s: float, dt_s: float) -> int:
    """Index of the first step whose time k dt is at or after t_s."""
    return int(math.ceil(t_s / dt_s - 1e-9))


class _Ramp:
    """A value moving linearly from `start` to `target` at `rate` per s from time `t0_s`."""

    def __init__(self, start: float, target: float, rate: float, t0_s: float) -> None:
        self.start, self.target, self.t0_s = start, target, t0_s
        self.duration_s = abs(target - start) / rate if rate > 0 else 0.0

    def at(self, t_s: float) -> float:
        if self.duration_s <= 0.0 or t_s >= self.t0_s + self.duration_s:
            return self.target
        return self.start + (self.target - self.start) * (t_s - self.t0_s) / self.duration_s

    def done(self, t_s: float) -> bool:
        return t_s >= self.t0_s + self.duration_s


def _blend_params(old, new, fraction: float):
    """Patient kernel parameters a fraction of the way from old to new (field by field)."""
    return type(new)(*(a + (b - a) * fraction for a, b in zip(old, new)))


class ProtocolProgram:
    """A validated protocol run by the engine against any driver (module docstring)."""

    signals = PROGRAM_SIGNALS

    def __init__(self, protocol, design: str | None = None, controller: str | None = None,
                 seed: int | None = None, dt_s: float = ENGINE_STEP_S) -> None:
        self.protocol = protocol
        self.design = design or protocol.rig
        self.controller = controller or protocol.controller.kind
        self.seed = protocol.realism.seed if seed is None else seed
        self.realism = protocol.realism.realism()
        """The simulated rig's realism the protocol asks for (a sim driver is built with it)."""
        self.dt_s = dt_s
        self.rig_nominal = rig_for_design(self.design)
        self.poles = protocol.controller.reference_poles
        self.state = PS.ProgramState(self.design, self.controller, PS.gains_for(protocol.controller, self.rig_nominal,
                                     self.controller, dt_s), self.rig_nominal, self.poles, dt_s)
        self.arrays = self.state.arrays
        self.schedule = Schedule(protocol)
        self.duration_s = self.schedule.duration_s
        self.total_steps = _steps_to(self.duration_s - 1.5 * dt_s, dt_s) + 1
        """Steps of the whole protocol: the last is the first whose time t satisfies t + 1.5 dt ≥ duration."""
        self._breakpoints = sorted(self.schedule.breakpoints_s)
        self._type_params = next((s.kernel_params() for s in (self.schedule.at(t).patient_set
                                                              for t in self._breakpoints) if s is not None),
                                 None) or load_patient_set("partial").kernel_params()
        self._conditions = {name: load_patient_set(name).kernel_params() for name in LIVE_CONDITIONS}
        """Kernel parameters of the conditions a live change may select, read now: no file I/O during the run."""
        self._overrides: dict[str, _Ramp] = {}
        self._condition_ramp: tuple | None = None
        self._condition: str | None = None
        self._t_s = 0.0
        self._last_q_pump: float | None = None
        """The pump flow measured in the last step, m³/s (None before the first: the set-up's own flow is used)."""
        self._next_refresh_s = 0.0
        self._closed = False
        """Whether the running patient's circulation is closed (set when it starts)."""
        first = self.schedule.at(0.0)
        if first.patient_params is None:
            self.state.set_rig_pressures(*first.references_abs_Pa_m[:2])
        self._refresh(0.0)

    def initial_plant_state(self) -> np.ndarray:
        """The rig state the program's set-up assumes (patient-matched pressures, pump flow, levels; or the first
        explicit references): a sim driver starts its plant here; real hardware is brought there by the
        controller itself, its reference filters starting from the measured pressures."""
        return self.state.plant.copy()

    def _refresh(self, t_s: float) -> None:
        """Re-read the schedule (plus live overrides) at t and cache the kernel arguments until the next change."""
        point = self.schedule.at(t_s)
        self.point = point
        scheduled = {"hr_bpm": point.hr_bpm if point.hr_bpm is not None else 60.0,
                     "pump_speed_rpm": point.pump_speed_rpm, "contractility": point.contractility,
                     "systemic_resistance": point.systemic_resistance,
                     "blood_volume_change_mL": point.blood_volume_change_mL}
        self.live = {name: float(ramp.at(t_s)) if (ramp := self._overrides.get(name)) is not None else float(value)
                     for name, value in scheduled.items()}
        """The ramped live parameters in force (limits.LIVE_PARAMETERS names, their units)."""
        params = point.patient_params
        if self._condition_ramp is not None and params is not None:
            old, new, t0 = self._condition_ramp
            params = _blend_params(old, new, min(1.0, (t_s - t0) / CONDITION_RAMP_S))
        self.hr_bpm, self.speed_rpm = self.live["hr_bpm"], self.live["pump_speed_rpm"]
        patient_on = params is not None
        self._condition_params = params
        """The condition's kernel parameters in force (a live condition change blended in), before the factors."""
        params = (modulated(params, self.live["contractility"], self.live["systemic_resistance"]) if patient_on
                  else self._type_params)
        if patient_on and not self.state.patient_started:
            self._closed = point.patient_set.closed
            self.state.start_patient(point.patient_set, params, self.hr_bpm, self.speed_rpm, PS.SETTLE_BEATS,
                                     self._volume_target_m3())
        elif patient_on and self._closed:
            patient.infuse(self.arrays.patient, self._volume_target_m3() - self.arrays.patient[patient.X_BOUNDARY])
        self.state.prepare_set_points(params, self.hr_bpm, self.speed_rpm, patient_on, self._last_q_pump)
        refs = NO_EXPLICIT_REFERENCES if point.references_abs_Pa_m is None else tuple(
            float(v) for v in point.references_abs_Pa_m)
        self.setpoints = (self.state.kind, self.state.design_code, self.state.gains, self.rig_nominal, patient_on,
                          params, self.hr_bpm, rpm_to_hz(self.speed_rpm), refs, float(point.segment_index),
                          1.0 if point.in_analysis else 0.0, self.dt_s)
        """The compiled step's set-point arguments (SETPOINT_FIELDS), constant until the next re-read."""
        ramping = self.schedule.ramping(t_s) or any(not r.done(t_s) for r in self._overrides.values()) or (
            self._condition_ramp is not None and t_s < self._condition_ramp[2] + CONDITION_RAMP_S)
        upcoming = [t for t in self._breakpoints if t > t_s + 0.5 * self.dt_s]
        next_break = upcoming[0] if upcoming else math.inf
        self._next_refresh_s = min(next_break, t_s + PS.RAMP_CHUNK_STEPS * self.dt_s) if ramping else next_break

    def _volume_target_m3(self) -> float:
        """The blood given so far should be this, m³ (the live or scheduled change; X_BOUNDARY holds what was given)."""
        return ml_to_m3(self.live["blood_volume_change_mL"])

    def prepare(self, t_s: float, last_q_pump_m3_s: float) -> None:
        """Before the step at t_s: re-read the set-points if they are due (module docstring). last_q_pump_m3_s: the
        pump flow measured in the step before (NaN before the first), for the level law's feedforward."""
        self._t_s = t_s
        if math.isfinite(last_q_pump_m3_s):
            self._last_q_pump = last_q_pump_m3_s
        if t_s >= self._next_refresh_s - 0.5 * self.dt_s:
            self._refresh(t_s)

    def steps_until_refresh(self, t_s: float) -> int:
        """Steps from t_s (inclusive) with the present set-points: up to the next re-read, at most to the end."""
        last = self.total_steps - _steps_to(t_s, self.dt_s)
        if math.isinf(self._next_refresh_s):
            return max(1, last)
        return max(1, min(last, _steps_to(self._next_refresh_s - 0.5 * self.dt_s, self.dt_s) - _steps_to(t_s,
                                                                                                       self.dt_s)))

    @property
    def patient_on(self) -> bool:
        """Whether the present segment runs the virtual patient."""
        return self.setpoints[SETPOINT_FIELDS.index("patient_on")]

    def is_last_step(self, t_s: float) -> bool:
        """Whether the step at t_s completes the protocol."""
        return t_s + 1.5 * self.dt_s >= self.duration_s

    def change(self, name: str, value: Any) -> tuple[Any, Any]:
        """Live change of a limits.LIVE_PARAMETERS parameter, of the condition (partial | full) or of pressure_learning
        (true | false: mimo-ff's learning of the repeating pressure error on or off; off clears its memory).

        Validated against its range (ValueError naming the value and range); ramped at its rate, a condition over
        CONDITION_RAMP_S; the pressure pole and the learning change the controller gains at once.
        """
        t_s = self._t_s
        if name == "pressure_learning":
            if not isinstance(value, bool):
                raise ValueError(f"pressure_learning {value!r} is not true or false")
            learning = self.protocol.controller.pressure_learning
            old = learning.enabled
            settings = self.protocol.controller.model_copy(
                update={"pressure_learning": learning.model_copy(update={"enabled": value})})
            self.protocol = self.protocol.model_copy(update={"controller": settings})
            self.state.gains = PS.gains_for(settings.model_copy(update={"reference_poles": self.poles}),
                                            self.rig_nominal, self.controller, self.dt_s)
            self._refresh(t_s)
            return old, value
        if name == "condition":
            if value not in self._conditions:
                raise ValueError(f"condition {value!r} is not one of {', '.join(self._conditions)}")
            if not self.patient_on:
                raise ValueError("condition cannot change in a segment without a virtual patient")
            old, new = self._condition_params, self._conditions[value]
            if type(old) is not type(new):
                raise ValueError(f"condition {value!r} uses another patient model than the running one")
            self._condition_ramp = (old, new, t_s)
            old = self._condition or self.point.patient_set.name
            self._condition = value
            self._refresh(t_s)
            return old, value
        if name not in LIVE_PARAMETERS:
            raise ValueError(f"{name!r} cannot be changed live; allowed: {', '.join(LIVE_PARAMETERS)}, condition, "
                             "pressure_learning")
        spec = LIVE_PARAMETERS[name]
        value = float(value)
        if not spec.allowed.contains(value):
            raise ValueError(f"{name} {value:g} {spec.unit} is outside the allowed range "
                             f"{spec.allowed.low:g}-{spec.allowed.high:g} {spec.unit}")
        if spec.patient and not self.patient_on:
            raise ValueError(f"{name} cannot change in a segment without a virtual patient")
        if name == "blood_volume_change_mL" and not self._closed:
            raise ValueError("blood_volume_change_mL needs a condition with a closed circulation (this one has fixed "
                             "venous pressures)")
        if name == "pressure_pole_rad_s":
            poles = ReferencePoles(pressure_pole_rad_s=value, level_poles_rad_s=self.poles.level_poles_rad_s)
            settings = self.protocol.controller.model_copy(update={"reference_poles": poles})
            old = self.poles.pressure_pole_rad_s
            self.poles = poles
            self.state.gains = PS.gains_for(settings, self.rig_nominal, self.controller, self.dt_s)
        else:
            old = self.live[name]
            self._overrides[name] = _Ramp(old, value, spec.rate_per_s, t_s)
        self._refresh(t_s)
        return old, value
