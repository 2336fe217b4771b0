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

VALVE_AIR_FLOW_M3_S = Range(-34.8 * M3S_PER_LMIN, 72.0 * M3S_PER_LMIN)
"""Pneumatic valve air flow at ISO 6358 reference conditions, m³/s (Table 3.1: −34.8 / 72.0 L/min)."""

GEAR_PUMP_VOLTAGE_V = Range(0.0, 3.3)
"""Gear-pump voltage U_gp, V (Table 3.1)."""

PINCH_VALVE_STEPS = Range(0.0, 1300.0)
"""Pinch-valve slide x_hv, steps of 0.012 mm (Table 3.1)."""

LEVEL_WARN_MM = Range(25.0, 45.0)
"""Fluid-level band of the optimisation (2.59), mm: leaving it is a warning."""
