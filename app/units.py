"""Clinical <-> SI conversions (MODEL.md §1, thesis Table 2.1): the only place they live.

Inside the numeric core everything is SI: Pa (absolute where a gas law needs it), m³, m³/s, m, 1/s.
At every edge a person sees: mmHg gauge, mL, L/min, mm, rpm, bpm.
Each function is a plain float -> float map (it also works element-wise on numpy arrays).
"""

PA_PER_MMHG = 133.322
"""1 mmHg in Pa (Table 2.1)."""

M3S_PER_LMIN = 1e-3 / 60.0
"""1 L/min in m³/s (Table 2.1: 1.66667e-5)."""

M3_PER_ML = 1e-6
"""1 mL in m³."""

M3_PER_L = 1e-3
"""1 L in m³ (Table 2.1)."""

M_PER_MM = 1e-3
"""1 mm in m."""

HZ_PER_RPM = 1.0 / 60.0
"""1 rpm in revolutions per second (Table 2.1)."""

P_ATM_PA = 101325.0
"""Atmospheric pressure, Pa absolute (MODEL.md §1)."""

CELSIUS_ZERO_K = 273.15
"""0 °C in K."""


def mmhg_to_pa(p_mmHg):
    """Pressure difference mmHg -> Pa."""
    return p_mmHg * PA_PER_MMHG


def pa_to_mmhg(p_Pa):
    """Pressure difference Pa -> mmHg."""
    return p_Pa / PA_PER_MMHG


def gauge_mmhg_to_abs_pa(p_mmHg):
    """Gauge pressure in mmHg -> absolute pressure in Pa."""
    return P_ATM_PA + p_mmHg * PA_PER_MMHG


def abs_pa_to_gauge_mmhg(p_Pa):
    """Absolute pressure in Pa -> gauge pressure in mmHg."""
    return (p_Pa - P_ATM_PA) / PA_PER_MMHG


def lmin_to_m3s(q_L_min):
    """Flow L/min -> m³/s."""
    return q_L_min * M3S_PER_LMIN


def m3s_to_lmin(q_m3_s):
    """Flow m³/s -> L/min."""
    return q_m3_s / M3S_PER_LMIN


def ml_to_m3(v_mL):
    """Volume mL -> m³."""
    return v_mL * M3_PER_ML


def m3_to_ml(v_m3):
    """Volume m³ -> mL."""
    return v_m3 / M3_PER_ML


def pa_s_per_m3_to_mmhg_s_per_ml(r_Pa_s_per_m3):
    """Hydraulic resistance Pa·s/m³ -> mmHg·s/mL (the unit the patient's resistances are given in)."""
    return r_Pa_s_per_m3 / PA_PER_MMHG * M3_PER_ML


def mm_to_m(h_mm):
    """Length mm -> m."""
    return h_mm * M_PER_MM


def m_to_mm(h_m):
    """Length m -> mm."""
    return h_m / M_PER_MM


def rpm_to_hz(n_rpm):
    """Rotational speed rpm -> revolutions per second."""
    return n_rpm * HZ_PER_RPM


def hz_to_rpm(n_Hz):
    """Rotational speed revolutions per second -> rpm."""
    return n_Hz / HZ_PER_RPM


def celsius_to_kelvin(t_C):
    """Temperature °C -> K."""
    return t_C + CELSIUS_ZERO_K


def kelvin_to_celsius(t_K):
    """Temperature K -> °C."""
    return t_K - CELSIUS_ZERO_K


def bpm_to_cycle_s(hr_bpm):
    """Heart rate in bpm -> cardiac cycle length t_c in s (t_c = 60 / HR)."""
    return 60.0 / hr_bpm


def cycle_s_to_bpm(t_c_s):
    """Cardiac cycle length in s -> heart rate in bpm."""
    return 60.0 / t_c_s
