"""A protocol as the engine's step program: virtual patient + controller, fed by real sensor frames.

`ProtocolProgram` is what `loop.Engine` runs between the driver's read and the safety layer. It holds
a `closed_loop.ClosedLoop` for its states (patient, controller, reference filters) and set-up (the
patient settled with the HeartMate 3, the level law's history), but not its plant: the plant is
whatever the driver talks to. Each step calls `program_step`, one numba kernel: `closed_loop.loop_step`
(patient with the measured pump flow -> w, ẇ -> controller -> actuator frame) plus the reference
filters y_ref = G_c w for the characteristic error, and fills this program's telemetry columns.

Set-points come from the protocol's schedule, re-read at its breakpoints and every
`closed_loop.RAMP_CHUNK_STEPS` steps during a ramp. Live changes from an operator (`change`) override
the schedule for the rest of the run, ramped at `LIVE_RATES` where a step would be unsafe.
"""

import math
from typing import Any

import numpy as np
from numba import njit

from app.engine.execution import closed_loop as CL
from app.engine import frames as F
from app.engine.physiology import patient
from app.engine.plant import rig
from app.engine.control import controller as C
from app.engine.control.reference import ReferencePoles
from app.engine.limits import CONDITION_RAMP_S, ENGINE_STEP_S, HEART_RATE_BPM, LIVE_RATES, PUMP_SPEED_RPM
from app.engine.physiology.patient_params import load_patient_set
from app.engine.protocols.protocol import Schedule
from app.units import rpm_to_hz

PROGRAM_SIGNALS = (
    ("w_lv_Pa", "Pa"), ("w_ao_Pa", "Pa"), ("w_h_ao_m", "m"), ("y_ref_lv_Pa", "Pa"), ("y_ref_ao_Pa", "Pa"),
    ("hr_bpm", "bpm"), ("new_beat", "1"), ("segment_index", "1"), ("in_analysis", "1"),
    ("mdot_lv_kg_s", "kg/s"), ("mdot_ao_kg_s", "kg/s"), ("sat_lv", "1"), ("sat_ao", "1"), ("sat_back", "1"),
    ("back_target_m3_s", "m3/s"), ("v_lv_m3", "m3"),
)
"""Telemetry columns of the program (after the engine's sensor and actuator columns)."""
(P_W_LV, P_W_AO, P_W_H, P_YREF_LV, P_YREF_AO, P_HR, P_NEW_BEAT, P_SEGMENT, P_IN_ANALYSIS, P_MDOT_LV, P_MDOT_AO,
 P_SAT_LV, P_SAT_AO, P_SAT_BACK, P_BACK_TARGET, P_V_LV) = range(len(PROGRAM_SIGNALS))

LIVE_CONDITIONS = ("partial", "full")
"""Conditions an operator may switch to during a run (the calibrated sets of app/engine/physiology/data/patients)."""


@njit(cache=True)
def program_step(kind, design, gains, rig_nominal, patient_on, patient_params, hr_bpm, speed_Hz, explicit_refs,
                 dt_s, sensors, arrays, actuators, row):
    """One engine step of the program: loop_step with the reference filters, pump speed and safety valves open, the row."""
    row[P_YREF_LV], row[P_YREF_AO] = CL.step_with_references(kind, design, gains, rig_nominal, patient_on,
                                                             patient_params, hr_bpm, explicit_refs, dt_s, sensors,
                                                             arrays, actuators)
    actuators[F.A_SPEED] = speed_Hz
    actuators[F.A_SAFETY_OPEN] = 1.0
    refs, ctl = arrays.refs, arrays.control
    row[P_W_LV] = refs[C.R_W_LV]
    row[P_W_AO] = refs[C.R_W_AO]
    row[P_W_H] = refs[C.R_W_H]
    row[P_HR] = hr_bpm
    row[P_NEW_BEAT] = refs[C.R_NEW_BEAT]
    row[P_MDOT_LV] = ctl[C.C_MDOT_LV]
    row[P_MDOT_AO] = ctl[C.C_MDOT_AO]
    row[P_SAT_LV] = ctl[C.C_SAT_LV]
    row[P_SAT_AO] = ctl[C.C_SAT_AO]
    row[P_SAT_BACK] = ctl[C.C_SAT_BACK]
    row[P_BACK_TARGET] = ctl[C.C_BACK_TARGET]
    row[P_V_LV] = arrays.patient_out[patient.Y_V_LV_M3] if patient_on else np.nan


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
        self.dt_s = dt_s
        self.rig_nominal = CL.rig_for_design(self.design)
        self.poles = protocol.controller.reference_poles
        self.loop = CL.ClosedLoop(self.design, self.controller, CL.gains_for(protocol.controller, self.rig_nominal,
                                  dt_s), self.rig_nominal, self.poles, protocol.realism.realism(), self.seed, dt_s)
        self.schedule = Schedule(protocol)
        self.duration_s = self.schedule.duration_s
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
        """The last measured pump flow, m³/s (None before the first step: the set-up's own flow is used)."""
        self._next_refresh_s = 0.0
        self._refresh(0.0)

    def initial_plant_state(self) -> np.ndarray:
        """The rig state the program's set-up assumes (patient-matched pressures, pump flow, levels): a sim
        driver starts its plant here; real hardware is brought there by the controller itself."""
        return self.loop.arrays.plant.copy()

    def warm_up(self) -> None:
        """Load the step kernel now (from numba's cache, or compiled on a cold one), so that a live link's first
        step does not wait for it: one step from the set-up's rig state on scratch copies, thrown away."""
        loop, plant = self.loop, self.loop.arrays.plant
        sensors = np.zeros(F.N_SENSORS)
        for sensor, state in ((F.S_P_LV, rig.I_P_LV), (F.S_P_AO, rig.I_P_AO), (F.S_H_LV, rig.I_H_LV),
                              (F.S_H_AO, rig.I_H_AO), (F.S_Q_PUMP, rig.I_Q_P), (F.S_Q_BACK, rig.I_Q_BACK)):
            sensors[sensor] = plant[state]
        sensors[F.S_SPEED] = rpm_to_hz(self.speed_rpm)
        scratch = CL.LoopArrays(*(np.copy(array) for array in loop.arrays))
        program_step(loop.kind, loop.design_code, loop.gains, self.rig_nominal, self._patient_on, self._params,
                     self.hr_bpm, rpm_to_hz(self.speed_rpm), self._refs, self.dt_s, sensors, scratch,
                     np.zeros(F.N_ACTUATORS), np.zeros(len(self.signals)))

    def _refresh(self, t_s: float) -> None:
        """Re-read the schedule (plus live overrides) at t and cache the kernel arguments until the next change."""
        point = self.schedule.at(t_s)
        self.point = point
        if point.patient_params is not None and not self.loop.patient_started:
            self.loop.start_patient(point.patient_set, point.patient_params, point.hr_bpm, point.pump_speed_rpm,
                                    CL.SETTLE_BEATS)
        hr = point.hr_bpm if point.hr_bpm is not None else 60.0
        speed_rpm = point.pump_speed_rpm
        if "hr_bpm" in self._overrides:
            hr = self._overrides["hr_bpm"].at(t_s)
        if "pump_speed_rpm" in self._overrides:
            speed_rpm = self._overrides["pump_speed_rpm"].at(t_s)
        params = point.patient_params
        if self._condition_ramp is not None and params is not None:
            old, new, t0 = self._condition_ramp
            params = _blend_params(old, new, min(1.0, (t_s - t0) / CONDITION_RAMP_S))
        self.hr_bpm, self.speed_rpm = float(hr), float(speed_rpm)
        self._patient_on = params is not None
        self._params = params if params is not None else self._type_params
        self.loop.prepare_set_points(self._params, self.hr_bpm, self.speed_rpm, self._patient_on, self._last_q_pump)
        self._refs = (np.full(3, np.nan) if point.references_abs_Pa_m is None
                      else np.asarray(point.references_abs_Pa_m, dtype=np.float64))
        ramping = self.schedule.ramping(t_s) or any(not r.done(t_s) for r in self._overrides.values()) or (
            self._condition_ramp is not None and t_s < self._condition_ramp[2] + CONDITION_RAMP_S)
        upcoming = [t for t in self._breakpoints if t > t_s + 0.5 * self.dt_s]
        next_break = upcoming[0] if upcoming else math.inf
        self._next_refresh_s = min(next_break, t_s + CL.RAMP_CHUNK_STEPS * self.dt_s) if ramping else next_break

    def step(self, t_s: float, sensors: np.ndarray, command: np.ndarray, row: np.ndarray) -> bool:
        """Compute this step's actuator frame into command and fill row; False once the protocol is over."""
        self._t_s = t_s
        self._last_q_pump = sensors[F.S_Q_PUMP]
        if t_s >= self._next_refresh_s - 0.5 * self.dt_s:
            self._refresh(t_s)
        loop = self.loop
        program_step(loop.kind, loop.design_code, loop.gains, self.rig_nominal, self._patient_on, self._params,
                     self.hr_bpm, rpm_to_hz(self.speed_rpm), self._refs, self.dt_s, sensors, loop.arrays, command,
                     row)
        row[P_SEGMENT] = self.point.segment_index
        row[P_IN_ANALYSIS] = 1.0 if self.point.in_analysis else 0.0
        return t_s + 1.5 * self.dt_s < self.duration_s

    def change(self, name: str, value: Any) -> tuple[Any, Any]:
        """Live change of hr_bpm, pump_speed_rpm, condition (partial | full) or pressure_pole_rad_s.

        Validated against limits.py (ValueError naming the value and range); heart rate and speed ramp at
        LIVE_RATES, a condition over CONDITION_RAMP_S; a pole changes the controller gains at once.
        """
        t_s = self._t_s
        if name in LIVE_RATES:
            allowed = HEART_RATE_BPM if name == "hr_bpm" else PUMP_SPEED_RPM
            unit = "bpm" if name == "hr_bpm" else "rpm"
            value = float(value)
            if not allowed.contains(value):
                raise ValueError(f"{name} {value:g} {unit} is outside the allowed range "
                                 f"{allowed.low:g}-{allowed.high:g} {unit}")
            if name == "hr_bpm" and not self._patient_on:
                raise ValueError("hr_bpm cannot change in a segment without a virtual patient")
            old = self.hr_bpm if name == "hr_bpm" else self.speed_rpm
            self._overrides[name] = _Ramp(old, value, LIVE_RATES[name], t_s)
        elif name == "condition":
            if value not in self._conditions:
                raise ValueError(f"condition {value!r} is not one of {', '.join(self._conditions)}")
            if not self._patient_on:
                raise ValueError("condition cannot change in a segment without a virtual patient")
            old, new = self._params, self._conditions[value]
            if type(old) is not type(new):
                raise ValueError(f"condition {value!r} uses another patient model than the running one")
            self._condition_ramp = (old, new, t_s)
            old = self._condition or self.point.patient_set.name
            self._condition = value
        elif name == "pressure_pole_rad_s":
            poles = ReferencePoles(pressure_pole_rad_s=float(value), level_poles_rad_s=self.poles.level_poles_rad_s)
            settings = self.protocol.controller.model_copy(update={"reference_poles": poles})
            old = self.poles.pressure_pole_rad_s
            self.poles = poles
            self.loop.gains = CL.gains_for(settings, self.rig_nominal, self.dt_s)
        else:
            raise ValueError(f"{name!r} cannot be changed live; allowed: hr_bpm, pump_speed_rpm, condition, "
                             "pressure_pole_rad_s")
        self._refresh(t_s)
        return old, value
