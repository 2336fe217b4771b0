"""SI signals -> clinical columns at the edges a person sees (exports, pre-flight plots).

Inside the engine a signal carries an SI unit (its name ends in it: `p_lv_Pa`, `h_ao_m`). At an edge
it becomes the clinical unit, renamed to match: Pa -> mmHg gauge (`p_lv_mmHg`; every pressure signal
of the engine is an absolute reservoir or reference pressure, app/engine/frames.py), m -> mm,
m³/s -> L/min, m³ -> mL, 1/s (revolutions) -> rpm, Pa·s/m³ -> mmHg·s/mL. Other units (s, V, kg/s, steps, 1)
pass unchanged.
Every conversion is a function of app/units.py.
"""

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from app.units import abs_pa_to_gauge_mmhg, hz_to_rpm, m3_to_ml, m3s_to_lmin, m_to_mm, pa_s_per_m3_to_mmhg_s_per_ml


class Conversion(NamedTuple):
    """How one SI unit is shown: its name suffix, the clinical suffix and unit, and the conversion."""

    si_suffix: str
    clinical_suffix: str
    clinical_unit: str
    convert: Callable


CONVERSIONS = {
    "Pa": Conversion("_Pa", "_mmHg", "mmHg", abs_pa_to_gauge_mmhg),
    "m": Conversion("_m", "_mm", "mm", m_to_mm),
    "m3/s": Conversion("_m3_s", "_L_min", "L/min", m3s_to_lmin),
    "m3": Conversion("_m3", "_mL", "mL", m3_to_ml),
    "1/s": Conversion("_Hz", "_rpm", "rpm", hz_to_rpm),
    "Pa.s/m3": Conversion("_Pa_s_m3", "_mmHg_s_mL", "mmHg·s/mL", pa_s_per_m3_to_mmhg_s_per_ml),
}
"""SI unit (as recordings spell it) -> its clinical form."""


class ClinicalColumn(NamedTuple):
    """One signal as an edge shows it."""

    source: str
    """The signal's name in SI."""
    name: str
    """Its column name, ending in the clinical unit."""
    unit: str
    """Its clinical unit."""
    convert: Callable | None
    """SI -> clinical (None: the values pass unchanged)."""

    def values(self, si: np.ndarray) -> np.ndarray:
        """The column's values from SI values."""
        return si if self.convert is None else self.convert(si)


def clinical_column(name: str, unit: str) -> ClinicalColumn:
    """The clinical column of signal `name` recorded in `unit` (renamed only when its unit converts)."""
    conversion = CONVERSIONS.get(unit)
    if conversion is None:
        return ClinicalColumn(name, name, unit, None)
    base = name[:-len(conversion.si_suffix)] if name.endswith(conversion.si_suffix) else name
    return ClinicalColumn(name, base + conversion.clinical_suffix, conversion.clinical_unit, conversion.convert)

