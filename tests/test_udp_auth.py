"""The authenticated rig link (docs/udp-protocol.md §10): HMAC-SHA-256 tags under a pre-shared key, sessions bound
to one peer, no replay, no unauthenticated link beyond an explicit insecure loopback (issue 15, item 4)."""

import socket
import threading
import time

import numpy as np
import pytest

from app.cli import main
from app.drivers.base import check_driver_spec
from app.drivers.emulator import Emulator
from app.drivers.sim import SimDriver
from app.drivers.udp import UdpDriver
from app.drivers.udp_frames import (
    ActuatorFrame, FrameError, LinkAuth, Session, SensorFrame, encode_actuator, encode_sensor, load_key,
)
from app.engine import frames as F
from app.engine.plant.realism import IDEAL
from app.units import hz_to_rpm
from test_drivers_udp import _command, _exchange, _start_emulator, _summary

KEY = bytes(range(32))
"""The key of the test vectors in docs/udp-protocol.md §10 (00 01 02 ... 1f)."""
VECTOR_ACTUATOR = ActuatorFrame(7, 1_000_000, 1, 6, 999_500, 0.25, -0.5, 0.0, 70.0, 1100, 3)
VECTOR_SENSOR = SensorFrame(6, 999_500, 0, 101325.0, 101000.0, 0.035, 0.035, 5e-5, 0.0, 74.0, 310.15, 1100,
                            1023, 6)
VECTOR_SESSION = Session(0x0000_0001, 0x8000_0001)
VECTOR_ACTUATOR_HEX = ("484d0202010024000700000040420f00"  # "HM", version 2, type 2, flags 1, payload 36, seq 7, t_us
                       "0000000006000000")  # t_us (high half), echo_seq 6
"""Opening bytes of the sealed actuator vector (the whole datagram and tag are checked below, and in the docs)."""


def test_vectors_of_the_docs():
    auth = LinkAuth(KEY)
    actuator = auth.seal(encode_actuator(VECTOR_ACTUATOR), VECTOR_SESSION)
    sensor = auth.seal(encode_sensor(VECTOR_SENSOR), VECTOR_SESSION)
    assert len(actuator) == 80 and len(sensor) == 88
    assert actuator.hex().startswith(VECTOR_ACTUATOR_HEX)
    docs = open("docs/udp-protocol.md", encoding="utf-8").read()
    assert actuator.hex() in docs.replace("\n", "").replace(" ", "") and sensor.hex() in docs.replace(
        "\n", "").replace(" ", "")
    assert auth.open(actuator) == (VECTOR_ACTUATOR, VECTOR_SESSION)


def test_a_changed_bit_a_wrong_key_or_an_unauthenticated_frame_is_refused():
    auth = LinkAuth(KEY)
    sealed = auth.seal(encode_actuator(VECTOR_ACTUATOR), VECTOR_SESSION)
    for position in (3, 40, len(sealed) - 20, len(sealed) - 1):
        tampered = bytearray(sealed)
        tampered[position] ^= 0x01
        with pytest.raises(FrameError):
            auth.open(bytes(tampered))
    with pytest.raises(FrameError, match="HMAC tag mismatch"):
        LinkAuth(bytes(32)).open(sealed)
    with pytest.raises(FrameError, match="version 1 is not 2"):
        auth.open(encode_actuator(VECTOR_ACTUATOR) + bytes(24))
    with pytest.raises(ValueError, match="at least 32"):
        LinkAuth(b"short")


def test_no_key_no_link_except_an_explicit_insecure_loopback(tmp_path, capsys):
    with pytest.raises(ValueError, match="needs a key"):
        UdpDriver("127.0.0.1", 5005)
    with pytest.raises(ValueError, match="loopback address only"):
        UdpDriver("10.0.0.2", 5005, insecure_loopback=True)
    with pytest.raises(ValueError, match="needs a key"):
        check_driver_spec("udp://127.0.0.1:5005")
    assert main(["emulator", "--port", "0", "--duration", "0.01"]) == 2
    assert "needs a key" in capsys.readouterr().err
    assert main(["emulator", "--port", "0", "--host", "0.0.0.0", "--insecure-loopback", "--duration", "0.01"]) == 2
    short = tmp_path / "short.key"
    short.write_text("00ff")
    with pytest.raises(ValueError, match="short.key: the key has 2 bytes"):
        load_key(short)
    assert check_driver_spec(f"udp://127.0.0.1:5005?key-file={_key_file(tmp_path)}")


def _key_file(tmp_path) -> str:
    path = tmp_path / "rig.key"
    path.write_text(KEY.hex() + "\n")
    return str(path)


def test_a_foreign_sender_cannot_take_the_link_over(tmp_path):
    """The review's takeover: one foreign frame moved the sensor stream to another socket. Here the foreign socket
    sends version-1 frames, frames under another key, and replays of the engine's own datagrams."""
    proc, port = _start_emulator("--key-file", _key_file(tmp_path), "--design", "sota")
    foreign = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    foreign.bind(("127.0.0.1", 0))
    foreign.setblocking(False)
    wrong = LinkAuth(bytes(32))
    try:
        driver = UdpDriver("127.0.0.1", port, key=KEY)
        driver.open()
        stop = threading.Event()

        def attack():
            seq = 10**6
            while not stop.is_set():
                seq += 1
                takeover = ActuatorFrame(seq, 0, 0, 0, 0, 1.0, 1.0, 0.0, 70.0, 0, 3)
                foreign.sendto(encode_actuator(takeover), ("127.0.0.1", port))
                foreign.sendto(wrong.seal(encode_actuator(takeover), driver._session), ("127.0.0.1", port))
                time.sleep(0.001)

        attacker = threading.Thread(target=attack)
        attacker.start()
        frames = _exchange(driver, 1.0, _command())
        stop.set()
        attacker.join()
        got = [f for f in frames if f is not None]
        assert len(got) >= 100, "the genuine engine lost its link"
        assert got[-1][0][F.S_SPEED] < 70.0  # never the foreign 70 Hz
        with pytest.raises(BlockingIOError):
            foreign.recvfrom(2048)  # not one sensor frame went to the foreign socket
        driver.close()
        summary = _summary(proc)
        assert summary["actuator"]["corrupt"] > 100  # every foreign frame refused
    finally:
        foreign.close()
        if proc.poll() is None:
            proc.kill()


def test_a_foreign_sender_alone_holds_no_rig(tmp_path):
    """The review: with no engine, a foreign sender held the emulated rig at 70 Hz and ~510 mmHg within 3 s."""
    emulator = Emulator("127.0.0.1", 0, SimDriver("sota", 0, IDEAL), key=KEY)
    runner = threading.Thread(target=emulator.run, args=(1.0,))
    foreign = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    runner.start()
    try:
        for seq in range(1500):
            frame = ActuatorFrame(seq, 0, 0, 0, 0, 1.0, 1.0, 0.0, 70.0, 0, 3)
            foreign.sendto(encode_actuator(frame), emulator.address)
            time.sleep(0.0005)
    finally:
        runner.join()
        foreign.close()
        emulator.close()
    assert emulator.session is None and emulator.counts["sent"] == 0
    assert emulator.sim.applied[F.A_SAFE] >= 0.5 and hz_to_rpm(emulator.sim.applied[F.A_SPEED]) < hz_to_rpm(70.0)
    assert emulator.link.corrupt >= 1000 and emulator.link.received == 0


def test_a_bound_target_ignores_other_sessions_and_replays():
    emulator = Emulator("127.0.0.1", 0, SimDriver("sota", 0, IDEAL), key=KEY)
    auth = LinkAuth(KEY)
    engine, other = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    try:
        hello = auth.seal(encode_actuator(ActuatorFrame(0, 0, 1, 0, 0, 0.0, 0.0, 0.0, 0.0, 0, 0)), Session(5, 0))
        engine.sendto(hello, emulator.address)
        time.sleep(0.01)
        assert emulator._receive(0, -3) == 0 and emulator.session.engine == 5
        assert emulator._command[F.A_SAFE] >= 0.5  # a hello never moves the rig
        bound = emulator.session
        command = auth.seal(encode_actuator(ActuatorFrame(1, 0, 0, 0, 0, 0.2, 0.0, 0.0, 70.0, 0, 3)), bound)
        other.sendto(command, emulator.address)  # a genuine frame, replayed from another address
        other.sendto(auth.seal(encode_actuator(ActuatorFrame(2, 0, 0, 0, 0, 0.2, 0.0, 0.0, 70.0, 0, 3)),
                               Session(6, 0)), emulator.address)  # another engine's hello while bound
        time.sleep(0.01)
        assert emulator._receive(1, 0) == 0 and emulator.link.foreign == 2 and emulator.session == bound
        engine.sendto(command, emulator.address)
        time.sleep(0.01)
        assert emulator._receive(2, 0) == 2 and emulator._command[F.A_X_PV_LV] == pytest.approx(0.2)
        emulator._command[:] = 0.0
        engine.sendto(command, emulator.address)  # the same frame again: a replay
        time.sleep(0.01)
        assert emulator._receive(3, 2) == 2 and emulator.link.duplicate == 1
        assert not np.any(emulator._command)
        other.sendto(auth.seal(encode_actuator(ActuatorFrame(0, 0, 1, 0, 0, 0.0, 0.0, 0.0, 0.0, 0, 0)),
                               Session(9, 0)), emulator.address)  # the next engine, after 0.2 s of silence
        time.sleep(0.01)
        assert emulator._receive(402, 2) == 402 and emulator.session.engine == 9
        assert emulator.peer[1] == other.getsockname()[1]
    finally:
        engine.close()
        other.close()
        emulator.close()
