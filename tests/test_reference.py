"""Reference behaviour G_c1 = G_c2 and G_c3 (thesis (3.1a/b), Table 3.2, section 3.1.3; MODEL.md §6)."""

import math

import numpy as np
import pytest
from pydantic import ValidationError
from scipy import signal

from app.engine.control.reference import (
    ReferencePoles,
    discretise,
    filter_reset,
    filter_signal,
    filter_step,
    frequency_response,
    level_coefficients,
    level_filter,
    level_transfer_function,
    new_state,
    pressure_filter,
    pressure_transfer_function,
    response_figures,
)
from app.engine.limits import ENGINE_STEP_S

DEFAULT = ReferencePoles()


def test_level_coefficients_follow_from_the_poles_as_table_3_2_says():
    assert level_coefficients(DEFAULT) == pytest.approx((15.3, 78.02, 132.6), rel=1e-12)


@pytest.mark.parametrize("figure, make, thesis", [
    ("bandwidth_Hz", pressure_filter, 19.05), ("bandwidth_Hz", level_filter, 0.4129),
    ("rise_time_s", pressure_filter, 0.0183), ("rise_time_s", level_filter, 0.8279),
    ("settling_time_s", pressure_filter, 0.0326), ("settling_time_s", level_filter, 1.4744),
])
def test_figures_match_section_3_1_3_within_one_percent(figure, make, thesis):
    assert getattr(response_figures(make(DEFAULT)), figure) == pytest.approx(thesis, rel=0.01)


@pytest.mark.parametrize("make", [pressure_filter, level_filter])
def test_no_overshoot(make):
    assert response_figures(make(DEFAULT)).overshoot_pct < 1e-9


@pytest.mark.parametrize("pole", [-70.0, -120.0, -300.0])
def test_first_order_figures_follow_the_analytic_formulas(pole):
    figures = response_figures(pressure_filter(ReferencePoles(pressure_pole_rad_s=pole)))
    rate = -pole
    assert figures.bandwidth_Hz == pytest.approx(rate / (2 * math.pi), rel=2e-3)
    assert figures.rise_time_s == pytest.approx(math.log(9.0) / rate, rel=1e-3)
    assert figures.settling_time_s == pytest.approx(math.log(50.0) / rate, rel=1e-3)


def test_pole_minus_70_is_slower_than_minus_120():
    slow = response_figures(pressure_filter(ReferencePoles(pressure_pole_rad_s=-70.0)))
    fast = response_figures(pressure_filter(DEFAULT))
    assert slow.rise_time_s / fast.rise_time_s == pytest.approx(120.0 / 70.0, rel=1e-3)


@pytest.mark.parametrize("tf, filt", [
    (pressure_transfer_function(DEFAULT), pressure_filter(DEFAULT)),
    (level_transfer_function(DEFAULT), level_filter(DEFAULT)),
])
def test_cascade_equals_scipy_zoh_of_the_transfer_function(tf, filt):
    b, a, _ = signal.cont2discrete(tf, ENGINE_STEP_S, method="zoh")
    rng = np.random.default_rng(1)
    w = np.repeat(rng.normal(size=40), 100)
    expected = signal.lfilter(np.squeeze(b), a, w)
    out = np.empty_like(w)
    filter_signal(filt.ad, filt.bd, new_state(filt), w, out)
    assert np.max(np.abs(out - expected)) < 1e-7  # scipy polynomial form: cancellation near z = 1
    omega = np.array([1.0, 10.0, 100.0])
    _, h = signal.freqz(np.squeeze(b), a, worN=omega * ENGINE_STEP_S)
    assert np.allclose(frequency_response(filt, omega), h, rtol=1e-8)


def test_step_kernel_is_strictly_proper_and_settles_on_the_set_point():
    filt = pressure_filter(DEFAULT)
    state = new_state(filt)
    assert filter_step(filt.ad, filt.bd, state, 1.0) == 0.0
    second = filter_step(filt.ad, filt.bd, state, 1.0)
    assert second == pytest.approx(1.0 - math.exp(-120.0 * ENGINE_STEP_S), rel=1e-12)


@pytest.mark.parametrize("poles", [(-5.0, -5.1, -5.2), (-0.5, -0.5, -0.5)])
def test_reset_holds_a_constant_set_point_exactly(poles):
    filt = level_filter(ReferencePoles(level_poles_rad_s=poles))
    state = np.zeros(3)
    filter_reset(state, 0.035)
    out = np.empty(200_000)
    filter_signal(filt.ad, filt.bd, state, np.full(out.size, 0.035), out)
    assert np.max(np.abs(out - 0.035)) < 1e-12 * 0.035


def test_discretise_with_repeated_poles_has_unit_dc_gain():
    filt = discretise([-2.0, -2.0], 0.01)
    assert abs(frequency_response(filt, [1e-9])[0]) == pytest.approx(1.0, rel=1e-9)


@pytest.mark.parametrize("fields", [
    {"pressure_pole_rad_s": 120.0}, {"pressure_pole_rad_s": -5000.0}, {"pressure_pole_rad_s": -1.0},
    {"level_poles_rad_s": (-5.0, -5.1, 0.0)}, {"level_poles_rad_s": (-5.0, -5.1)},
    {"level_poles_rad_s": (-5.0, -5.1, -500.0)}, {"pressure_pole_rad_s": float("nan")},
    {"gain": 1.0},
])
def test_bad_poles_are_rejected(fields):
    with pytest.raises(ValidationError):
        ReferencePoles(**fields)


def test_pole_error_names_the_allowed_range():
    with pytest.raises(ValidationError, match="-500 to -10 rad/s"):
        ReferencePoles(pressure_pole_rad_s=-1000.0)
