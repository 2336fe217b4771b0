"""Safety supervisor: sits between controller and driver, every step (DESIGN.md; issue 4).

Per step it (1) checks the sensor frame: validity bits, NaN/inf, the sensor's own range, frozen
values, implausible rates of change, then warn and trip levels of the process; (2) runs the watchdog
(no valid frame for `watchdog_periods` periods trips); (3) honours E-stops (software, from any
client, and the hardware input); (4) clamps every command to Table 3.1 and counts each clamp. A trip
puts the actuator frame into the safe state in the same step — safety valves closed, pneumatic
valves neutral, gear pump at 0 V, pinch valve held where it is, blood-pump speed held (the pump under
test keeps its own controller: stopping it would leave the blood stagnant, and the sealed reservoirs
bound the pressure it can build) — and latches until an operator acknowledges. Each trip is kept
as a `Trip` with its cause and the values that caused it.

The per-signal checks run in one numba kernel over preallocated arrays: no allocation per step.
"""

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from app.engine import frames as F
from app.engine.plant.rig_params import RESERVOIR_HEIGHT_M
from app.engine.limits import ENGINE_STEP_S, GEAR_PUMP_VOLTAGE_V, LEVEL_WARN_MM, PINCH_VALVE_STEPS, PUMP_SPEED_RPM
from app.units import (
    abs_pa_to_gauge_mmhg, celsius_to_kelvin, gauge_mmhg_to_abs_pa, kelvin_to_celsius, lmin_to_m3s, m3s_to_lmin, m_to_mm, mm_to_m, mmhg_to_pa, rpm_to_hz,
)

# Result codes of the sensor check kernel.
OK, WARN, INVALID, NOT_FINITE, SENSOR_RANGE, FROZEN, RATE, TRIP_LIMIT = range(8)
CAUSES = {
    INVALID: "sensor reported invalid",
    NOT_FINITE: "sensor value is NaN or infinite",
    SENSOR_RANGE: "sensor value outside the sensor's range",
    FROZEN: "sensor value frozen",
    RATE: "implausible rate of change",
    TRIP_LIMIT: "process value beyond its trip limit",
}

# Columns of the per-signal limit table.
L_SENSOR_LO, L_SENSOR_HI, L_WARN_LO, L_WARN_HI, L_TRIP_LO, L_TRIP_HI, L_MAX_STEP, L_FROZEN_STEPS = range(8)
_N_LIMIT_COLUMNS = 8


@dataclass(frozen=True)
class SafetyLimits:
    """Process and sensor limits in clinical units (they are shown to and set by people)."""

    pressure_sensor_mmHg: tuple = (-50.0, 300.0)
    """TruWave transducer range, mmHg gauge (datasheet −50 .. +300 mmHg)."""
    pressure_warn_mmHg: tuple = (-20.0, 180.0)
    """Reservoir pressure warning band, mmHg gauge: beyond any physiologic left-heart pressure of the protocols."""
    pressure_trip_mmHg: tuple = (-40.0, 250.0)
    """Reservoir pressure trip band, mmHg gauge: well inside supply (+510) and vacuum (−380), before a pump or bag is overloaded."""
    pressure_max_step_mmHg: float = 15.0
    """Largest credible change in one 0.5 ms step, mmHg (30 000 mmHg/s: ten times an LV's dp/dt max plus sensor noise)."""
    level_sensor_mm: tuple = (0.0, round(m_to_mm(RESERVOIR_HEIGHT_M), 1))
    """Capacitive level sensor span, mm: the reservoir height (rig_params.RESERVOIR_HEIGHT_M, 73 mm)."""
    level_warn_mm: tuple = (LEVEL_WARN_MM.low, LEVEL_WARN_MM.high)
    """Level warning band, mm: the bounds of the optimisation (2.59)."""
    level_trip_mm: tuple = (15.0, 55.0)
    """Level trip band, mm: below ~15 mm the outlet port can draw air into the blood pump (air embolism of the
    circuit); above ~55 mm the fluid nears the pneumatic port of the 73 mm reservoir and the air cushion is down
    to 2/3 of its volume at the target, raising the pressure loop's gain by half."""
    level_max_step_mm: float = 2.0
    """Largest credible level change in one step, mm (4 m/s of the surface: foam or a sensor fault)."""
    flow_sensor_L_min: tuple = (-20.0, 20.0)
    """Clamp-on flow sensor span, L/min."""
    pump_flow_warn_L_min: tuple = (-1.0, 9.0)
    """Pump-flow warning band, L/min: sustained backflow or flows beyond the HeartMate 3's clinical range."""
    pump_flow_trip_L_min: tuple = (-3.0, 12.0)
    """Pump-flow trip band, L/min: pump stopped against a pressurised aorta, or a burst line."""
    temperature_sensor_C: tuple = (0.0, 60.0)
    """Pt100 span used, °C."""
    temperature_warn_C: tuple = (36.0, 38.0)
    """Blood temperature warning band, °C (37 °C nominal, blood mode only)."""
    temperature_trip_C: tuple = (34.0, 40.0)
    """Blood temperature trip band, °C: above ~40 °C proteins and cells are damaged; below 34 °C the test is void."""
    frozen_steps: int = 2000
    """Repeats of a bit-identical reading for this many steps (1 s) mark a noisy analogue sensor as frozen."""
    watchdog_periods: int = 3
    """Consecutive periods without a valid frame that trip the watchdog."""
    blood_mode: bool = False
    """Check the blood temperature (blood at 37 °C) or not (water-glycerol at room temperature)."""


def _limit_table(limits: SafetyLimits) -> np.ndarray:
    """The per-sensor limit table in SI; NaN disables a check, 0 frozen steps disables the frozen check."""
    table = np.full((F.N_SENSORS, _N_LIMIT_COLUMNS), np.nan)
    table[:, L_FROZEN_STEPS] = 0.0
    pressure = [gauge_mmhg_to_abs_pa(v) for v in
                (*limits.pressure_sensor_mmHg, *limits.pressure_warn_mmHg, *limits.pressure_trip_mmHg)]
    level = [mm_to_m(v) for v in (*limits.level_sensor_mm, *limits.level_warn_mm, *limits.level_trip_mm)]
    flow_sensor = [lmin_to_m3s(v) for v in limits.flow_sensor_L_min]
    pump_flow = [lmin_to_m3s(v) for v in (*limits.pump_flow_warn_L_min, *limits.pump_flow_trip_L_min)]
    for index in (F.S_P_LV, F.S_P_AO):
        table[index, :6] = pressure
        table[index, L_MAX_STEP] = mmhg_to_pa(limits.pressure_max_step_mmHg)
        table[index, L_FROZEN_STEPS] = limits.frozen_steps
    for index in (F.S_H_LV, F.S_H_AO):
        table[index, :6] = level
        table[index, L_MAX_STEP] = mm_to_m(limits.level_max_step_mm)
        table[index, L_FROZEN_STEPS] = limits.frozen_steps
    table[F.S_Q_PUMP, :2] = flow_sensor
    table[F.S_Q_PUMP, 2:6] = pump_flow
    table[F.S_Q_BACK, :2] = flow_sensor
    table[F.S_X_HV, :2] = (PINCH_VALVE_STEPS.low, PINCH_VALVE_STEPS.high)
    table[F.S_SPEED, :2] = (rpm_to_hz(PUMP_SPEED_RPM.low), rpm_to_hz(PUMP_SPEED_RPM.high))
    if limits.blood_mode:
        table[F.S_TEMP, :6] = [celsius_to_kelvin(v) for v in
                               (*limits.temperature_sensor_C, *limits.temperature_warn_C, *limits.temperature_trip_C)]
    return table


@njit(cache=True)
def check_sensors(sensors, validity, previous, frozen_count, table, required_mask, periods):
    """Check one sensor frame against the limit table; `periods` (≥ 1) engine periods passed since the frame
    that set `previous`, so the largest credible change is L_MAX_STEP per period (lost frames, a stall).

    Returns (code, signal index, warn bit field). The first failing signal decides the code; later
    signals still update their frozen counters. `required_mask` marks the signals this rig uses.
    """
    code = OK
    culprit = -1
    warn_mask = 0
    for i in range(sensors.shape[0]):
        if not (required_mask >> i) & 1:
            continue
        value = sensors[i]
        if not (validity >> i) & 1:
            result = INVALID
        elif not math.isfinite(value):
            result = NOT_FINITE
        elif value < table[i, L_SENSOR_LO] or value > table[i, L_SENSOR_HI]:
            result = SENSOR_RANGE
        else:
            result = OK
            frozen_limit = table[i, L_FROZEN_STEPS]
            if frozen_limit > 0.0:
                if value == previous[i]:
                    frozen_count[i] += 1
                else:
                    frozen_count[i] = 0
                if frozen_count[i] >= frozen_limit:
                    result = FROZEN
            if result == OK and math.isfinite(previous[i]) and abs(value - previous[i]) > table[i, L_MAX_STEP] * periods:
                result = RATE
            if result == OK and (value < table[i, L_TRIP_LO] or value > table[i, L_TRIP_HI]):
                result = TRIP_LIMIT
            if result == OK and (value < table[i, L_WARN_LO] or value > table[i, L_WARN_HI]):
                warn_mask |= 1 << i
        previous[i] = value
        if result != OK and code == OK:
            code = result
            culprit = i
    return code, culprit, warn_mask


@njit(cache=True)
def clamp_commands(command, low, high, clamp_counts):
    """Clamp every actuator value into [low, high] in place and count each clamp; returns False on a NaN/inf."""
    finite = True
    for i in range(command.shape[0]):
        value = command[i]
        if not math.isfinite(value):
            finite = False
        elif value < low[i]:
            command[i] = low[i]
            clamp_counts[i] += 1
        elif value > high[i]:
            command[i] = high[i]
            clamp_counts[i] += 1
    return finite


def _display_value(index: int, value: float) -> str:
    """A sensor value in the clinical unit a person reads."""
    name = F.SENSOR_SIGNALS[index][0]
    if index in (F.S_P_LV, F.S_P_AO):
        return f"{name} = {abs_pa_to_gauge_mmhg(value):.1f} mmHg"
    if index in (F.S_H_LV, F.S_H_AO):
        return f"{name} = {m_to_mm(value):.1f} mm"
    if index in (F.S_Q_PUMP, F.S_Q_BACK):
        return f"{name} = {m3s_to_lmin(value):.2f} L/min"
    if index == F.S_TEMP:
        return f"{name} = {kelvin_to_celsius(value):.1f} °C"
    return f"{name} = {value:g}"


@dataclass(frozen=True)
class Trip:
    """A latched fault: why, when, and the values that caused it."""

    t_s: float
    cause: str
    signal: str | None
    detail: str
    sensors: tuple = field(repr=False)


class SafetySupervisor:
    """Per-step safety layer with latched trips; owned and called by the engine thread only (except `estop`)."""

    def __init__(self, limits: SafetyLimits = SafetyLimits(), required_signals=None) -> None:
        self.limits = limits
        self._table = _limit_table(limits)
        if required_signals is None:
            required_signals = (F.S_P_LV, F.S_P_AO, F.S_H_LV, F.S_H_AO, F.S_Q_PUMP)
        self._required = sum(1 << i for i in required_signals)
        if limits.blood_mode:
            self._required |= 1 << F.S_TEMP
        self._previous = np.full(F.N_SENSORS, np.nan)
        self._frozen = np.zeros(F.N_SENSORS, dtype=np.int64)
        self._low = np.array([-1.0, -1.0, GEAR_PUMP_VOLTAGE_V.low, PINCH_VALVE_STEPS.low, 0.0,
                              rpm_to_hz(PUMP_SPEED_RPM.low), 0.0])
        self._high = np.array([1.0, 1.0, GEAR_PUMP_VOLTAGE_V.high, PINCH_VALVE_STEPS.high, 1.0,
                               rpm_to_hz(PUMP_SPEED_RPM.high), 1.0])
        self.clamp_counts = np.zeros(F.N_ACTUATORS, dtype=np.int64)
        self.warn_mask = 0
        self.trip: Trip | None = None
        self._missing_periods = 0
        self.frame_usable = False
        """Whether the frame of the last check() may reach the controller: it came and every signal passed. A
        signal invalid for fewer periods than the watchdog allows holds the last command instead."""
        self._t_previous_frame_s = math.nan
        """Sensor time (the frame's own timestamp) of the last frame checked, s: the rate check allows its per-step
        limit for every period of the target's clock since then (lost frames, or a stall the target ran through)."""
        self._estop_source: str | None = None
        self._held_x_hv = math.nan
        self._last_good = np.zeros(F.N_ACTUATORS)
        """The last command that passed the clamp: the safe state holds its pinch valve and pump speed."""

    def warm_up(self) -> None:
        """Load the check and clamp kernels now, on scratch arrays (a live link's first step must not wait for them)."""
        check_sensors(np.zeros(F.N_SENSORS), 0, np.full(F.N_SENSORS, np.nan), np.zeros(F.N_SENSORS, dtype=np.int64),
                      self._table, self._required, 1.0)
        clamp_commands(np.zeros(F.N_ACTUATORS), self._low, self._high, np.zeros(F.N_ACTUATORS, dtype=np.int64))

    @property
    def tripped(self) -> bool:
        """True while a trip is latched."""
        return self.trip is not None

    def estop(self, source: str) -> None:
        """Request an E-stop (any thread, any client); it takes effect at the start of the next step."""
        self._estop_source = source

    def acknowledge(self) -> Trip | None:
        """Clear the latched trip (an operator's acknowledgement); return the trip that was cleared.

        With no trip latched it does nothing and returns None: an acknowledgement must never reset the
        watchdog, the frozen-sensor counters or an E-stop request that has not latched yet."""
        if self.trip is None:
            return None
        cleared, self.trip = self.trip, None
        self._estop_source = None
        self._missing_periods = 0
        self._frozen[:] = 0
        self._previous[:] = np.nan
        self._t_previous_frame_s = math.nan
        return cleared

    def trip_external(self, t_s: float, cause: str, detail: str) -> None:
        """Latch a trip found outside the sensor checks (the engine's overrun policy, an engine error)."""
        self._latch(t_s, cause, None, detail, None)

    def _latch(self, t_s: float, cause: str, signal: str | None, detail: str, sensors) -> None:
        if self.trip is None:
            snapshot = tuple(float(v) for v in sensors) if sensors is not None else ()
            self.trip = Trip(t_s=t_s, cause=cause, signal=signal, detail=detail, sensors=snapshot)

    def check(self, t_s: float, sensors, validity: int) -> Trip | None:
        """Check this step's sensor frame (None: no frame arrived). Returns the trip latched by this step, if any."""
        before = self.trip
        if self._estop_source is not None:
            self._latch(t_s, "E-stop", None, f"pressed by {self._estop_source}", sensors)
        self.frame_usable = False
        if sensors is None:
            self._missing_periods += 1
            if self._missing_periods >= self.limits.watchdog_periods:
                self._latch(t_s, "watchdog", None,
                            f"no valid frame for {self._missing_periods} periods", None)
        else:
            elapsed = sensors[F.S_T] - self._t_previous_frame_s  # the target's clock: what the plant lived through
            periods = max(1.0, round(elapsed / ENGINE_STEP_S)) if math.isfinite(elapsed) else 1.0
            self._t_previous_frame_s = sensors[F.S_T]
            code, culprit, self.warn_mask = check_sensors(
                sensors, validity, self._previous, self._frozen, self._table, self._required, periods)
            self._missing_periods = self._missing_periods + 1 if code == INVALID else 0
            self.frame_usable = code == OK
            if sensors[F.S_ESTOP] >= 0.5:
                self._latch(t_s, "E-stop", "estop_in", "hardware E-stop input", sensors)
            if code in (NOT_FINITE, SENSOR_RANGE, FROZEN, RATE, TRIP_LIMIT):
                self._latch(t_s, CAUSES[code], F.SENSOR_SIGNALS[culprit][0],
                            _display_value(culprit, sensors[culprit]), sensors)
            elif code == INVALID and self._missing_periods >= self.limits.watchdog_periods:
                self._latch(t_s, "watchdog", F.SENSOR_SIGNALS[culprit][0],
                            f"{F.SENSOR_SIGNALS[culprit][0]} invalid for {self._missing_periods} periods", sensors)
            if math.isfinite(sensors[F.S_X_HV]):
                self._held_x_hv = sensors[F.S_X_HV]
        return self.trip if before is None else None

    def warnings(self) -> list[str]:
        """Names of the signals currently in their warning band."""
        return [F.SENSOR_SIGNALS[i][0] for i in range(F.N_SENSORS) if (self.warn_mask >> i) & 1]

    def apply(self, t_s: float, command) -> None:
        """Make the actuator frame safe in place: clamp to Table 3.1, or the safe state while a trip is latched.

        A non-finite command is a controller fault: it trips, and the same step goes out in the safe state.
        In the safe state the pinch valve holds its measured position (else the last good command) and the
        blood-pump speed its last good set-point.
        """
        if self.trip is None:
            if clamp_commands(command, self._low, self._high, self.clamp_counts):
                command[F.A_SAFE] = 0.0
                self._last_good[:] = command
                return
            bad = [F.ACTUATOR_SIGNALS[i][0] for i in range(F.N_ACTUATORS) if not math.isfinite(command[i])]
            self._latch(t_s, "controller fault", bad[0], f"non-finite command for {', '.join(bad)}", None)
        command[:] = self._last_good
        if math.isfinite(self._held_x_hv):
            command[F.A_X_HV] = self._held_x_hv
        command[F.A_X_PV_LV] = 0.0
        command[F.A_X_PV_AO] = 0.0
        command[F.A_U_GP] = 0.0
        command[F.A_SAFETY_OPEN] = 0.0
        command[F.A_SAFE] = 1.0
