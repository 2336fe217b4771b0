"""The simulated rig obeys physics at its edges (issue 12): levels within [0, height], air volume and absolute
pressure positive, the network's relief valves, fluid conserved with what spills; and a run that reaches an edge
ends faulted with the cause, as the engine would."""

import numpy as np
import pytest

from app.engine import frames as F
from app.engine.plant import rig
from app.engine.plant.rig import (DESIGN_ATRAUMATIC, DESIGN_SOTA, EDGE_AO_DRAINED, EDGE_AO_FLOODED, EDGE_LV_DRAINED,
                                  EDGE_LV_FLOODED, EDGE_LV_RELIEF, I_EDGES, I_H_AO, I_H_LV, I_P_AO, I_P_LV, I_Q_P,
                                  I_SPILLED_AO, I_SPILLED_LV, initial_state, rig_step)
from app.engine.plant.rig_params import NOMINAL_RIG, PINCH_CLOSED_STEPS, PINCH_VALVE_RIG
from app.engine.plant.simulated import SimulatedRig
from app.engine.plant.realism import IDEAL
from app.units import gauge_mmhg_to_abs_pa, mm_to_m, rpm_to_hz

DT_S = 5e-4
SPEED_HZ = rpm_to_hz(6000.0)


def _run(state, params, design, n_steps, x_lv=0.0, x_ao=0.0, valves_open=True, backflow=0.0, speed_Hz=SPEED_HZ):
    """n_steps of rig_step with one command; returns the levels, pressures and pump flow of every step."""
    trace = np.empty((n_steps, 5))
    for k in range(n_steps):
        rig_step(state, params, design, x_lv, x_ao, valves_open, backflow, speed_Hz, DT_S)
        trace[k] = state[[I_H_LV, I_H_AO, I_P_LV, I_P_AO, I_Q_P]]
    return trace


def _fluid_m3(state, params):
    return params.area_m2 * (state[I_H_LV] + state[I_H_AO]) + state[I_SPILLED_LV] + state[I_SPILLED_AO]


def test_pump_empties_the_lv_reservoir_then_draws_air_and_its_flow_stops():
    """Gear pump at 0 V, HeartMate 3 at 6000 rpm, LV valve to supply and AO valve to vacuum: the LV reservoir
    drains into the AO one; at the floor the pump draws air, its flow stops, the level stays at 0, nothing goes
    negative."""
    params = NOMINAL_RIG
    state = initial_state(params, mm_to_m(10.0), 0.0)
    volume = _fluid_m3(state, params)
    trace = _run(state, params, DESIGN_SOTA, 20000, x_lv=1.0, x_ao=-1.0)
    assert int(state[I_EDGES]) & EDGE_LV_DRAINED
    assert trace[:, 0].min() >= 0.0 and state[I_H_LV] == pytest.approx(0.0, abs=1e-9)
    assert state[I_Q_P] <= 0.0
    assert np.all(trace[:, 2:4] > 0.0)
    assert _fluid_m3(state, params) == pytest.approx(volume, rel=1e-12)


def test_a_full_reservoir_floods_its_port_and_the_excess_spills():
    """AO reservoir nearly full, pump on: the level stops at the reservoir's height, the excess spills through the
    pneumatic port (counted), the air cushion keeps the pneumatic line's volume, fluid is conserved."""
    params = NOMINAL_RIG._replace(height_m=NOMINAL_RIG.level_target_m + mm_to_m(2.0))
    state = initial_state(params, params.level_target_m, 0.0)
    volume = _fluid_m3(state, params)
    trace = _run(state, params, DESIGN_SOTA, 4000)
    assert int(state[I_EDGES]) & EDGE_AO_FLOODED
    assert trace[:, 1].max() <= params.height_m
    assert state[I_SPILLED_AO] > 0.0
    assert params.v0_m3 - params.area_m2 * state[I_H_AO] >= params.v0_m3 - params.area_m2 * params.height_m > 0.0
    assert _fluid_m3(state, params) == pytest.approx(volume, rel=1e-12)
    assert not int(state[I_EDGES]) & (EDGE_LV_FLOODED | EDGE_AO_DRAINED)


def test_backflow_line_drains_the_ao_reservoir_and_stops():
    """Pinch valve open and the blood pump stopped against a full AO reservoir pressurised above the LV: the line
    empties the AO reservoir, then draws air and stops; the level never goes below 0."""
    params = PINCH_VALVE_RIG
    state = initial_state(params, mm_to_m(5.0), 0.0)
    state[I_P_AO] = gauge_mmhg_to_abs_pa(80.0)
    trace = _run(state, params, DESIGN_ATRAUMATIC, 20000, valves_open=False, backflow=params.pinch_open_steps,
                 speed_Hz=0.0)
    assert int(state[I_EDGES]) & EDGE_AO_DRAINED
    assert trace[:, 1].min() >= 0.0
    assert np.all(trace[:, 2:4] > 0.0)


def test_relief_valves_hold_the_air_within_supply_and_vacuum():
    """Safety valves open, LV valve at full supply for 5 s: the reservoir reaches the supply pressure and never
    exceeds it; a reservoir pressurised beyond the supply with the valves open is vented to it (flagged)."""
    params = NOMINAL_RIG
    state = initial_state(params, params.level_target_m, 0.0)
    trace = _run(state, params, DESIGN_SOTA, 10000, x_lv=1.0, speed_Hz=0.0)
    assert trace[:, 2].max() <= params.p_supply_Pa
    state = initial_state(params, params.level_target_m, 0.0)
    state[I_P_LV] = params.p_supply_Pa * 1.2
    _run(state, params, DESIGN_SOTA, 1, speed_Hz=0.0)
    assert state[I_P_LV] == pytest.approx(params.p_supply_Pa)
    assert int(state[I_EDGES]) & EDGE_LV_RELIEF


def test_a_sealed_reservoir_keeps_its_air():
    """Safety valves shut: no relief, the air mass is sealed (p V constant as the fluid moves)."""
    params = NOMINAL_RIG
    state = initial_state(params, params.level_target_m, gauge_mmhg_to_abs_pa(20.0) - gauge_mmhg_to_abs_pa(0.0))
    pv0 = state[I_P_LV] * (params.v0_m3 - params.area_m2 * state[I_H_LV])
    _run(state, params, DESIGN_SOTA, 2000, valves_open=False, backflow=0.0)
    assert state[I_P_LV] * (params.v0_m3 - params.area_m2 * state[I_H_LV]) == pytest.approx(pv0, rel=1e-9)
    assert not int(state[I_EDGES]) & EDGE_LV_RELIEF


def test_a_level_at_an_edge_reads_invalid():
    """The simulated capacitive sensor of a drained (or full) reservoir reads invalid: air or the port."""
    sim = SimulatedRig("sota", realism=IDEAL)
    sim.plant[I_H_LV] = 0.0
    frame, validity = sim.read()
    assert not validity >> F.S_H_LV & 1 and validity >> F.S_H_AO & 1
    sim.plant[I_H_LV], sim.plant[I_H_AO] = NOMINAL_RIG.level_target_m, NOMINAL_RIG.height_m
    sim.k += 1
    frame, validity = sim.read()
    assert validity >> F.S_H_LV & 1 and not validity >> F.S_H_AO & 1
