"""Operating ranges and actuator limits: the one place they live (MODEL.md §2, §8; thesis Table 3.1).

Everything that validates input (CLI, protocols, API) or clamps a command reads these.
"""

from typing import NamedTuple

from app.units import M3S_PER_LMIN


class Range(NamedTuple):
    """A closed interval [low, high] in the unit its name gives."""

    low: float
    high: float

    def contains(self, value: float) -> bool:
        """True when low <= value <= high (False for NaN)."""
        return self.low <= value <= self.high


HEART_RATE_BPM = Range(30.0, 220.0)
"""Heart rates the virtual patient accepts, bpm."""

PUMP_SPEED_RPM = Range(0.0, 9000.0)
"""Blood-pump speeds accepted, rpm (the HeartMate 3 HQ data reach 9000 rpm, notes/models.md §3.4)."""

CONTRACTILITY_FACTOR = Range(0.2, 2.5)
"""Factor on the patient's end-systolic pressure-volume relation (the ESPVR's peak pressure, or E_max), −: 1 is the
condition's own. The thesis sets contractility the same way: its full-support patient is 0.43 of the partial one
(ESPVR peak 40 against 92.5 mmHg, notes/models.md §1.1); 0.2 is a near-arrested ventricle, 2.5 room for an
inotropic stimulus."""

SYSTEMIC_RESISTANCE_FACTOR = Range(0.3, 3.0)
"""Factor on the patient's systemic vascular resistance R_s, −: 1 is the condition's own; 0.3 vasodilatory shock
(SVR ~300 dyn·s/cm⁵ against ~1000-1200 at rest), 3 a hypertensive crisis or strong vasoconstriction."""

BLOOD_VOLUME_CHANGE_ML = Range(-1000.0, 1000.0)
"""Blood given (+) or withdrawn (−) relative to the condition, mL (closed circulation only): ± 20 % of an adult's
5 L, from a class III haemorrhage (30-40 % lost counts from a healthy volume) to a large fluid bolus."""

CONDITION_RAMP_S = 5.0
"""A live change of condition moves every patient parameter linearly over this time, s."""

VALVE_AIR_FLOW_M3_S = Range(-34.8 * M3S_PER_LMIN, 72.0 * M3S_PER_LMIN)
"""Pneumatic valve air flow at ISO 6358 reference conditions, m³/s (Table 3.1: −34.8 / 72.0 L/min)."""

GEAR_PUMP_VOLTAGE_V = Range(0.0, 3.3)
"""Gear-pump voltage U_gp, V (Table 3.1)."""

PINCH_VALVE_STEPS = Range(0.0, 1300.0)
"""Pinch-valve slide x_hv, steps of 0.012 mm (Table 3.1)."""

LEVEL_WARN_MM = Range(25.0, 45.0)
"""Fluid-level band of the optimisation (2.59), mm: leaving it is a warning."""

PRESSURE_POLE_RAD_S = Range(-500.0, -10.0)
"""Closed-loop pole of the pressure reference behaviour G_c1 = G_c2, rad/s (Table 3.2: −120; section 4: −70).
Faster than −500 rad/s (time constant 2 ms = 4 steps of 0.5 ms) outruns the MPYE valve's ~80 Hz spool lag
(MODEL.md §2.2); slower than −10 rad/s (1.6 Hz bandwidth) cannot follow a heartbeat's fundamental."""

class LiveParameter(NamedTuple):
    """A parameter an operator may change during a run: its range, unit, and the rate it is ramped at."""

    allowed: Range
    unit: str
    rate_per_s: float | None
    """Largest rate of change, unit per s (None: applied at once)."""
    patient: bool
    """Whether it acts on the virtual patient (refused in a segment without one)."""


PATIENT_INPUTS = ("contractility", "systemic_resistance", "blood_volume_change_mL")
"""The inputs that act on the patient's condition (factors on its parameters, blood given): protocol segment
fields, live parameters, `hmcl simulate` options and study parameters alike."""

LIVE_PARAMETERS = {
    "hr_bpm": LiveParameter(HEART_RATE_BPM, "bpm", 20.0, True),
    "pump_speed_rpm": LiveParameter(PUMP_SPEED_RPM, "rpm", 1000.0, False),
    "contractility": LiveParameter(CONTRACTILITY_FACTOR, "x condition", 0.1, True),
    "systemic_resistance": LiveParameter(SYSTEMIC_RESISTANCE_FACTOR, "x condition", 0.2, True),
    "blood_volume_change_mL": LiveParameter(BLOOD_VOLUME_CHANGE_ML, "mL", 25.0, True),
    "pressure_pole_rad_s": LiveParameter(PRESSURE_POLE_RAD_S, "rad/s", None, False),
}
"""The numeric live parameters of a run, the one table the API's models, the engine's program and the dashboard
read (a 60 -> 120 bpm change takes 3 s; contractility 1 -> 1.5 takes 5 s; 500 mL of blood are given in 20 s, a rapid
infusion; the pressure pole changes the controller's gains at once). The condition (ramped over CONDITION_RAMP_S) is the other live change."""


LEVEL_POLE_RAD_S = Range(-50.0, -0.5)
"""Closed-loop poles of the level reference behaviour G_c3 (state-of-the-art design), rad/s (Table 3.2:
−5, −5.1, −5.2). −50 rad/s is a decade faster than the thesis's level loop and the gear pump's 3.3 V
limit; slower than −0.5 rad/s the level settles in more than about 15 s, longer than a protocol segment."""

SEGMENT_DURATION_S = Range(0.001, 7 * 86400.0)
"""Duration of one protocol segment, s: at least two 0.5 ms steps, at most a week."""

REFERENCE_PRESSURE_MMHG = Range(-20.0, 250.0)
"""Explicit reservoir pressure set-points (reference-step protocols, MODEL.md §10 item 1), mmHg gauge:
physiological pressures with a margin, well inside the supply (+510) and vacuum (−380 mmHg) of Table 2.4."""

ENGINE_STEP_S = 0.5e-3
"""Fixed step of the engine loop, s: 2 kHz, the thesis's solver step on the MicroLabBox (MODEL.md §10)."""

LEVEL_LAW_GAIN = Range(0.0, 2.0)
"""Gains k_p, k_i of the cycle-to-cycle level law (2.62)-(2.64), fraction of the mean level error per beat:
1 clears it in one beat (deadbeat), above 2 the per-beat loop is unstable."""

PRESSURE_LEARNING_GAIN = Range(0.0, 1.0)
"""Gain γ and leakage λ of the pressure learning (control/pressure_learning.py), per beat: γ = 1 would clear the
whole repeating error in one beat, with the noise of that beat learnt in full."""

PRESSURE_LEARNING_LEAD_MS = Range(0.0, 50.0)
"""Lead L and spread half-width W of the pressure learning, ms (the delay, valve lag and 1/a_k0 of a rig are
ten to twenty ms; beyond 50 ms a lead reaches across the LV's ejection)."""

SISO_DESIGN_HEAD_MMHG = Range(1.0, 200.0)
"""Head at which the SISO pinch-valve loop linearises Q_hv = u3 H, mmHg (section 3.2.2: 42.7 partial, 54.0 full)."""

SIMULATION_DURATION_S = Range(0.0, 600.0)
"""Simulated time of one `hmcl simulate` run, s (must be > 0): 10 minutes = 1.2 million 0.5 ms steps,
about 80 MB of recorded waveforms in memory."""

VALVE_SLIDE = Range(-1.0, 1.0)
"""Normalised slide x_pv of a pneumatic proportional valve: −1 full to vacuum, 0 closed (5 V), +1 full to
supply (MODEL.md §2.2; the MPYE takes 0-10 V, 5 V neutral)."""

PREFLIGHT_DURATION_S = Range(0.0, 300.0)
"""Protocol length a pre-flight simulation accepts, s (must be > 0): 5 minutes = 600 000 steps, about 0.1 GB
of recorded closed-loop signals in the worker and some 3 s of computation."""
