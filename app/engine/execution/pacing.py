"""The engine's clock inside compiled code: a paced block of periods on the simulated rig with no Python per period.

A paced run used to call the compiled step from Python once per period: the Python around it (the E-stop
check, the inbox, the set-points, the driver's bookkeeping, the telemetry write, the timing record) cost
more than the step, and after every sleep it ran on cold caches. Measured on partial-91 with the sim driver
(`hmcl run … --driver sim --realtime --json`, last round): execution mean 21.6-34.9 µs, p99 95-135 µs.
So on the simulated rig the waiting moves into the compiled chunk (step.sim_chunk): each period it sleeps
until shortly before its deadline (clock_nanosleep, TIMER_ABSTIME), spins to it on CLOCK_MONOTONIC, reads
the E-stop flag from shared memory, runs the step and stamps the row with its lateness and execution time.
Python runs between blocks of at most `PACED_BLOCK_STEPS` periods (the inbox's poll interval), in the slack
before the next block's first deadline; its time there is reported on its own (timing.LoopTiming's
`between_blocks`), and a block boundary that overruns that slack shows as the next period's lateness.

The block keeps the GIL while it sleeps: the engine process has no other thread that must run within 10 ms
(its queues' feeder threads wait for the next block), and a kernel that released it would have to take it
back on return, behind whichever thread held it then (up to the 5 ms switch interval: a missed deadline).

The clock and the sleep are libc calls declared by name in the compiled code (not ctypes pointers), so the
kernels that use them stay in numba's on-disk cache. CLOCK_MONOTONIC is the clock of Python's
time.monotonic_ns and time.perf_counter on Linux.

`pace` (int64 array, PACE_* slots) carries the block's clock from Python into the kernel and back:

    PACE_T0_NS      deadline of period 0, ns of CLOCK_MONOTONIC; 0 = unpaced (no waiting, exec 0)
    PACE_PERIOD     index of the next period's deadline (advanced past missed periods: no catching up)
    PACE_DT_NS      the period, ns
    PACE_SPIN_NS    the last part of a wait spent spinning instead of sleeping, ns
    PACE_RETURN_NS  when the kernel returned, ns (written by the kernel)
    PACE_TIMED      1: stamp each row with its execution time (the engine's timed steps, paced or not); 0: leave
                    it 0 (the fast path, whose rows carry no timing)
"""

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

PACE_T0_NS, PACE_PERIOD, PACE_DT_NS, PACE_SPIN_NS, PACE_RETURN_NS, PACE_TIMED = range(6)
N_PACE = 6

PACED_BLOCK_STEPS = 20
"""Most periods a paced block runs before Python takes the rows, the commands and the set-points (10 ms at
2 kHz, the inbox's poll interval loop.INBOX_POLL_STEPS)."""

_CLOCK_MONOTONIC = 1
_TIMER_ABSTIME = 1
_NS_PER_S = 1_000_000_000


def _timespec():
    i64 = ir.IntType(64)
    return ir.LiteralStructType([i64, i64])


@intrinsic
def monotonic_ns(typingctx):
    """CLOCK_MONOTONIC now, ns (libc clock_gettime)."""

    def codegen(context, builder, signature, args):
        i32, i64 = ir.IntType(32), ir.IntType(64)
        fnty = ir.FunctionType(i32, [i32, _timespec().as_pointer()])
        clock_gettime = cgutils.get_or_insert_function(builder.module, fnty, "clock_gettime")
        spec = cgutils.alloca_once(builder, _timespec())
        builder.call(clock_gettime, [ir.Constant(i32, _CLOCK_MONOTONIC), spec])
        seconds = builder.load(cgutils.gep_inbounds(builder, spec, 0, 0))
        nanoseconds = builder.load(cgutils.gep_inbounds(builder, spec, 0, 1))
        return builder.add(builder.mul(seconds, ir.Constant(i64, _NS_PER_S)), nanoseconds)

    return types.int64(), codegen


@intrinsic
def sleep_until_ns(typingctx, deadline_ns):
    """Sleep until CLOCK_MONOTONIC reaches deadline_ns (libc clock_nanosleep, TIMER_ABSTIME); returns its error
    code (0, or EINTR when a signal woke it early: the caller spins the rest)."""

    def codegen(context, builder, signature, args):
        i32, i64 = ir.IntType(32), ir.IntType(64)
        fnty = ir.FunctionType(i32, [i32, i32, _timespec().as_pointer(), _timespec().as_pointer()])
        clock_nanosleep = cgutils.get_or_insert_function(builder.module, fnty, "clock_nanosleep")
        spec = cgutils.alloca_once(builder, _timespec())
        billion = ir.Constant(i64, _NS_PER_S)
        builder.store(builder.sdiv(args[0], billion), cgutils.gep_inbounds(builder, spec, 0, 0))
        builder.store(builder.srem(args[0], billion), cgutils.gep_inbounds(builder, spec, 0, 1))
        code = builder.call(clock_nanosleep, [ir.Constant(i32, _CLOCK_MONOTONIC), ir.Constant(i32, _TIMER_ABSTIME),
                                              spec, ir.Constant(_timespec().as_pointer(), None)])
        return builder.sext(code, i64)

    return types.int64(types.int64), codegen


@njit(cache=True, inline="always")
def wait_for_period(pace):
    """Wait for the deadline of period pace[PACE_PERIOD] (sleep, then spin its last PACE_SPIN_NS); return (start,
    lateness) in ns, start being when the period's work begins. A start one or more periods late skips the missed
    deadlines (the next period is the first still ahead), as the Python loop did."""
    dt_ns = pace[PACE_DT_NS]
    deadline = pace[PACE_T0_NS] + pace[PACE_PERIOD] * dt_ns
    now = monotonic_ns()
    if deadline - now > pace[PACE_SPIN_NS]:
        sleep_until_ns(deadline - pace[PACE_SPIN_NS])
        now = monotonic_ns()
    while now < deadline:
        now = monotonic_ns()
    late = now - deadline
    pace[PACE_PERIOD] += 1 + late // dt_ns
    return now, late


def new_pace(dt_s: float, spin_s: float) -> np.ndarray:
    """An unpaced `pace` array (PACE_T0_NS 0) with the period and spin time set."""
    pace = np.zeros(N_PACE, dtype=np.int64)
    pace[PACE_DT_NS] = round(dt_s * _NS_PER_S)
    pace[PACE_SPIN_NS] = round(spin_s * _NS_PER_S)
    return pace
