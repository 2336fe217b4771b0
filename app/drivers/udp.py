"""The engine's side of the UDP link to a real-time I/O target (docs/udp-protocol.md, app/drivers/udp_frames.py).

`open()` starts the session: it sends safe-state actuator frames every 10 ms until the first valid
sensor frame arrives (TimeoutError after `open_timeout_s`). Then per period `wait()` blocks until a
new valid sensor frame is in (at most one period), and `read()` drains the non-blocking socket,
counts every datagram in `LinkStats` (lost, late, duplicate, out-of-order, corrupt) and returns the
newest valid sensor frame that arrived since the last read, or None;
`write()` answers with an actuator frame that echoes that frame's sequence number and time. A command
that cannot be encoded (non-finite, off Table 3.1) is never sent: a safe-state frame goes instead
(counted as refused). The socket is connected, so datagrams from any other address are dropped by
the kernel, and a dead target's ICMP "port unreachable" is counted, not raised.

With a link key (docs/udp-protocol.md §10) every frame is version 2: the engine picks a fresh nonce per
session, its hello frames carry it with target nonce 0, and it keeps only sensor frames whose tag
checks, with its nonce and, once the first one has told it, the target's; a target that rebinds (a new
nonce) is a lost link. Without a key the driver refuses to open, except with insecure_loopback.

Arrival time is the engine's monotonic clock when `read()` drains the datagram, so `late` includes
the time a frame waited in the socket for the engine's next read (up to one period).

The conversion between wire frames and engine frames (`sensor_to_engine`, `engine_to_sensor`,
`actuator_to_engine`) is shared with the emulator.
"""

import math
import operator
import secrets
import select
import socket
import time

import numpy as np

from app.drivers.base import Driver
from app.drivers.udp_frames import (
    ALL_SENSORS_VALID, FLAG_SAFE_STATE, INPUT_ESTOP, INPUT_SAFETY_VALVE_AO_OPEN, INPUT_SAFETY_VALVE_LV_OPEN,
    OUTPUT_SAFETY_VALVE_AO_OPEN, OUTPUT_SAFETY_VALVE_LV_OPEN, SENSOR_VALIDITY, ActuatorFrame, FrameError,
    LinkAuth, LinkStats, SensorFrame, Session, decode, encode_actuator, link_auth,
)
from app.engine import frames as F

HELLO_INTERVAL_S = 0.01
"""Safe-state frames are sent this often while the session opens, s (docs/udp-protocol.md §1)."""
SAFE_STATE_REPEATS = 3
"""safe_state() sends this many safe-state frames, so one lost datagram does not leave the rig running."""
RECEIVE_BUFFER_BYTES = 1 << 20
"""Socket receive buffer asked for (the kernel may cap it): room for a stall of the engine without loss."""
MAX_DATAGRAM_BYTES = 2048
"""Largest datagram read; anything longer is truncated and then fails decoding (corrupt)."""
BOTH_SAFETY_VALVES_OPEN = OUTPUT_SAFETY_VALVE_LV_OPEN | OUTPUT_SAFETY_VALVE_AO_OPEN

_WIRE_TO_ENGINE = {"p_lv_Pa": F.S_P_LV, "p_ao_Pa": F.S_P_AO, "h_lv_m": F.S_H_LV, "h_ao_m": F.S_H_AO,
                   "q_pump_m3_s": F.S_Q_PUMP, "q_back_m3_s": F.S_Q_BACK, "pump_speed_Hz": F.S_SPEED,
                   "blood_temp_K": F.S_TEMP, "x_hv_steps": F.S_X_HV, "inputs": F.S_ESTOP}
"""Sensor-frame field -> engine sensor index, for every field with a validity bit."""
_VALID_BITS = tuple((1 << SENSOR_VALIDITY.index(name), 1 << index) for name, index in _WIRE_TO_ENGINE.items())
"""(wire validity bit, engine validity bit) pairs."""
_ENGINE_VALIDITY = tuple(sum(engine for wire, engine in _VALID_BITS if valid & wire) | 1 << F.S_T
                         for valid in range(1 << len(SENSOR_VALIDITY)))
"""Engine validity bits by wire validity bits (the engine's time stamp t_s is always valid)."""
_ANALOGUE_NAMES = tuple(name for name in _WIRE_TO_ENGINE if name not in ("inputs", "x_hv_steps"))
_ANALOGUE_FIELDS = operator.attrgetter(*_ANALOGUE_NAMES)
"""The float32 fields of a SensorFrame, in the order of _ANALOGUE_INDEX."""
_ANALOGUE_INDEX = np.array([_WIRE_TO_ENGINE[name] for name in _ANALOGUE_NAMES])


_F32_MAX = float(np.finfo(np.float32).max)


def _f32(value: float) -> float:
    """value, or ±inf if float32 cannot hold it (struct's 'f' refuses such values)."""
    return value if abs(value) <= _F32_MAX or not math.isfinite(value) else math.copysign(math.inf, value)


def now_us() -> int:
    """This host's monotonic clock, µs (the protocol's time stamps)."""
    return time.monotonic_ns() // 1000


def sensor_to_engine(frame: SensorFrame, out: np.ndarray) -> int:
    """Fill an engine sensor frame (S_*) from a wire sensor frame; returns the engine validity bits."""
    out[_ANALOGUE_INDEX] = _ANALOGUE_FIELDS(frame)
    out[F.S_T] = frame.t_us * 1e-6
    out[F.S_X_HV] = frame.x_hv_steps
    out[F.S_ESTOP] = 1.0 if frame.inputs & INPUT_ESTOP else 0.0
    return _ENGINE_VALIDITY[frame.valid & ALL_SENSORS_VALID]


def engine_to_sensor(sensors: np.ndarray, validity: int, seq: int, t_us: int, flags: int,
                     safety_valves_open: bool) -> SensorFrame:
    """The wire sensor frame of an engine sensor frame (the target's side). A value float32 cannot hold
    (beyond ±3.4e38) is sent as ±inf; a non-finite pinch-valve count is sent as 0 with its bit cleared."""
    valid = 0
    for wire_bit, engine_bit in _VALID_BITS:
        if validity & engine_bit:
            valid |= wire_bit
    x_hv = sensors[F.S_X_HV]
    if math.isfinite(x_hv):
        x_hv_steps = round(x_hv)
    else:
        x_hv_steps = 0
        valid &= ~(1 << SENSOR_VALIDITY.index("x_hv_steps"))
    inputs = (INPUT_ESTOP if sensors[F.S_ESTOP] >= 0.5 else 0) | \
        (INPUT_SAFETY_VALVE_LV_OPEN | INPUT_SAFETY_VALVE_AO_OPEN if safety_valves_open else 0)
    return SensorFrame(seq, t_us, flags, _f32(sensors[F.S_P_LV]), _f32(sensors[F.S_P_AO]), _f32(sensors[F.S_H_LV]),
                       _f32(sensors[F.S_H_AO]), _f32(sensors[F.S_Q_PUMP]), _f32(sensors[F.S_Q_BACK]),
                       _f32(sensors[F.S_SPEED]), _f32(sensors[F.S_TEMP]), x_hv_steps, valid, inputs)


def actuator_to_engine(frame: ActuatorFrame, out: np.ndarray) -> None:
    """Fill an engine actuator frame (A_*) from a wire actuator frame (the target's side)."""
    out[F.A_X_PV_LV] = frame.x_pv_lv
    out[F.A_X_PV_AO] = frame.x_pv_ao
    out[F.A_U_GP] = frame.u_gp_V
    out[F.A_X_HV] = frame.x_hv_steps
    out[F.A_SAFETY_OPEN] = 1.0 if frame.outputs & BOTH_SAFETY_VALVES_OPEN == BOTH_SAFETY_VALVES_OPEN else 0.0
    out[F.A_SPEED] = frame.pump_speed_Hz
    out[F.A_SAFE] = 1.0 if frame.flags & FLAG_SAFE_STATE else 0.0


def drain(sock: socket.socket, stats: LinkStats, frame_type: type, auth: LinkAuth | None = None, admit=None):
    """Read every datagram waiting on a non-blocking socket; count each in stats.

    With auth only version-2 frames whose tag checks are valid, and admit(session, address) -> bool says
    whether a valid one belongs to this link (False: counted foreign, ignored).
    Returns (newest accepted frame of frame_type or None, its source address, ICMP errors seen, its session)."""
    newest, source, refused, session = None, None, 0, None
    while True:
        try:
            data, address = sock.recvfrom(MAX_DATAGRAM_BYTES)
        except BlockingIOError:
            break
        except ConnectionRefusedError:
            refused += 1
            continue
        arrival = now_us()
        try:
            frame, frame_session = auth.open(data) if auth is not None else (decode(data), None)
        except FrameError:
            stats.record_corrupt()
            continue
        if not isinstance(frame, frame_type):
            stats.record_corrupt()
        elif admit is not None and not admit(frame_session, address):
            stats.record_foreign()
        elif stats.accept(frame.seq, frame.t_us, arrival):
            newest, source, session = frame, address, frame_session
    return newest, source, refused, session


class UdpDriver(Driver):
    """A real-time I/O target at HOST:PORT over UDP (module docstring)."""

    clocked = True

    def __init__(self, host: str, port: int, open_timeout_s: float = 2.0, key: bytes | None = None,
                 insecure_loopback: bool = False) -> None:
        self.name = f"udp://{host}:{port}"
        self.address = (host, port)
        self.open_timeout_s = open_timeout_s
        self._auth = link_auth(key, insecure_loopback, host)
        self._session = Session(secrets.randbits(31) * 2 + 1, 0)
        """This session's nonces: the engine's (odd, never 0), the target's once its first frame came."""
        self.link = LinkStats(resync_gap=None if self._auth is not None else 2000)
        """Counters of the sensor-frame stream (udp_frames.LinkStats)."""
        self._sock: socket.socket | None = None
        self._frame = np.zeros(F.N_SENSORS)
        self._last: SensorFrame | None = None
        self._fresh = False
        """A sensor frame newer than the last one read() returned is in self._last."""
        self._seq = 0
        self._last_good = ActuatorFrame(0, 0, 0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0, 0)
        self._sent = self._send_errors = self._refused_commands = self._icmp_errors = 0

    def open(self) -> None:
        """Connect and wait for the first valid sensor frame (TimeoutError naming the target if none comes)."""
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
        sock.connect(self.address)
        sock.setblocking(False)
        self._sock = sock
        deadline = time.monotonic() + self.open_timeout_s
        while time.monotonic() < deadline:
            self.safe_state()
            select.select([sock], [], [], HELLO_INTERVAL_S)
            if self._receive():
                return
        sock.close()
        self._sock = None
        raise TimeoutError(f"no sensor frame from {self.name} within {self.open_timeout_s:g} s")

    def _receive(self) -> bool:
        """Drain the socket; keep the newest valid sensor frame. True if a new one is waiting for read()."""
        newest, _, refused, session = drain(self._sock, self.link, SensorFrame, self._auth, self._admit)
        self._icmp_errors += refused
        if session is not None and self._session.target == 0:
            self._session = session  # the target's nonce, learnt from its first authenticated frame
        if newest is not None:
            self._last = newest
            self._fresh = True
        return self._fresh

    def _admit(self, session: Session | None, _address) -> bool:
        """An authenticated sensor frame belongs to this session: our nonce, and the target's once known."""
        return session is None or (session.engine == self._session.engine
                                   and self._session.target in (0, session.target))

    def read(self) -> tuple[np.ndarray | None, int]:
        """The newest valid sensor frame that arrived since the last read, or (None, 0)."""
        if not self._receive():
            return None, 0
        self._fresh = False
        return self._frame, sensor_to_engine(self._last, self._frame)

    def wait(self, timeout_s: float) -> bool:
        """Block until a new valid sensor frame is waiting, at most timeout_s; True if one is.

        A datagram that proves a duplicate copy, stale or corrupt does not end the wait, so the engine
        does not run an empty step for it (each redundant copy would otherwise count as a missing frame)."""
        deadline = time.monotonic() + max(timeout_s, 0.0)
        while not self._receive():
            remaining = deadline - time.monotonic()
            if remaining <= 0.0 or not select.select([self._sock], [], [], remaining)[0]:
                return self._receive()
        return True

    def _command_frame(self, actuators: np.ndarray) -> ActuatorFrame:
        last = self._last
        safe = not actuators[F.A_SAFE] < 0.5
        return ActuatorFrame(
            self._seq, now_us(), FLAG_SAFE_STATE if safe else 0, last.seq if last else 0, last.t_us if last else 0,
            float(actuators[F.A_X_PV_LV]), float(actuators[F.A_X_PV_AO]), float(actuators[F.A_U_GP]),
            float(actuators[F.A_SPEED]), round(float(actuators[F.A_X_HV])),
            BOTH_SAFETY_VALVES_OPEN if actuators[F.A_SAFETY_OPEN] >= 0.5 else 0)

    def _safe_frame(self) -> ActuatorFrame:
        """A safe-state frame that holds the last good pinch-valve and speed commands."""
        last = self._last
        return self._last_good._replace(
            seq=self._seq, t_us=now_us(), flags=FLAG_SAFE_STATE, echo_seq=last.seq if last else 0,
            echo_t_us=last.t_us if last else 0, x_pv_lv=0.0, x_pv_ao=0.0, u_gp_V=0.0, outputs=0)

    def write(self, actuators: np.ndarray) -> None:
        """Send this period's actuator frame (a safe-state frame instead if it cannot be encoded)."""
        try:
            frame = self._command_frame(actuators)
            data = encode_actuator(frame)
        except (ValueError, OverflowError):
            self._refused_commands += 1
            data = encode_actuator(self._safe_frame())
        else:
            if not frame.flags & FLAG_SAFE_STATE:
                self._last_good = frame
        self._send(data)

    def _send(self, data: bytes) -> None:
        if self._auth is not None:
            data = self._auth.seal(data, self._session)
        self._seq += 1
        try:
            self._sock.send(data)
            self._sent += 1
        except OSError:  # buffer full, or the target's ICMP error of an earlier datagram
            self._send_errors += 1

    def safe_state(self) -> None:
        """Send SAFE_STATE_REPEATS safe-state frames."""
        for _ in range(SAFE_STATE_REPEATS):
            self._send(encode_actuator(self._safe_frame()))

    def close(self) -> None:
        """Safe state, then close the socket."""
        if self._sock is not None:
            self.safe_state()
            self._sock.close()
            self._sock = None

    def stats(self) -> dict:
        """sensor-stream LinkStats, frames sent, send errors, refused commands, ICMP errors, target flags."""
        return {"sensor": self.link.as_dict(), "sent": self._sent, "send_errors": self._send_errors,
                "refused_commands": self._refused_commands, "icmp_errors": self._icmp_errors,
                "target_flags": self._last.flags if self._last else None}
