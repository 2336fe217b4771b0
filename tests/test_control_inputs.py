"""Input calculation (control/inputs.py): inverse maps give back the demanded input; clamps follow Table 3.1."""

import numpy as np
import pytest

from app.engine.plant.backflow import gear_pump_flow_m3_s, pinch_conductance_m3_s_Pa
from app.engine.control import inputs
from app.engine.limits import GEAR_PUMP_VOLTAGE_V, PINCH_VALVE_STEPS, VALVE_AIR_FLOW_M3_S
from app.engine.plant.pneumatics import valve_mass_flow_kg_s
from app.engine.plant.rig_params import NOMINAL_RIG, PINCH_VALVE_RIG
from app.units import gauge_mmhg_to_abs_pa, mmhg_to_pa

RIG = NOMINAL_RIG
RHO0 = RIG.rho0_kg_m3


@pytest.mark.parametrize("p_mmHg", [0.0, 10.0, 90.0])
@pytest.mark.parametrize("fraction", [-0.8, -0.3, -0.02, 0.05, 0.4, 0.9])
def test_valve_command_delivers_the_demanded_mass_flow(p_mmHg, fraction):
    """Inside the reach of the valve, the slide returned gives the demanded ṁ through the ISO 6358 map (2.10)."""
    p = gauge_mmhg_to_abs_pa(p_mmHg)
    limit = inputs.valve_mass_flow_limit_kg_s(RIG, p, fraction)
    demand = abs(fraction) * limit
    x, delivered, saturated = inputs.valve_command(RIG, demand, p)
    assert saturated == 0.0 and delivered == demand
    assert valve_mass_flow_kg_s(RIG, x, p) == pytest.approx(demand, rel=1e-6)


def test_valve_limits_are_table_3_1_where_the_supply_allows():
    """At atmospheric pressure full slide is calibrated to Table 3.1 (rig_params): the limits are those flows."""
    p = gauge_mmhg_to_abs_pa(0.0)
    assert inputs.valve_mass_flow_limit_kg_s(RIG, p, 1.0) == pytest.approx(VALVE_AIR_FLOW_M3_S.high * RHO0, rel=1e-6)
    assert inputs.valve_mass_flow_limit_kg_s(RIG, p, -1.0) == pytest.approx(VALVE_AIR_FLOW_M3_S.low * RHO0, rel=1e-6)


@pytest.mark.parametrize("p_mmHg", [-30.0, 0.0, 50.0, 120.0])
def test_valve_limit_is_the_full_slide_flow_within_table_3_1(p_mmHg):
    """The reach in each direction is the ISO 6358 flow at x = ±1, cut to Table 3.1."""
    p = gauge_mmhg_to_abs_pa(p_mmHg)
    assert inputs.valve_mass_flow_limit_kg_s(RIG, p, 1.0) == pytest.approx(
        min(valve_mass_flow_kg_s(RIG, 1.0, p), VALVE_AIR_FLOW_M3_S.high * RHO0), rel=1e-12)
    assert inputs.valve_mass_flow_limit_kg_s(RIG, p, -1.0) == pytest.approx(
        max(valve_mass_flow_kg_s(RIG, -1.0, p), VALVE_AIR_FLOW_M3_S.low * RHO0), rel=1e-12)


@pytest.mark.parametrize("demand_factor", [1.5, -1.5, 10.0, -10.0])
def test_valve_command_saturates_and_flags(demand_factor):
    """A demand beyond reach is clamped to the reachable flow, never beyond Table 3.1, and flagged."""
    for p_mmHg in (-20.0, 40.0, 120.0):
        p = gauge_mmhg_to_abs_pa(p_mmHg)
        table = VALVE_AIR_FLOW_M3_S.high if demand_factor > 0 else -VALVE_AIR_FLOW_M3_S.low
        demand = demand_factor * table * RHO0
        x, delivered, saturated = inputs.valve_command(RIG, demand, p)
        assert saturated == 1.0
        assert -1.0 <= x <= 1.0
        assert VALVE_AIR_FLOW_M3_S.low * RHO0 - 1e-12 <= delivered <= VALVE_AIR_FLOW_M3_S.high * RHO0 + 1e-12
        assert valve_mass_flow_kg_s(RIG, x, p) == pytest.approx(delivered, rel=1e-6)


def test_valve_cannot_fill_above_the_supply():
    """With the reservoir above p+, no slide fills it: the limit is 0 and any filling demand saturates."""
    p = RIG.p_supply_Pa + 1e3
    assert inputs.valve_mass_flow_limit_kg_s(RIG, p, 1.0) == 0.0
    assert inputs.valve_command(RIG, 1e-4, p)[1:] == (0.0, 1.0)


@pytest.mark.parametrize("head_mmHg", [0.0, 40.0, 90.0])
@pytest.mark.parametrize("q_L_min", [0.5, 2.3, 4.6, 20.0])
def test_gear_pump_command_inverts_the_fit(head_mmHg, q_L_min):
    """U from the inverse of (2.14) gives the demanded flow back at that head (inside 0-3.3 V)."""
    head = mmhg_to_pa(head_mmHg)
    q = q_L_min / 6e4
    u, delivered, saturated = inputs.gear_pump_command(RIG, q, head)
    assert saturated == 0.0
    assert GEAR_PUMP_VOLTAGE_V.contains(u)
    assert gear_pump_flow_m3_s(RIG, u, head) == pytest.approx(q, rel=1e-9)
    assert delivered == pytest.approx(q, rel=1e-9)


def test_gear_pump_command_clamps_to_table_3_1():
    """Flows beyond the pump's reach clamp the voltage to 0 or 3.3 V, flagged, with the flow the fit gives there."""
    head = mmhg_to_pa(50.0)
    low, high = (gear_pump_flow_m3_s(RIG, u, head) for u in GEAR_PUMP_VOLTAGE_V)
    assert inputs.gear_pump_command(RIG, high * 2.0, head) == (GEAR_PUMP_VOLTAGE_V.high, high, 1.0)
    assert inputs.gear_pump_command(RIG, low - 1e-5, head) == (GEAR_PUMP_VOLTAGE_V.low, low, 1.0)


@pytest.mark.parametrize("x_target", [700.0, 1000.0, 1127.0, 1193.0, 1250.0])
def test_pinch_valve_command_inverts_the_static_map(x_target):
    """The slide for the conductance of slide x is x (to the whole step), inside Table 3.1, not saturated."""
    rig = PINCH_VALVE_RIG
    head = mmhg_to_pa(45.0)
    u3 = pinch_conductance_m3_s_Pa(rig, x_target, head)
    steps, saturated = inputs.pinch_valve_command(rig, u3, head)
    assert saturated == 0.0
    assert steps == float(round(steps)) and PINCH_VALVE_STEPS.contains(steps)
    assert abs(steps - x_target) <= 1.0


def test_pinch_valve_command_saturates_at_both_ends():
    """No conductance closes the valve; more than the open line conducts opens it fully; both are flagged."""
    rig = PINCH_VALVE_RIG
    head = mmhg_to_pa(45.0)
    closed, sat_closed = inputs.pinch_valve_command(rig, 0.0, head)
    opened, sat_open = inputs.pinch_valve_command(rig, 10.0 * inputs.pinch_flow_max_m3_s(rig, head) / head, head)
    assert sat_closed == 1.0 and sat_open == 1.0
    assert closed == float(round(rig.pinch_closed_steps)) and opened == float(round(rig.pinch_open_steps))
    assert PINCH_VALVE_STEPS.contains(closed) and PINCH_VALVE_STEPS.contains(opened)
    assert inputs.pinch_valve_flow_m3_s(rig, opened, head) > inputs.pinch_valve_flow_m3_s(rig, 1000.0, head) > 0.0
    assert np.isclose(inputs.pinch_valve_flow_m3_s(rig, rig.pinch_closed_steps, head), 0.0)

