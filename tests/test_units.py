"""Unit conversions (Table 2.1): known values and round trips exact to floating-point resolution."""

import numpy as np
import pytest

from app import units as u

ROUND_TRIPS = [
    (u.mmhg_to_pa, u.pa_to_mmhg),
    (u.lmin_to_m3s, u.m3s_to_lmin),
    (u.ml_to_m3, u.m3_to_ml),
    (u.mm_to_m, u.m_to_mm),
    (u.rpm_to_hz, u.hz_to_rpm),
    (u.bpm_to_cycle_s, u.cycle_s_to_bpm),
]


def test_table_2_1_values():
    assert u.mmhg_to_pa(1.0) == 133.322
    assert u.lmin_to_m3s(1.0) == pytest.approx(1.66667e-5, rel=1e-5)
    assert u.lmin_to_m3s(60.0) == pytest.approx(1e-3, rel=1e-15)
    assert u.ml_to_m3(1000.0) == pytest.approx(1e-3, rel=1e-15)
    assert u.rpm_to_hz(60.0) == 1.0
    assert u.bpm_to_cycle_s(60.0) == 1.0
    assert u.gauge_mmhg_to_abs_pa(0.0) == 101325.0
    assert u.gauge_mmhg_to_abs_pa(510.0) == pytest.approx(1.693e5, rel=1e-3)  # Table 2.4 supply


@pytest.mark.parametrize("to_si, from_si", ROUND_TRIPS, ids=lambda f: f.__name__)
def test_scaling_round_trips_within_one_ulp(to_si, from_si):
    values = np.random.default_rng(0).uniform(-500.0, 500.0, 10_000)
    values = values[values != 0.0]
    back = from_si(to_si(values))
    assert np.all(np.abs(back - values) <= np.spacing(np.abs(values)))


def test_gauge_absolute_round_trip_within_the_resolution_of_an_absolute_pressure():
    values = np.random.default_rng(1).uniform(-380.0, 510.0, 10_000)
    back = u.abs_pa_to_gauge_mmhg(u.gauge_mmhg_to_abs_pa(values))
    resolution_mmHg = np.spacing(2.0 * u.P_ATM_PA) / u.PA_PER_MMHG
    assert np.all(np.abs(back - values) <= resolution_mmHg)
