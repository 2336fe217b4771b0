"""Parameters of the numerical-hydraulic interface (the rig), SI (thesis Table 2.4, Table 2.3, MODEL.md §1-§2).

One frozen NamedTuple so that numba kernels (the simulated rig, the model-based controller) take it
directly. The controller uses an instance as its nominal model; the simulated rig may use a
perturbed copy (`_replace`) as the "real" plant.
"""

from typing import NamedTuple

from app.units import M3S_PER_LMIN, P_ATM_PA, PA_PER_MMHG, mm_to_m

GEAR_PUMP_P00_M3_S = -0.2625 * M3S_PER_LMIN
"""Gear-pump fit p00, m³/s (Table 2.3: −0.2625 L/min)."""
GEAR_PUMP_P01_M3_S_PA = -0.004080 * M3S_PER_LMIN / PA_PER_MMHG
"""Gear-pump fit p01, m³/(s·Pa) (Table 2.3: −0.004080 L/(min·mmHg))."""
GEAR_PUMP_P10_M3_S_V = 11.68 * M3S_PER_LMIN
"""Gear-pump fit p10, m³/(s·V) (Table 2.3: 11.68 L/(min·V))."""
GEAR_PUMP_P11_M3_S_V_PA = 0.003047 * M3S_PER_LMIN / PA_PER_MMHG
"""Gear-pump fit p11, m³/(s·V·Pa) (Table 2.3: 0.003047 L/(min·V·mmHg))."""


class RigParams(NamedTuple):
    """Physical constants and geometry of both rig designs (Table 2.4 unless noted)."""

    p_supply_Pa: float = P_ATM_PA + 510.0 * PA_PER_MMHG
    """Supply pressure p+, Pa absolute (+510 mmHg gauge = 1.693e5 Pa)."""
    p_vacuum_Pa: float = P_ATM_PA - 380.0 * PA_PER_MMHG
    """Supply vacuum p−, Pa absolute (−380 mmHg gauge = 5.066e4 Pa; MODEL.md §2 corrects the table's typo)."""
    v0_m3: float = 5.441e-4
    """Reservoir volume V0, m³ (= A × 130 mm). Chosen over the B.3 code's 3.29e-4 m³: it is the
    geometric volume of Table 2.4; the pneumatic line's 2.4e-5 m³ is within the mismatch tested."""
    area_m2: float = 4.185e-3
    """Reservoir cross-section A, m²."""
    b_critical: float = 0.5283
    """Critical pressure ratio b of the ISO 6358 valve model (2.10)."""
    backflow_length_m: float = 0.2
    """Backflow tube length l_p, m (0.2 m; 0.25 m with the pinch valve, section 2.1)."""
    tube_diameter_m: float = 0.0127
    """Tube inner diameter d_p, m."""
    tube_area_m2: float = 1.267e-4
    """Tube cross-section A_p, m²."""
    level_target_m: float = mm_to_m(35.0)
    """Target level h_dmd, m (35 mm = 50 % filling)."""
    rho_kg_m3: float = 1060.0
    """Fluid density ρ, kg/m³ (MODEL.md §1, chosen: blood; a 3.5 cP water-glycerol mix is 1050-1100)."""
    eta_Pa_s: float = 3.5e-3
    """Fluid viscosity η, Pa·s (3.5 cP, section 2.4.2)."""
    g_m_s2: float = 9.81
    """Gravitational acceleration, m/s²."""
    r_air_J_kg_K: float = 287.058
    """Gas constant of air R, J/(kg·K) (appendix B.3)."""
    t_air_K: float = 297.15
    """Air temperature T, K (room temperature, B.3; 310.15 K in blood mode at 37 °C)."""
    rho0_kg_m3: float = 1.185
    """ISO 6358 reference density ρ0, kg/m³ (ISO 8778 standard reference atmosphere)."""
    t0_K: float = 293.15
    """ISO 6358 reference temperature T0, K (ISO 8778)."""
    gp_p00_m3_s: float = GEAR_PUMP_P00_M3_S
    """Gear-pump fit p00 (2.14, Table 2.3), m³/s."""
    gp_p01_m3_s_Pa: float = GEAR_PUMP_P01_M3_S_PA
    """Gear-pump fit p01 (2.14, Table 2.3), m³/(s·Pa), on the gear pump's own head H_gp = −H."""
    gp_p10_m3_s_V: float = GEAR_PUMP_P10_M3_S_V
    """Gear-pump fit p10 (2.14, Table 2.3), m³/(s·V)."""
    gp_p11_m3_s_V_Pa: float = GEAR_PUMP_P11_M3_S_V_PA
    """Gear-pump fit p11 (2.14, Table 2.3), m³/(s·V·Pa)."""
    pinch_step_m: float = 0.012e-3
    """Pinch-valve slide per stepper step, m (0.012 mm, section 2.1)."""


NOMINAL_RIG = RigParams()
"""The rig as the thesis documents it: the controller's nominal model."""

PINCH_VALVE_RIG = NOMINAL_RIG._replace(backflow_length_m=0.25)
"""Atraumatic design: the backflow tube through the pinch valve is 0.25 m long (section 2.1)."""
