"""Binary frames between the engine and a real-time I/O target over UDP, version 1 (docs/udp-protocol.md).

Every frame: a 20-byte header, a fixed payload per frame type, and a CRC32 (zlib.crc32, the
CRC-32 of ISO-HDLC / Ethernet) over all bytes before it, stored little-endian. All fields are
little-endian, without padding; physical values are float32 in SI units.

    header    magic "HM", version, frame type, flags, payload length, sequence number, sender clock (µs)
    sensor    target -> engine every 0.5 ms: reservoir pressures and levels, pump and backflow,
              pump speed, blood temperature, pinch-valve position, input bits, validity bits
    actuator  engine -> target, one per sensor frame: echo of the latest sensor frame's sequence number
              and time (so the target measures round-trip latency), valve slides, gear-pump voltage,
              pump speed set-point, pinch-valve set-point, safety-valve outputs; flag SAFE_STATE

Version 2, the authenticated link (docs/udp-protocol.md §10): the same header (version 2) and payload,
then the session (engine nonce u32, target nonce u32) and, instead of the CRC, the first TAG_BYTES of
HMAC-SHA-256 under the pre-shared link key over every byte before the tag. `LinkAuth` encodes and
checks it; version 1 (CRC only, no authentication) is for a loopback link explicitly marked insecure.

`LinkStats` counts lost, late, duplicate, out-of-order, corrupt and foreign frames of one direction.
"""

import hashlib
import hmac
import ipaddress
import math
import struct
import zlib
from pathlib import Path
from typing import NamedTuple

from app.engine.limits import GEAR_PUMP_VOLTAGE_V, PINCH_VALVE_STEPS, PUMP_SPEED_RPM, VALVE_SLIDE, Range
from app.units import rpm_to_hz

MAGIC = b"HM"
VERSION = 1
AUTH_VERSION = 2
"""Version of the authenticated frames (session and HMAC tag instead of the CRC)."""
TAG_BYTES = 16
"""Bytes of HMAC-SHA-256 kept as the tag (128 bits)."""
MIN_KEY_BYTES = 32
"""Shortest link key accepted, bytes (256 bits, as many as the HMAC's hash)."""
SENSOR_TYPE = 1
ACTUATOR_TYPE = 2

FLAG_SAFE_STATE = 1 << 0
"""Actuator frame: the target must hold the rig in its safe state. Sensor frame: the target does."""
FLAG_WATCHDOG = 1 << 1
"""Sensor frame: the target's watchdog put it in its safe state (no valid actuator frame for 1.5 ms)."""

INPUT_ESTOP = 1 << 0
"""Sensor `inputs` bit: the hardware E-stop is pressed."""
INPUT_SAFETY_VALVE_LV_OPEN = 1 << 1
"""Sensor `inputs` bit: the LV safety valve reports open."""
INPUT_SAFETY_VALVE_AO_OPEN = 1 << 2
"""Sensor `inputs` bit: the AO safety valve reports open."""
OUTPUT_SAFETY_VALVE_LV_OPEN = 1 << 0
"""Actuator `outputs` bit: open the LV safety valve (clear: closed, the safe state)."""
OUTPUT_SAFETY_VALVE_AO_OPEN = 1 << 1
"""Actuator `outputs` bit: open the AO safety valve."""

SENSOR_VALIDITY = ("p_lv_Pa", "p_ao_Pa", "h_lv_m", "h_ao_m", "q_pump_m3_s", "q_back_m3_s", "pump_speed_Hz",
                   "blood_temp_K", "x_hv_steps", "inputs")
"""Sensor fields in the order of their bit in `valid` (bit 0: p_lv_Pa)."""
ALL_SENSORS_VALID = (1 << len(SENSOR_VALIDITY)) - 1

_HEADER = "<2sBBHHIQ"
_SENSOR = struct.Struct(_HEADER + "8fiIHH")
_ACTUATOR = struct.Struct(_HEADER + "IQ4fiHH")
_CRC = struct.Struct("<I")
HEADER_BYTES = struct.calcsize(_HEADER)
SENSOR_FRAME_BYTES = _SENSOR.size + _CRC.size
ACTUATOR_FRAME_BYTES = _ACTUATOR.size + _CRC.size
_SEQ_MODULUS = 1 << 32
_SESSION = struct.Struct("<II")


class SensorFrame(NamedTuple):
    """Target -> engine, every 0.5 ms. Physical values SI, float32 on the wire."""

    seq: int
    """Sequence number, u32, +1 per frame (wraps), 0 after the target starts."""
    t_us: int
    """Target's monotonic clock when the values were sampled, µs, u64."""
    flags: int
    """FLAG_SAFE_STATE, FLAG_WATCHDOG."""
    p_lv_Pa: float
    """LV reservoir air pressure, Pa absolute."""
    p_ao_Pa: float
    """AO reservoir air pressure, Pa absolute."""
    h_lv_m: float
    """LV reservoir fluid level above its floor, m."""
    h_ao_m: float
    """AO reservoir fluid level above its floor, m."""
    q_pump_m3_s: float
    """Blood-pump flow Q_p, m³/s."""
    q_back_m3_s: float
    """Backflow Q_back (gear pump or pinch-valve line, AO -> LV positive), m³/s."""
    pump_speed_Hz: float
    """Blood-pump speed, revolutions per second."""
    blood_temp_K: float
    """Blood temperature, K."""
    x_hv_steps: int
    """Pinch-valve slide as the stepper counts it, steps of 0.012 mm, i32."""
    valid: int
    """Validity bits in SENSOR_VALIDITY order (set: the value is a real measurement)."""
    inputs: int
    """INPUT_ESTOP, INPUT_SAFETY_VALVE_LV_OPEN, INPUT_SAFETY_VALVE_AO_OPEN."""


class ActuatorFrame(NamedTuple):
    """Engine -> target, one per sensor frame received."""

    seq: int
    """Sequence number, u32, +1 per frame (wraps)."""
    t_us: int
    """Engine's monotonic clock when the frame was sent, µs, u64."""
    flags: int
    """FLAG_SAFE_STATE: put the rig in its safe state, whatever the fields below say."""
    echo_seq: int
    """Sequence number of the newest sensor frame the engine had when it computed this one."""
    echo_t_us: int
    """That sensor frame's t_us, unchanged: target time now − echo_t_us is the round trip."""
    x_pv_lv: float
    """LV pneumatic valve slide, −1 (vacuum) .. 0 (closed, 5 V) .. 1 (supply); 5 V + 5 V·x on the MPYE."""
    x_pv_ao: float
    """AO pneumatic valve slide, as x_pv_lv."""
    u_gp_V: float
    """Gear-pump voltage, V (0-3.3; state-of-the-art design, ignored by a pinch-valve rig)."""
    pump_speed_Hz: float
    """Blood-pump speed set-point, revolutions per second."""
    x_hv_steps: int
    """Pinch-valve slide set-point, steps (0-1300; atraumatic design, ignored by a gear-pump rig)."""
    outputs: int
    """OUTPUT_SAFETY_VALVE_LV_OPEN, OUTPUT_SAFETY_VALVE_AO_OPEN."""


class FrameError(ValueError):
    """A datagram that is not a valid frame of this version; the message names the reason."""


def _with_crc(body: bytes) -> bytes:
    return body + _CRC.pack(zlib.crc32(body))


def encode_sensor(frame: SensorFrame) -> bytes:
    """The 68-byte datagram of a sensor frame (NaN values are sent as they are; clear their valid bit)."""
    f = frame
    return _with_crc(_SENSOR.pack(
        MAGIC, VERSION, SENSOR_TYPE, f.flags, _SENSOR.size - HEADER_BYTES, f.seq % _SEQ_MODULUS, f.t_us,
        f.p_lv_Pa, f.p_ao_Pa, f.h_lv_m, f.h_ao_m, f.q_pump_m3_s, f.q_back_m3_s, f.pump_speed_Hz,
        f.blood_temp_K, f.x_hv_steps, f.valid, f.inputs, 0))


_ACTUATOR_RANGES = tuple((ActuatorFrame._fields.index(name), name, allowed) for name, allowed in (
    ("x_pv_lv", VALVE_SLIDE), ("x_pv_ao", VALVE_SLIDE), ("u_gp_V", GEAR_PUMP_VOLTAGE_V),
    ("pump_speed_Hz", Range(rpm_to_hz(PUMP_SPEED_RPM.low), rpm_to_hz(PUMP_SPEED_RPM.high))),
    ("x_hv_steps", PINCH_VALVE_STEPS)))
"""(field index, name, limits) every actuator frame is checked against when encoded and decoded (Table 3.1)."""


def _check_actuator(frame: ActuatorFrame, error: type) -> None:
    for index, name, allowed in _ACTUATOR_RANGES:
        value = frame[index]
        if not allowed.low <= value <= allowed.high:  # False for NaN
            raise error(f"actuator {name} = {value} is outside {allowed.low:g}..{allowed.high:g}")


def encode_actuator(frame: ActuatorFrame) -> bytes:
    """The 60-byte datagram of an actuator frame; ValueError if a command is non-finite or off limits."""
    f = frame._replace(x_hv_steps=round(frame.x_hv_steps))
    _check_actuator(f, ValueError)
    return _with_crc(_ACTUATOR.pack(
        MAGIC, VERSION, ACTUATOR_TYPE, f.flags, _ACTUATOR.size - HEADER_BYTES, f.seq % _SEQ_MODULUS, f.t_us,
        f.echo_seq % _SEQ_MODULUS, f.echo_t_us, f.x_pv_lv, f.x_pv_ao, f.u_gp_V, f.pump_speed_Hz, f.x_hv_steps,
        f.outputs, 0))


def decode(data: bytes) -> SensorFrame | ActuatorFrame:
    """Parse and check one datagram: length, magic, version, type, payload length, CRC, reserved bits,
    and for actuator frames the command limits. FrameError names the first check that failed."""
    if len(data) < HEADER_BYTES + _CRC.size:
        raise FrameError(f"datagram of {len(data)} bytes is shorter than a header and CRC")
    magic, version, frame_type, _flags, payload_bytes = struct.unpack_from("<2sBBHH", data)
    if magic != MAGIC:
        raise FrameError(f"magic {magic!r} is not {MAGIC!r}")
    if version != VERSION:
        raise FrameError(f"protocol version {version} is not {VERSION}")
    layout, make = {SENSOR_TYPE: (_SENSOR, SensorFrame), ACTUATOR_TYPE: (_ACTUATOR, ActuatorFrame)}.get(
        frame_type, (None, None))
    if layout is None:
        raise FrameError(f"unknown frame type {frame_type}")
    if len(data) != layout.size + _CRC.size or payload_bytes != layout.size - HEADER_BYTES:
        raise FrameError(f"frame type {frame_type} of {len(data)} bytes with payload length {payload_bytes}; "
                         f"expected {layout.size + _CRC.size} and {layout.size - HEADER_BYTES}")
    (crc,) = _CRC.unpack_from(data, layout.size)
    if zlib.crc32(data[:layout.size]) != crc:
        raise FrameError("CRC32 mismatch")
    fields = layout.unpack_from(data)
    if fields[-1] != 0:
        raise FrameError(f"reserved field is {fields[-1]}, not 0")
    frame = make(fields[5], fields[6], fields[3], *fields[7:-1])  # seq, t_us, flags, payload
    if frame_type == ACTUATOR_TYPE:
        _check_actuator(frame, FrameError)
    return frame


class Session(NamedTuple):
    """Who a version-2 frame belongs to: the engine's nonce (fresh per engine session, never 0) and the
    target's (fresh per binding; 0 in the engine's hello before it has learnt the target's)."""

    engine: int
    target: int


class LinkAuth:
    """Version-2 frames under one pre-shared key (module docstring)."""

    def __init__(self, key: bytes) -> None:
        if len(key) < MIN_KEY_BYTES:
            raise ValueError(f"the link key has {len(key)} bytes (allowed: at least {MIN_KEY_BYTES})")
        self._mac = hmac.new(key, digestmod=hashlib.sha256)

    def tag(self, body: bytes) -> bytes:
        """The TAG_BYTES tag of the bytes before it."""
        mac = self._mac.copy()
        mac.update(body)
        return mac.digest()[:TAG_BYTES]

    def seal(self, datagram_v1: bytes, session: Session) -> bytes:
        """The version-2 datagram of an encoded version-1 frame (its CRC replaced by session and tag)."""
        body = datagram_v1[:2] + bytes([AUTH_VERSION]) + datagram_v1[3:-_CRC.size] + _SESSION.pack(*session)
        return body + self.tag(body)

    def open(self, data: bytes) -> tuple[SensorFrame | ActuatorFrame, Session]:
        """Check a version-2 datagram's tag, then its frame as `decode` does; FrameError names what failed."""
        if len(data) < HEADER_BYTES + _SESSION.size + TAG_BYTES:
            raise FrameError(f"datagram of {len(data)} bytes is shorter than an authenticated frame")
        if data[2] != AUTH_VERSION:
            raise FrameError(f"protocol version {data[2]} is not {AUTH_VERSION} (the link is authenticated)")
        body, tag = data[:-TAG_BYTES], data[-TAG_BYTES:]
        if not hmac.compare_digest(self.tag(body), tag):
            raise FrameError("HMAC tag mismatch")
        frame_bytes = body[:-_SESSION.size]
        v1 = frame_bytes[:2] + bytes([VERSION]) + frame_bytes[3:]
        return decode(_with_crc(v1)), Session(*_SESSION.unpack_from(body, len(frame_bytes)))


INSECURE_LOOPBACK_HINT = ("the UDP link needs a key: --key-file PATH (emulator), udp://HOST:PORT?key-file=PATH "
                          "(driver); without one only --insecure-loopback on a loopback address")


def link_auth(key: bytes | None, insecure_loopback: bool, host: str) -> LinkAuth | None:
    """The authentication of a link end: LinkAuth(key), or None for an explicitly insecure loopback link;
    ValueError for no key without insecure_loopback, or insecure_loopback on an address beyond the loopback."""
    if key is not None:
        return LinkAuth(key)
    if not insecure_loopback:
        raise ValueError(INSECURE_LOOPBACK_HINT)
    if not ipaddress.ip_address(host).is_loopback:
        raise ValueError(f"--insecure-loopback is allowed on a loopback address only, not {host}")
    return None


def load_key(path: str | Path) -> bytes:
    """The link key in a key file: hexadecimal text (at least 2 x MIN_KEY_BYTES digits); ValueError naming the
    file otherwise (`python -c "import secrets; print(secrets.token_hex(32))" > rig.key` makes one)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="ascii").strip()
        key = bytes.fromhex(text)
    except (OSError, UnicodeDecodeError, ValueError) as error:
        raise ValueError(f"{path}: not a readable key file of hexadecimal digits ({error})") from None
    if len(key) < MIN_KEY_BYTES:
        raise ValueError(f"{path}: the key has {len(key)} bytes (allowed: at least {MIN_KEY_BYTES}, "
                         f"{2 * MIN_KEY_BYTES} hexadecimal digits)")
    return key


class LinkStats:
    """Counts of one frame stream (one direction), from sequence numbers, timestamps and decode errors.

    received      frames accepted as new (in order or not)
    lost          sequence numbers skipped and not (yet) arrived; an out-of-order arrival takes one back
    late          in-order frames whose transit exceeded the stream's minimum transit by > late_after_us
                  (transit = arrival clock − sender clock; the minimum is re-learnt every `window`
                  frames, so clock drift between the two ends does not accumulate)
    duplicate     a sequence number seen before (within the last 64)
    out_of_order  a frame older than the newest one received, not seen before: the engine drops it
    corrupt       datagrams that failed to decode (length, magic, version, CRC or tag, limits)
    foreign       valid frames from another sender or of another session: ignored
    resyncs       a sequence number more than `resync_gap` behind the newest: taken as a sender restart
                  (None on an authenticated link: a session never restarts, so an old frame is a replay)
    """

    _HISTORY = 64

    def __init__(self, late_after_us: int = 500, window: int = 2000, resync_gap: int | None = 2000) -> None:
        self.late_after_us = late_after_us
        self.window = window
        self.resync_gap = math.inf if resync_gap is None else resync_gap
        self.received = self.lost = self.late = self.duplicate = self.out_of_order = self.corrupt = 0
        self.foreign = 0
        self.resyncs = 0
        self._newest: int | None = None
        self._seen = 0
        self._baseline_us = math.inf
        self._window_min_us = math.inf
        self._window_count = 0

    def record_corrupt(self) -> None:
        """Count a datagram that failed to decode."""
        self.corrupt += 1

    def restart(self) -> None:
        """Forget the sequence numbers seen: the next frame starts a new stream (a new session bound)."""
        self._newest = None

    def record_foreign(self) -> None:
        """Count a valid frame from another sender or session."""
        self.foreign += 1

    def accept(self, seq: int, sent_us: int, arrival_us: int) -> bool:
        """Count a decoded frame; True if it is the newest so far (use it), False if stale or repeated."""
        if self._newest is None:
            self._restart(seq)
        else:
            ahead = (seq - self._newest) % _SEQ_MODULUS
            if ahead >= _SEQ_MODULUS // 2:
                ahead -= _SEQ_MODULUS
            if ahead == 0 or (0 < -ahead < self._HISTORY and self._seen >> -ahead & 1):
                self.duplicate += 1
                return False
            if ahead < -self.resync_gap:
                self.resyncs += 1
                self._restart(seq)
            elif ahead < 0:
                self.out_of_order += 1
                self.lost -= 1
                self.received += 1
                if -ahead < self._HISTORY:
                    self._seen |= 1 << -ahead
                return False
            else:
                self.lost += ahead - 1
                self._seen = ((self._seen << ahead) | 1) & ((1 << self._HISTORY) - 1)
                self._newest = seq
        self.received += 1
        self._check_late(arrival_us - sent_us)
        return True

    def _restart(self, seq: int) -> None:
        self._newest, self._seen = seq, 1
        self._baseline_us = self._window_min_us = math.inf
        self._window_count = 0

    def _check_late(self, transit_us: int) -> None:
        self._window_min_us = min(self._window_min_us, transit_us)
        if transit_us - min(self._baseline_us, self._window_min_us) > self.late_after_us:
            self.late += 1
        self._window_count += 1
        if self._window_count == self.window:
            self._baseline_us, self._window_min_us, self._window_count = self._window_min_us, math.inf, 0

    def as_dict(self) -> dict:
        """The counters by name."""
        return {name: getattr(self, name) for name in
                ("received", "lost", "late", "duplicate", "out_of_order", "corrupt", "foreign", "resyncs")}
