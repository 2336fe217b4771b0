"""SISO baseline: one PI loop per reservoir pressure on its own valve, a separate level loop (section 3.2.1).

No decoupling and no plant model in the loop (MODEL.md §7): neither pressure loop knows the pump flow,
the other reservoir, the air volume or the valve's ISO 6358 map. As the thesis's baseline (a PI acting
on the MPYE voltage, P = 0.06, I = 1.00), each pressure PI goes from the pressure error straight to
the valve slide x_pv ∈ [−1, 1] (`valve_pi`); the model-based inversion of (2.9)-(2.10) that the MIMO
laws use is part of the design under evaluation, not of the baseline. The level loop commands backflow
Q_back (m³/s), turned into U_gp by the gear-pump fit, or into a pinch-valve slide through a conductance
Q_back / H_design linearised at a design head.

Tuning (loop shaping on the linearised diagonal plant at the operating point, `pressure_pi_gains`,
`level_pi_gains`):

    pressure i:  G(s) = b e^(−s τ) / (s (τ_v s + 1)),  b = R T k_x / (V0 − A h_dmd)   (2.6), pump flow a disturbance
                 k_x = ρ0 (Q_max − Q_min) / 2: the valve's air flow per unit slide, the mean slope of its
                 flow curve over the stroke from Table 3.1 (72.0 and −34.8 L/min at full slide) — what the
                 datasheet and the actuator limits give without the rig model
                 τ = one step of measurement delay + half a step of zero-order hold; τ_v the MPYE spool lag
    level:       G(s) = 1 / (A s)                                                 (2.11), pump flow a disturbance
    PI:          C(s) = k_p (1 + ω_z / s), ω_z = ω_b / ZERO_RATIO

k_p is solved so that the closed-loop −3 dB bandwidth equals that of the MIMO reference behaviour
(19.05 Hz for the −120 s⁻¹ pressure pole, 0.413 Hz for the level poles; section 3.1.3), the same speed
as the decoupling law, for a fair comparison. The PI zero a quarter of the bandwidth below it gives the
integral action without eating the phase margin: the pressure loop crosses over at 12.1 Hz with 57°
phase margin and peaks 2.3 dB at k_x, and keeps ≥ 40° where the curve is twice as steep (k_p = 1.1e-4
per Pa, k_i = 3.3e-3 per Pa·s at the nominal rig: 0.015 slide per mmHg, 0.44 per mmHg·s; the thesis's
P = 0.06, I = 1.00, read as volts per mmHg on the MPYE's ±5 V half-stroke, are 0.012 and 0.2). Inside
the valve's dead band (|x| < 0.07) the real slope is far below k_x, so small errors are corrected
slower: the baseline's honest weakness, which the MIMO laws' inverse map removes. The level loop
crosses at 0.33 Hz with 73°. Anti-windup: the integrator holds while the actuator delivers less than
commanded in the direction the error pushes (conditional integration, `pi_integrate`); a slide is
also cut where its flow would leave Table 3.1.
"""

import math

import numpy as np
from numba import njit
from scipy import optimize

from app.engine.control.inputs import valve_mass_flow_limit_kg_s
from app.engine.limits import VALVE_AIR_FLOW_M3_S
from app.engine.pneumatics import slide_for_mass_flow, valve_mass_flow_kg_s

ZERO_RATIO = 4.0
"""Bandwidth / PI-zero frequency, dimensionless (design choice, module docstring)."""

MPYE_LAG_S = 1.0 / (2.0 * math.pi * 80.0)
"""Spool lag the tuning assumes, s: the MPYE-5-1/4's 80 Hz limit frequency (notes/models.md §6.2)."""


@njit(cache=True)
def pi_integrate(k_i, integral, error, dt_s, command, delivered):
    """Integral of a PI after the actuator answered: conditional integration (anti-windup).

    The integral grows by k_i e dt unless the actuator delivered less than commanded in the direction
    the error pushes (saturated); the error pulling back always integrates.
    """
    if delivered == command or (command > delivered and error < 0.0) or (command < delivered and error > 0.0):
        integral += k_i * error * dt_s
    return integral


@njit(cache=True)
def pi_step(k_p, k_i, integral, error, dt_s, low, high):
    """PI command k_p e + I clamped to [low, high], with `pi_integrate`: (command, new integral, saturated 0/1)."""
    raw = k_p * error + integral
    command = min(max(raw, low), high)
    return command, pi_integrate(k_i, integral, error, dt_s, raw, command), 1.0 if command != raw else 0.0


@njit(cache=True)
def valve_pi(rig, k_p, k_i, integral, error_Pa, dt_s, p_res_Pa):
    """Pressure PI from the error straight to the valve slide: (x_pv, ṁ kg/s, new integral, saturated 0/1).

    x = k_p e + I, clamped to the stroke [−1, 1] and, where the nominal valve would pass more air than
    Table 3.1 allows at this pressure (the vacuum path above atmospheric), cut to the slide of that
    limit; ṁ is the nominal flow at the slide (recorded, checked against Table 3.1).
    """
    raw = k_p * error_Pa + integral
    x = min(max(raw, -1.0), 1.0)
    mdot = valve_mass_flow_kg_s(rig, x, p_res_Pa)
    limit = valve_mass_flow_limit_kg_s(rig, p_res_Pa, mdot)
    if (mdot >= 0.0 and mdot > limit) or (mdot < 0.0 and mdot < limit):
        x = slide_for_mass_flow(rig, limit, p_res_Pa)
        mdot = limit
    saturated = 1.0 if x != raw else 0.0
    return x, mdot, pi_integrate(k_i, integral, error_Pa, dt_s, raw, x), saturated


def valve_slide_gain_kg_s(rig):
    """Air mass flow per unit slide, kg/s: ρ0 (Q_max − Q_min)/2 over the stroke (Table 3.1; module docstring)."""
    return rig.rho0_kg_m3 * (VALVE_AIR_FLOW_M3_S.high - VALVE_AIR_FLOW_M3_S.low) / 2.0


def _closed_loop_gain(omega, k_p, omega_z, plant):
    """|T(jω)| = |L / (1 + L)| for C = k_p (1 + ω_z/s) and plant(s)."""
    s = 1j * omega
    loop = k_p * (1.0 + omega_z / s) * plant(s)
    return abs(loop / (1.0 + loop))


def _bandwidth_matched_kp(bandwidth_rad_s, omega_z, plant, k_guess):
    """k_p for which the closed loop falls to −3 dB exactly at bandwidth_rad_s."""
    def excess(log_kp):
        return _closed_loop_gain(bandwidth_rad_s, math.exp(log_kp), omega_z, plant) - 1.0 / math.sqrt(2.0)

    log_guess = math.log(k_guess)
    return math.exp(optimize.brentq(excess, log_guess - 5.0, log_guess + 5.0, xtol=1e-10))


def pressure_pi_gains(rig, bandwidth_rad_s, dt_s, valve_lag_s=MPYE_LAG_S):
    """(k_p in 1/Pa, k_i in 1/(Pa·s)) of the pressure PI, error -> slide, for the given closed-loop bandwidth."""
    b = rig.r_air_J_kg_K * rig.t_air_K * valve_slide_gain_kg_s(rig) / (rig.v0_m3 - rig.area_m2 * rig.level_target_m)
    delay = 1.5 * dt_s

    def plant(s):
        return b * np.exp(-s * delay) / (s * (valve_lag_s * s + 1.0))

    omega_z = bandwidth_rad_s / ZERO_RATIO
    k_p = _bandwidth_matched_kp(bandwidth_rad_s, omega_z, plant, bandwidth_rad_s / b)
    return k_p, k_p * omega_z


def level_pi_gains(rig, bandwidth_rad_s):
    """(k_p in m²/s, k_i in m²/s²) of the level PI from AO level to backflow for the given bandwidth."""
    def plant(s):
        return 1.0 / (rig.area_m2 * s)

    omega_z = bandwidth_rad_s / ZERO_RATIO
    k_p = _bandwidth_matched_kp(bandwidth_rad_s, omega_z, plant, bandwidth_rad_s * rig.area_m2)
    return k_p, k_p * omega_z
