"""SISO baseline: one PI loop per reservoir pressure on its own valve, a separate level loop (section 3.2.1).

No decoupling: neither loop knows the pump flow or the other reservoir (MODEL.md §7). Each PI acts on a
physical input, so the valves' static nonlinearity is removed by the same input calculation the MIMO
laws use (`inputs`): pressure loops command air mass flow ṁ (kg/s), the level loop commands backflow
Q_back (m³/s) — turned into U_gp by the inverse gear-pump fit, or into a pinch-valve slide through a
conductance Q_back / H_design linearised at a design head.

Tuning (loop shaping on the linearised diagonal plant, `pressure_pi_gains`, `level_pi_gains`):

    pressure i:  G(s) = b e^(−s τ) / (s (τ_v s + 1)),  b = R T / (V0 − A h_dmd)   (2.6), pump flow a disturbance
                 τ = one step of measurement delay + half a step of zero-order hold; τ_v the MPYE spool lag
    level:       G(s) = 1 / (A s)                                                 (2.11), pump flow a disturbance
    PI:          C(s) = k_p (1 + ω_z / s), ω_z = ω_b / ZERO_RATIO

k_p is solved so that the closed-loop −3 dB bandwidth equals that of the MIMO reference behaviour
(19.05 Hz for the −120 s⁻¹ pressure pole, 0.413 Hz for the level poles; section 3.1.3), the same speed
as the decoupling law, for a fair comparison. The PI zero a quarter of the bandwidth below it gives the
integral action without eating the phase margin (about 55° at the thesis's poles). Anti-windup: the
integrator is frozen while the command is saturated in the direction the error pushes (conditional
integration).
"""

import math

import numpy as np
from numba import njit
from scipy import optimize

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
    """(k_p in kg/(s·Pa), k_i in kg/(s²·Pa)) of the pressure PI for the given closed-loop bandwidth."""
    b = rig.r_air_J_kg_K * rig.t_air_K / (rig.v0_m3 - rig.area_m2 * rig.level_target_m)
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
