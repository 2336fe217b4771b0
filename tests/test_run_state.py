"""The run state machine allows the documented life cycle and nothing out of a terminal state."""

import pytest

from app.engine.execution.run_state import IllegalTransition, RunState, transition


def test_normal_life_cycle():
    state = RunState.IDLE
    for target in (RunState.RUNNING, RunState.STOPPING, RunState.STOPPED):
        state = transition(state, target)
    assert state.terminal


@pytest.mark.parametrize("terminal", [RunState.STOPPED, RunState.ABORTED, RunState.FAULTED])
@pytest.mark.parametrize("target", list(RunState))
def test_terminal_states_are_final(terminal, target):
    with pytest.raises(IllegalTransition, match="terminal"):
        transition(terminal, target)


@pytest.mark.parametrize("source", [RunState.IDLE, RunState.RUNNING, RunState.STOPPING])
def test_a_fault_or_abort_is_reachable_from_every_live_state(source):
    assert transition(source, RunState.FAULTED) is RunState.FAULTED
    assert transition(source, RunState.ABORTED) is RunState.ABORTED


def test_cannot_skip_stopping():
    with pytest.raises(IllegalTransition, match="running cannot go to stopped"):
        transition(RunState.RUNNING, RunState.STOPPED)
