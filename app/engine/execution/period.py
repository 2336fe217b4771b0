"""The engine's compiled call: the one step (step.py) with its long-lived arguments held in one object.

A call from Python into a numba kernel unboxes every argument each time: each array costs a MemInfo, each
NamedTuple a float conversion per field. The step's arguments are the simulated rig's kernel state, the
supervisor's and the program's arrays, the command, the row: measured on partial-91 (`benchmarks/
closed_loop_speed.py`, "per-period path"), unboxing them took 4.3 µs of every period, more than the step
computes (1.5-2 µs). They live as long as the run and are changed only in place, so `PeriodContext` (a numba
StructRef) holds them and a period unboxes that one object (0.3 µs) plus the set-points, which the program
replaces at its re-reads (program.SETPOINT_FIELDS, 1.25 µs).

    sim_periods(context, setpoints, n_steps, k0, dt_s)
                                                  the simulated rig: step.sim_chunk, a block of periods
                                                  paced (pacing.py) or a chunk unpaced (rows into context.rows)
    hardware_period(context, setpoints, t_s, late_s, sensors, validity, have_frame)
                                                  any other driver: step.engine_step between its read and write

One kernel serves the paced and the unpaced simulated rig, so a cold start compiles sim_chunk once (called
with a literal 1 it was a second specialisation: 12 s more of a loaded machine's first pre-flight).
Both return what the step does; `rig` is None in a hardware context.
"""

from numba import njit, types
from numba.experimental import structref

from app.engine.execution.step import engine_step, sim_chunk


@structref.register
class PeriodContextType(types.StructRef):
    """numba's type of a PeriodContext (one per combination of its fields' types)."""

    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class PeriodContext(structref.StructRefProxy):
    """The step's long-lived arguments (module docstring); build it with `new_period_context`."""


structref.define_proxy(PeriodContext, PeriodContextType, ["rig", "supervisor", "program", "command", "row", "rows", "pace",
                                                         "estop"])


@njit(cache=True)
def new_period_context(rig, supervisor, program, command, row, rows, pace, estop):
    """A PeriodContext of these objects (not copies: the kernels write into the caller's arrays). rig: the simulated
    rig's kernel_state() or None; supervisor: safety.SupervisorArrays; program: program_state.ProgramArrays; command:
    the actuator frame; row: the telemetry row; rows: the block of rows sim_periods writes ((n, len(row))); pace:
    pacing.new_pace's clock of a paced block; estop: the shared E-stop flag (int8[1]) a paced block reads."""
    return PeriodContext(rig, supervisor, program, command, row, rows, pace, estop)


@njit(cache=True)
def sim_periods(context, setpoints, n_steps, k0, dt_s):
    """n_steps periods on the simulated rig from step k0 (step.sim_chunk; context.rows holds at least n_steps rows),
    paced by context.pace; returns (steps run, whether the last frame was used)."""
    return sim_chunk(n_steps, k0, dt_s, context.rig, context.supervisor, setpoints, context.program, context.command,
                     context.row, context.rows, context.pace, context.estop)


@njit(cache=True)
def hardware_period(context, setpoints, t_s, late_s, sensors, validity, have_frame):
    """One period between a driver's read and write (step.engine_step); returns whether the frame was used."""
    sv_state, sv_table, sv_previous, sv_frozen, sv_low, sv_high, sv_clamp_counts, sv_last_good, sv_snapshot = \
        context.supervisor
    patient_state, patient_out, refs, control, history, learning, filter_ad, filter_bd, filter_lv, filter_ao, \
        counters = context.program
    return engine_step(t_s, late_s, sensors, validity, have_frame, sv_state, sv_table, sv_previous, sv_frozen, sv_low,
                       sv_high, sv_clamp_counts, sv_last_good, sv_snapshot, setpoints, patient_state, patient_out,
                       refs, control, history, learning, filter_ad, filter_bd, filter_lv, filter_ao, counters,
                       context.command, context.row)
