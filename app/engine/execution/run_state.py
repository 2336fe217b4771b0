"""Run state machine: idle -> running -> stopping -> stopped, or -> aborted / faulted (terminal states are final)."""

from enum import Enum


class RunState(str, Enum):
    """Life cycle of one run."""

    IDLE = "idle"
    RUNNING = "running"
    STOPPING = "stopping"
    STOPPED = "stopped"
    ABORTED = "aborted"
    FAULTED = "faulted"

    @property
    def terminal(self) -> bool:
        """True for stopped, aborted and faulted: nothing leaves them."""
        return self in TERMINAL_STATES


TERMINAL_STATES = frozenset({RunState.STOPPED, RunState.ABORTED, RunState.FAULTED})

ALLOWED_TRANSITIONS = {
    RunState.IDLE: frozenset({RunState.RUNNING, RunState.ABORTED, RunState.FAULTED}),
    RunState.RUNNING: frozenset({RunState.STOPPING, RunState.ABORTED, RunState.FAULTED}),
    RunState.STOPPING: frozenset({RunState.STOPPED, RunState.ABORTED, RunState.FAULTED}),
    RunState.STOPPED: frozenset(),
    RunState.ABORTED: frozenset(),
    RunState.FAULTED: frozenset(),
}


class IllegalTransition(ValueError):
    """A transition the state machine does not allow (for example out of a terminal state)."""


def transition(current: RunState, target: RunState) -> RunState:
    """Return target if current -> target is allowed, else raise IllegalTransition naming both."""
    if target not in ALLOWED_TRANSITIONS[current]:
        allowed = ", ".join(sorted(s.value for s in ALLOWED_TRANSITIONS[current])) or "none (terminal)"
        raise IllegalTransition(f"run state {current.value} cannot go to {target.value}; allowed: {allowed}")
    return target
