"""`hmcl emulator`: the simulated rig behind the UDP protocol, as the real-time target would run it.

The rig is a `SimDriver` (same plant, realism and faults as the in-process driver). The loop is paced
at 2 kHz on absolute deadlines t0 + k dt, sleeping until each one. It does not spin: run with
`--realtime` it shares the engine's CPU (app/cli/emulator.py), where spinning would take the time the
engine's step needs, and at SCHED_FIFO a sleep wakes late by p99 ≈ 30 µs, p99.9 ≈ 150 µs (2-core test
VM, measured), far inside the engine's 1.5 ms watchdog. At deadline k it

    1. drains the socket: the newest valid actuator frame becomes the command (the engine's answer to
       frame k−1 arrives within period k−1, so the plant runs it for the step k−1 -> k, as the closed
       loop does); its source address becomes the peer, unless a fixed peer was given;
    2. watchdog: no valid actuator frame for WATCHDOG_PERIODS periods -> the safe state of the last
       command (frames.make_safe), counted on deadlines, missed ones included; an actuator frame with
       SAFE_STATE does the same; the next valid frame without it leaves the safe state;
    3. advances the plant one dt with the command (k > 0) and samples it (SimDriver.read);
       deadlines the loop woke too late for still advance the plant (the rig's physics does not wait),
       with the command that was waiting, but they make no sensor frame (counted as missed cycles).
       Without arrival times, the valid actuator frames found waiting count one period of the engine's
       life each (it answers once a period): a last answer that came during the stall keeps the rig
       running for 3 periods after the stall began, an engine that answered throughout for all of it;
    4. sends sensor frame k to the peer, `copies` times (docs/udp-protocol.md §1: redundant
       transmission), each copy through the impairments on its own: dropped with probability `loss`,
       else released latency + jitter·U(−1, 1) after it was sampled (not earlier than that; a jitter
       above half a period reorders frames). Impairments act on the sensor frames, target -> engine, only.

Before the first actuator frame (and without a fixed peer) nothing is sent and the rig is safe.

With a link key (docs/udp-protocol.md §10) the target binds: the first authenticated actuator frame (the
engine's hello) binds its source address and engine nonce, with a fresh target nonce sent back in
every sensor frame. While bound, every datagram from another address or session is ignored (counted
foreign), a command is applied only from a frame carrying the target nonce (hellos, without it, keep
the rig safe), and sequence numbers never go back (a replay is stale). Only a hello (target nonce 0)
binds; once the bound session has been silent for REBIND_PERIODS, the next engine session's hello
may rebind. A fixed peer restricts who may bind.
Without a key the emulator refuses to start, except with insecure_loopback (version-1 frames).
"""

import gc
import heapq
import math
import secrets
import socket
import time
from typing import NamedTuple

import numpy as np

from app.drivers.sim import SimDriver
from app.engine.frames import make_safe
from app.drivers.udp import RECEIVE_BUFFER_BYTES, actuator_to_engine, drain, engine_to_sensor
from app.drivers.udp_frames import (
    FLAG_SAFE_STATE, FLAG_WATCHDOG, ActuatorFrame, LinkStats, Session, encode_sensor, link_auth,
)
from app.engine import frames as F
from app.engine.limits import ENGINE_STEP_S

SENSOR_COPIES = 2
"""Datagrams sent per sensor frame (docs/udp-protocol.md §1): with independent losses p, a period loses its
frame with p², so a 3-period watchdog trips with p⁶ per period (5 % loss: once in ~9 h instead of every ~4 s)."""
WATCHDOG_PERIODS = 3
"""Periods without a valid actuator frame after which the target enters its safe state (1.5 ms)."""
REBIND_PERIODS = 200
"""Periods without a valid frame of the bound session after which another engine's hello may bind (0.1 s)."""


class Impairments(NamedTuple):
    """Network impairments applied to the sensor frames."""

    latency_s: float = 0.0
    """Added one-way delay, s."""
    jitter_s: float = 0.0
    """Half-width of the uniform spread around the latency, s."""
    loss: float = 0.0
    """Fraction of sensor frames dropped, 0-1."""


class Emulator:
    """The rig target on a UDP socket (module docstring). `run()` until the duration, stop() or SIGTERM."""

    def __init__(self, host: str, port: int, sim: SimDriver, impairments: Impairments = Impairments(),
                 seed: int = 0, peer: tuple[str, int] | None = None, dt_s: float = ENGINE_STEP_S,
                 copies: int = SENSOR_COPIES, key: bytes | None = None, insecure_loopback: bool = False) -> None:
        self.sim, self.impairments, self.dt_s, self.copies = sim, impairments, dt_s, copies
        self._auth = link_auth(key, insecure_loopback, host)
        self.session: Session | None = None
        """The bound session (authenticated link), or None."""
        self._silent_periods = 0
        """Periods since the last valid actuator frame, as of the current drain."""
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.address = self.sock.getsockname()
        self.peer = peer
        self._fixed_peer = peer is not None
        self._rng = np.random.default_rng([seed, 1])
        """Impairment draws, a stream apart from the sim's (which is seeded like the closed loop)."""
        self.link = LinkStats(resync_gap=None if self._auth is not None else 2000)
        """Counters of the actuator-frame stream."""
        self._command = np.zeros(F.N_ACTUATORS)
        make_safe(self._command)
        self._queue: list = []
        self._seq = 0
        self._stop = False
        self.counts = dict(steps=0, sent=0, dropped=0, send_errors=0, watchdog_trips=0, safe_steps=0,
                           missed_cycles=0, max_late_s=0.0)
        gc.collect()  # set-up done, before any real-time priority: the full collection took ~60 ms at SCHED_FIFO 51
        gc.freeze()  # on the engine's CPU (issue 15); frozen, later collections skip every loaded module

    def stop(self) -> None:
        """Ask the loop to end after the current step (signal-handler safe)."""
        self._stop = True

    def _receive(self, k: int, last_rx: int) -> int:
        """Step 1: take the newest valid actuator frame; returns the step of the last one received."""
        self._silent_periods = k - last_rx
        newest, source, _, session = drain(self.sock, self.link, ActuatorFrame, self._auth, self._admit)
        if newest is None:
            return last_rx
        actuator_to_engine(newest, self._command)
        if self._auth is not None and session.target != self.session.target:
            make_safe(self._command)  # a hello (target nonce 0) never moves the rig
        if not self._fixed_peer:
            self.peer = source
        return k

    def _admit(self, session: Session | None, address) -> bool:
        """Whether a valid actuator frame is this link's. An authenticated hello binds an unbound target, or
        rebinds one whose session has been silent for REBIND_PERIODS (the next engine session)."""
        if self._auth is None:
            return True
        if self.session is not None and address == self.peer and session.engine == self.session.engine:
            return session.target in (0, self.session.target)
        may_bind = self.session is None or self._silent_periods >= REBIND_PERIODS
        if not may_bind or session.target != 0 or (self._fixed_peer and address != self.peer):
            return False
        self.session = Session(session.engine, secrets.randbits(31) * 2 + 1)
        self.peer = address
        self.link.restart()
        return True

    def _send_due(self, now_s: float) -> None:
        """Send every queued sensor frame whose release time has come."""
        while self._queue and self._queue[0][0] <= now_s:
            data = heapq.heappop(self._queue)[-1]
            try:
                self.sock.sendto(data, self.peer)
                self.counts["sent"] += 1
            except OSError:  # the engine's port is closed (ICMP), or the buffer is full
                self.counts["send_errors"] += 1

    def _emit(self, data: bytes, sampled_s: float) -> None:
        """Step 4: per copy, drop, or queue for release at the sampling time plus the delay."""
        imp = self.impairments
        for copy in range(self.copies):
            if imp.loss > 0.0 and self._rng.random() < imp.loss:
                self.counts["dropped"] += 1
                continue
            delay = imp.latency_s + (imp.jitter_s * self._rng.uniform(-1.0, 1.0) if imp.jitter_s > 0.0 else 0.0)
            heapq.heappush(self._queue, (sampled_s + max(delay, 0.0), self._seq, copy, data))
        self._send_due(time.monotonic())

    def _wait(self, deadline: float) -> None:
        """Sleep until the deadline, waking to release queued frames on time meanwhile."""
        while True:
            now = time.monotonic()
            if now >= deadline:
                return
            self._send_due(now)
            wake = min(deadline, self._queue[0][0]) if self._queue else deadline
            time.sleep(wake - now)

    def run(self, duration_s: float | None = None) -> dict:
        """Run the paced loop; returns the counters and the actuator-stream LinkStats."""
        n_steps = math.inf if duration_s is None else round(duration_s / self.dt_s)
        counts, sim = self.counts, self.sim
        last_rx = -WATCHDOG_PERIODS
        watchdog = True
        t0 = time.monotonic()
        k = 0
        while k < n_steps and not self._stop:
            deadline = t0 + k * self.dt_s
            self._wait(deadline)
            now = time.monotonic()
            late = now - deadline
            counts["max_late_s"] = max(counts["max_late_s"], late)
            missed = min(int(late / self.dt_s), n_steps - k - 1)
            received = self.link.received
            last_rx = self._receive(k + missed, last_rx)
            if missed and last_rx == k + missed:  # frames waited through the stall: one per period the engine lived
                last_rx = min(k + missed, k - 1 + self.link.received - received)
            for _ in range(missed):
                watchdog = self._watchdog(k, last_rx, watchdog)
                self._missed_step(k)
                k += 1
            watchdog = self._watchdog(k, last_rx, watchdog)
            if k > 0:
                sim.write(self._command)
            safe = bool(sim.applied[F.A_SAFE] >= 0.5)
            counts["safe_steps"] += int(safe)
            sampled_ns = time.monotonic_ns()
            sensors, validity = sim.read()
            if self.peer is not None and (self._auth is None or self.session is not None):
                flags = (FLAG_SAFE_STATE if safe else 0) | (FLAG_WATCHDOG if watchdog else 0)
                frame = engine_to_sensor(sensors, validity, self._seq, sampled_ns // 1000, flags,
                                         sim.applied[F.A_SAFETY_OPEN] >= 0.5)
                data = encode_sensor(frame)
                self._emit(data if self._auth is None else self._auth.seal(data, self.session), sampled_ns * 1e-9)
                self._seq += 1
            counts["steps"] += 1
            k += 1
        return {**counts, "t_s": sim.k * self.dt_s, "actuator": self.link.as_dict()}

    def _watchdog(self, k: int, last_rx: int, engaged: bool) -> bool:
        """Step 2 at deadline k: engage (the safe state of the last command) once the last valid actuator frame
        is WATCHDOG_PERIODS old, on the target's clock: in deadlines the loop missed too, as a hardware watchdog
        timer would, so a stalled loop never runs the rig on a stale command for longer. Returns the new state."""
        expired = k - last_rx >= WATCHDOG_PERIODS
        if expired and not engaged:
            self.counts["watchdog_trips"] += 1
        if expired:
            make_safe(self._command)
        return expired

    def _missed_step(self, k: int) -> None:
        """A deadline the loop woke too late for: the rig's physics goes on with the held command; no sensor
        frame is made (sequence numbers count frames sent, docs/udp-protocol.md §2)."""
        if k > 0:
            self.sim.write(self._command)
        self.sim.read()
        self.counts["missed_cycles"] += 1
        self.counts["steps"] += 1

    def close(self) -> None:
        """Close the socket (frames still queued are dropped)."""
        self.sock.close()
