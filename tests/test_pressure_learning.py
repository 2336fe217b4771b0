"""The pressure learning's kernels (control/pressure_learning.py) against known answers: what one step learns,
where, its bound, what clears the memory; its settings in a protocol."""

import numpy as np
import pytest

from app.engine.control import pressure_learning as PL
from app.engine.control.controller import control_gains
from app.engine.control.reference import ReferencePoles
from app.engine.limits import ENGINE_STEP_S
from app.engine.plant.rig_params import NOMINAL_RIG
from app.engine.protocols.protocol import PressureLearningSettings, ProtocolError, parse_protocol
from app.units import mmhg_to_pa

N_CYCLE = 1318
"""Steps of a beat at 91 bpm."""


def test_one_step_learns_gain_times_feedback_of_the_error_spread_symmetric_around_the_led_phase():
    memory = PL.new_memory(N_CYCLE + 1)
    gain, a0, error = 0.3, 120.0, mmhg_to_pa(2.0)
    PL.learn(memory, PL.LEARN_LV, 100, N_CYCLE, 40, 16, gain, 0.0, a0, error)
    row = memory[PL.LEARN_LV]
    assert row.sum() == pytest.approx(gain * a0 * error, rel=1e-12)
    assert np.argmax(row) == 60 and np.count_nonzero(row) == 33
    np.testing.assert_allclose(row[60 - 16:60], row[61:61 + 16][::-1], rtol=1e-12)
    assert not memory[PL.LEARN_AO].any()


def test_the_spread_wraps_at_the_beat_and_the_leak_forgets_at_the_centre():
    memory = PL.new_memory(N_CYCLE + 1)
    memory[PL.LEARN_AO, N_CYCLE - 10] = 1000.0
    PL.learn(memory, PL.LEARN_AO, 30, N_CYCLE, 40, 4, 0.0, 0.5, 120.0, 0.0)
    assert memory[PL.LEARN_AO, N_CYCLE - 10] == pytest.approx(500.0)
    PL.learn(memory, PL.LEARN_AO, 2, N_CYCLE, 4, 4, 1.0, 0.0, 100.0, 25.0)
    assert memory[PL.LEARN_AO, :3].sum() + memory[PL.LEARN_AO, N_CYCLE - 6:N_CYCLE].sum() == pytest.approx(2500.0)
    assert memory[PL.LEARN_AO, N_CYCLE] == 0.0  # beyond the cycle: never written


def test_memory_is_bounded_and_a_fault_sized_error_is_not_learnt():
    memory = PL.new_memory(N_CYCLE)
    for _ in range(1000):
        PL.learn(memory, PL.LEARN_LV, 500, N_CYCLE, 0, 0, 1.0, 0.0, 120.0, mmhg_to_pa(19.0))
    assert memory[PL.LEARN_LV, 500] == PL.BOUND_PA_S
    before = memory.copy()
    PL.learn(memory, PL.LEARN_LV, 500, N_CYCLE, 0, 0, 1.0, 0.0, 120.0, -1.01 * PL.ERROR_LIMIT_PA)
    np.testing.assert_array_equal(memory, before)


@pytest.mark.parametrize("change", ["cycle", "speed", "off"])
def test_a_new_heart_rate_a_new_speed_or_switching_off_clears_the_memory(change):
    memory = PL.new_memory(N_CYCLE)
    memory[:] = 7.0
    speed = 4450.0 / 60.0
    cycle = N_CYCLE - 1 if change == "cycle" else N_CYCLE
    new_speed = speed + (0.2 if change == "speed" else 0.1)
    phase, learnt_cycle, _ = PL.phase_index(memory, 10, False, cycle, N_CYCLE, new_speed, speed, change != "off")
    assert not memory.any()
    assert phase == (-1 if change == "off" else 11) and learnt_cycle == (-1 if change == "off" else cycle)


def test_the_phase_counts_from_the_beat_and_keeps_the_memory_otherwise():
    memory = PL.new_memory(N_CYCLE)
    memory[:] = 7.0
    speed = 74.0
    assert PL.phase_index(memory, -1, False, N_CYCLE, N_CYCLE, speed, speed, True)[0] == -1  # before any beat
    assert PL.phase_index(memory, 812, True, N_CYCLE, N_CYCLE, speed, speed, True)[0] == 0
    assert PL.phase_index(memory, N_CYCLE - 1, False, N_CYCLE, N_CYCLE, speed, speed, True)[0] == -1  # late beat
    assert (memory == 7.0).all()
    assert PL.learnt_rate_Pa_s(memory, PL.LEARN_LV, -1) == 0.0 and PL.learnt_rate_Pa_s(memory, 0, 5) == 7.0


def test_settings_become_gains_in_engine_steps_and_off_is_all_zero():
    poles = ReferencePoles()
    on = control_gains(poles, NOMINAL_RIG, 0.5, 0.1, mmhg_to_pa(42.7), siso_tuned=False,
                       learning=PressureLearningSettings(lead_ms=20.0, half_width_ms=8.0))
    assert (on.learning_lead_steps, on.learning_half_width_steps) == (round(20e-3 / ENGINE_STEP_S),
                                                                      round(8e-3 / ENGINE_STEP_S))
    assert on.learning_gain == PressureLearningSettings().gain_per_beat > 0.0
    off = control_gains(poles, NOMINAL_RIG, 0.5, 0.1, mmhg_to_pa(42.7), siso_tuned=False,
                        learning=PressureLearningSettings(enabled=False))
    assert off.learning_gain == off.learning_leak == 0.0


@pytest.mark.parametrize("field, value, message", [
    ("gain_per_beat", 1.5, "allowed range"), ("leak_per_beat", -0.1, "allowed range"), ("lead_ms", 80, "allowed range"),
    ("half_width_ms", -1, "allowed range"), ("half_width_ms", 16, "must not exceed lead_ms 15 ms")])
def test_bad_learning_settings_name_their_field_and_range(field, value, message):
    text = ("name: x\nrig: sota\ncontroller:\n  kind: mimo-ff\n  pressure_learning:\n"
            f"    {field}: {value}\nsegments:\n  - {{name: a, duration_s: 10, condition: partial}}\n")
    with pytest.raises(ProtocolError, match=rf"<protocol>:\d+: controller.pressure_learning.{field}: .*{message}"):
        parse_protocol(text)
