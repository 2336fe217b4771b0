"""The UDP driver against `hmcl emulator` subprocesses and a scripted target, loopback only, bounded in time."""

import json
import math
import re
import select
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from app.cli import main
from app.drivers.udp import UdpDriver, now_us
from app.drivers.udp_frames import (FLAG_SAFE_STATE, FLAG_WATCHDOG, INPUT_ESTOP, SENSOR_VALIDITY, ActuatorFrame,
                                    SensorFrame, decode, encode_actuator, encode_sensor)
from app.engine import frames as F
from app.units import P_ATM_PA, abs_pa_to_gauge_mmhg, mm_to_m

DT_S = 0.5e-3
STARTUP_TIMEOUT_S = 120.0
"""Time allowed for an emulator to print its listening line (a cold numba cache compiles first)."""


def _start_emulator(*options):
    """An emulator on 127.0.0.1 with an OS-chosen port that ends by itself after 20 s: (process, port)."""
    proc = subprocess.Popen([sys.executable, "-m", "app", "emulator", "--port", "0", "--insecure-loopback", "--duration", "20", *options],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ready, _, _ = select.select([proc.stdout], [], [], STARTUP_TIMEOUT_S)
    line = proc.stdout.readline() if ready else ""
    match = re.search(r"udp://127\.0\.0\.1:(\d+),", line)
    if match is None:
        proc.kill()
        pytest.fail(f"emulator did not start: {line!r} {proc.communicate()[1]}")
    return proc, int(match.group(1))


@pytest.fixture
def emulator(request):
    """Start an emulator (options: the test's indirect parameter, if any); kill it at the end."""
    proc, port = _start_emulator(*getattr(request, "param", ()))
    yield proc, port
    if proc.poll() is None:
        proc.kill()
    proc.communicate()


def _summary(proc):
    """Stop an emulator with SIGTERM and return its JSON counters."""
    proc.terminate()
    out, _ = proc.communicate(timeout=10)
    return json.loads(out.strip().splitlines()[-1])


def _command(x_pv_lv=0.0):
    command = np.zeros(F.N_ACTUATORS)
    command[F.A_SAFETY_OPEN] = 1.0
    command[F.A_X_PV_LV] = x_pv_lv
    return command


def _exchange(driver, seconds, command):
    """Engine-like loop for `seconds`: read, write, wait for the next 0.5 ms deadline (missed ones are skipped,
    as the engine does). Returns what each read gave: (frame, validity) or None."""
    frames = []
    t0 = time.perf_counter()
    k = 0
    while k < seconds / DT_S:
        sensors, validity = driver.read()
        frames.append(None if sensors is None else (sensors.copy(), validity))
        driver.write(command)
        k = max(k + 1, int((time.perf_counter() - t0) / DT_S) + 1)
        remaining = t0 + k * DT_S - time.perf_counter()
        if remaining > 2e-4:
            time.sleep(remaining - 2e-4)
        while time.perf_counter() < t0 + k * DT_S:
            pass
    return frames


def _flags_seen(driver, command, want, timeout_s=1.0):
    """Read (and write `command` unless None) each period until the newest frame's flags are `want`, at most
    timeout_s (a loaded machine may stall either process); returns the flags last seen."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if driver.read()[0] is not None and driver.stats()["target_flags"] == want:
            break
        if command is not None:
            driver.write(command)
        time.sleep(DT_S)
    return driver.stats()["target_flags"]


def test_frames_flow_both_ways_and_the_target_watchdog_engages(emulator):
    """~1 s of exchange: sensor frames arrive, in sequence and valid, the emulator applies the commands (the LV
    valve open to supply raises the LV pressure), and when the engine goes quiet the target reports its
    watchdog safe state, which the next commands end. Frame counts allow for a loaded machine."""
    proc, port = emulator
    driver = UdpDriver("127.0.0.1", port, insecure_loopback=True)
    driver.open()
    frames = _exchange(driver, 1.0, _command(x_pv_lv=0.05))
    got = [f for f in frames if f is not None]
    assert len(got) >= 100 and all(v == F.ALL_VALID for _, v in got)
    first, last = got[0][0], got[-1][0]
    assert last[F.S_T] - first[F.S_T] == pytest.approx(1.0, abs=0.1)
    assert abs_pa_to_gauge_mmhg(last[F.S_P_LV]) - abs_pa_to_gauge_mmhg(first[F.S_P_LV]) > 2.0
    assert last[F.S_H_LV] == pytest.approx(mm_to_m(35.0), abs=mm_to_m(2.0))
    stats = driver.stats()
    assert stats["sensor"]["corrupt"] == 0 and stats["sensor"]["lost"] <= 0.01 * stats["sensor"]["received"]
    time.sleep(0.01)
    assert _flags_seen(driver, None, FLAG_SAFE_STATE | FLAG_WATCHDOG) == FLAG_SAFE_STATE | FLAG_WATCHDOG
    assert _flags_seen(driver, _command(), 0) == 0
    driver.close()
    summary = _summary(proc)
    assert summary["actuator"]["received"] >= len(got) // 2
    assert summary["actuator"]["corrupt"] == 0 and summary["watchdog_trips"] >= 1


@pytest.mark.parametrize("emulator", [("--loss", "0.05", "--copies", "1", "--seed", "3", "--fault",
                                       "p_lv_Pa:nan@0.3", "--fault", "q_pump_m3_s:dropout@0.3")], indirect=True)
def test_five_percent_loss_is_counted_and_the_link_keeps_going(emulator):
    """5 % of single-copy sensor frames dropped: LinkStats counts about that many lost, frames still arrive at
    the end. The injected faults reach the engine: a NaN p_LV still marked valid, the pump flow marked invalid."""
    proc, port = emulator
    driver = UdpDriver("127.0.0.1", port, insecure_loopback=True)
    driver.open()
    frames = _exchange(driver, 1.0, _command())
    sensor = driver.stats()["sensor"]
    assert 0.03 <= sensor["lost"] / (sensor["received"] + sensor["lost"]) <= 0.075
    assert sum(f is not None for f in frames[-200:]) >= 50
    sensors, validity = next(f for f in reversed(frames) if f is not None)
    assert math.isnan(sensors[F.S_P_LV]) and validity & (1 << F.S_P_LV)
    assert not validity & (1 << F.S_Q_PUMP) and validity & (1 << F.S_P_AO)
    driver.close()
    assert _summary(proc)["dropped"] >= sensor["lost"] - 2


@pytest.mark.parametrize("emulator", [("--loss", "0.05", "--seed", "4")], indirect=True)
def test_redundant_copies_turn_five_percent_datagram_loss_into_a_quarter_percent_frame_loss(emulator):
    """Two copies per sensor frame (the default): a frame is lost only when both copies are, p² = 0.25 %."""
    proc, port = emulator
    driver = UdpDriver("127.0.0.1", port, insecure_loopback=True)
    driver.open()
    _exchange(driver, 1.0, _command())
    sensor = driver.stats()["sensor"]
    driver.close()
    summary = _summary(proc)
    sent_frames = sensor["received"] + sensor["lost"]
    assert summary["dropped"] >= 0.05 * sent_frames  # about 10 % of frames lose one copy or both
    assert sensor["lost"] / sent_frames <= 0.012
    assert sensor["duplicate"] >= 0.8 * sensor["received"]


@pytest.mark.parametrize("emulator", [("--latency-ms", "3", "--jitter-ms", "1")], indirect=True)
def test_latency_and_jitter_delay_and_reorder_the_sensor_frames(emulator):
    """3 ms ± 1 ms added: every frame is read at least 2 ms after it was sampled (both ends use this host's
    monotonic clock), the median about 3 ms later (plus the polling), and a spread wider than a period
    reorders frames."""
    proc, port = emulator
    driver = UdpDriver("127.0.0.1", port, insecure_loopback=True)
    driver.open()
    transit_s = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < 0.5:
        sensors, _ = driver.read()
        if sensors is not None:
            transit_s.append(time.monotonic() - sensors[F.S_T])
        driver.write(_command())
        time.sleep(DT_S / 2)
    assert min(transit_s) >= 2e-3 and 2.5e-3 <= np.median(transit_s) <= 5e-3
    assert driver.stats()["sensor"]["out_of_order"] > 0
    driver.close()


def test_killed_emulator_reads_none_from_then_on(emulator):
    """After the target dies, at most the one frame already in the socket is read; then None every period,
    and writing on (ICMP port unreachable comes back) never raises."""
    proc, port = emulator
    driver = UdpDriver("127.0.0.1", port, insecure_loopback=True)
    driver.open()
    _exchange(driver, 0.2, _command())
    proc.kill()
    proc.wait(timeout=10)
    frames = _exchange(driver, 0.1, _command())
    assert all(f is None for f in frames[1:])
    stats = driver.stats()
    assert stats["icmp_errors"] + stats["send_errors"] > 0
    driver.close()


class ScriptedTarget:
    """A target socket on 127.0.0.1 that answers the driver's first safe-state frame with sensor frame 0."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(5.0)
        self.port = self.sock.getsockname()[1]
        self.hello = None
        self._thread = threading.Thread(target=self._answer)
        self._thread.start()

    def _answer(self):
        data, self.engine = self.sock.recvfrom(2048)
        self.hello = decode(data)
        self.send(self.frame(0))

    def joined(self):
        self._thread.join(timeout=5.0)
        return self

    def frame(self, seq, **values):
        fields = dict(seq=seq, t_us=now_us(), flags=0, p_lv_Pa=P_ATM_PA + 1000.0 + seq,
                      p_ao_Pa=P_ATM_PA + 10000.0, h_lv_m=0.035, h_ao_m=0.035, q_pump_m3_s=5e-5, q_back_m3_s=5e-5,
                      pump_speed_Hz=80.0, blood_temp_K=310.0, x_hv_steps=1100, valid=(1 << len(SENSOR_VALIDITY)) - 1,
                      inputs=0)
        fields.update(values)
        return encode_sensor(SensorFrame(**fields))

    def send(self, data):
        self.sock.sendto(data, self.engine)

    def receive(self):
        return decode(self.sock.recvfrom(2048)[0])


def test_corrupt_stale_and_foreign_datagrams_are_counted_and_ignored():
    target = ScriptedTarget()
    driver = UdpDriver("127.0.0.1", target.port, insecure_loopback=True)
    driver.open()
    target.joined()
    assert isinstance(target.hello, ActuatorFrame) and target.hello.flags & FLAG_SAFE_STATE
    flipped = bytearray(target.frame(1, p_lv_Pa=P_ATM_PA + 5000.0))
    flipped[22] ^= 0x01
    for data in (bytes(flipped), b"garbage", target.frame(2), target.frame(2),
                 encode_actuator(ActuatorFrame(0, 0, 0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0, 0))):
        target.send(data)  # loopback delivers before sendto returns: no wait needed
    assert driver.wait(0.0)
    sensors, validity = driver.read()
    assert sensors[F.S_P_LV] == P_ATM_PA + 1002.0 and validity == F.ALL_VALID
    assert driver.stats()["sensor"] == {"received": 2, "lost": 1, "late": 0, "duplicate": 1, "out_of_order": 0,
                                             "corrupt": 3, "foreign": 0, "resyncs": 0}
    t5_us = now_us()
    target.send(target.frame(5, t_us=t5_us, inputs=INPUT_ESTOP, valid=(1 << len(SENSOR_VALIDITY)) - 1 & ~(1 << 4)))
    target.send(target.frame(4))
    sensors, validity = driver.read()
    assert sensors[F.S_P_LV] == P_ATM_PA + 1005.0 and sensors[F.S_ESTOP] == 1.0
    assert validity == F.ALL_VALID & ~(1 << F.S_Q_PUMP)
    assert driver.read() == (None, 0)
    started = time.monotonic()
    assert not driver.wait(0.02) and time.monotonic() - started >= 0.015
    assert driver.stats()["sensor"]["out_of_order"] == 1
    target.send(target.frame(5))  # a redundant copy of a frame already read does not end the wait
    started = time.monotonic()
    assert not driver.wait(0.02) and time.monotonic() - started >= 0.015
    assert driver.stats()["sensor"]["duplicate"] == 2 and driver.read() == (None, 0)
    command = _command(x_pv_lv=0.25)
    command[F.A_X_HV] = 1193.4
    driver.write(command)
    sent = target.receive()
    while sent.flags & FLAG_SAFE_STATE:  # the hello frames of open()
        sent = target.receive()
    assert (sent.echo_seq, sent.echo_t_us, sent.x_pv_lv, sent.x_hv_steps) == (5, t5_us, 0.25, 1193)
    command[F.A_U_GP] = math.nan
    driver.write(command)
    refused = target.receive()
    assert refused.flags & FLAG_SAFE_STATE and refused.x_pv_lv == 0.0 and refused.x_hv_steps == 1193
    assert driver.stats()["refused_commands"] == 1
    driver.close()
    target.sock.close()


def test_open_times_out_without_a_target():
    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    silent.bind(("127.0.0.1", 0))
    driver = UdpDriver("127.0.0.1", silent.getsockname()[1], open_timeout_s=0.05, insecure_loopback=True)
    with pytest.raises(TimeoutError, match="no sensor frame from udp://127.0.0.1"):
        driver.open()
    silent.close()


@pytest.mark.parametrize("options, message", [
    (["--fault", "p_lv_Pa:melt@1"], "fault kind 'melt' is unknown (allowed: nan, stuck, offset, dropout)"),
    (["--fault", "p_lv_Pa:offset@1"], "needs a value"),
    (["--loss", "1.5"], "loss 1.5 is outside the allowed range 0-1"),
    (["--latency-ms", "-1"], "latency -1 ms is outside the allowed range 0-1000 ms"),
    (["--design", "gear"], "design 'gear' is unknown (allowed: sota, atraumatic)"),
    (["--host", "localhost"], "host 'localhost' is not an IP address literal"),
    (["--seed", "x"], "seed 'x' is not an integer"),
])
def test_bad_emulator_options_exit_2_with_one_line(options, message, capsys):
    assert main(["emulator", "--port", "0", "--insecure-loopback", *options]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("hmcl: error: ") and message in err


class FakeClock:
    """time.monotonic / monotonic_ns / sleep of the emulator module on a clock the test moves: sleeping advances it."""

    def __init__(self):
        self.now = 1000.0

    def monotonic(self):
        return self.now

    def monotonic_ns(self):
        return int(self.now * 1e9)

    def sleep(self, seconds):
        self.now += seconds


class StallingEmulator:
    """An in-process Emulator on a FakeClock whose loop wakes STALL_S late once, at step STALL_STEP; a test socket plays
    the engine: one answer (x_pv_lv = 0.5) per deadline before the stall, `answers_in_stall` datagrams waiting when
    the loop wakes, and one per deadline after it if it answered through the stall (more than one answer)."""

    STALL_STEP, STALL_S, STEPS = 10, 0.010, 40

    def __init__(self, monkeypatch, answers_in_stall):
        from app.drivers import emulator as emulator_module
        from app.drivers.sim import SimDriver
        from app.engine.plant.realism import IDEAL
        from app.engine.plant.rig import I_P_LV

        clock = FakeClock()
        monkeypatch.setattr(emulator_module, "time", clock)
        engine = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        engine.bind(("127.0.0.1", 0))
        self.p_lv_Pa = []
        test, sent = self, [0]

        def answer(target, n):
            for _ in range(n):
                sent[0] += 1
                engine.sendto(encode_actuator(ActuatorFrame(sent[0], 0, 0, 0, 0, 0.5, 0.0, 0.0, 80.0, 1100, 0b11)),
                              target)

        class Stalling(emulator_module.Emulator):
            def _wait(self, deadline):
                super()._wait(deadline)
                step = self.counts["steps"]
                test.p_lv_Pa.append(self.sim.plant[I_P_LV])
                if step == test.STALL_STEP:
                    answer(self.address, answers_in_stall)
                    clock.now += test.STALL_S
                elif step < test.STALL_STEP or answers_in_stall > 1:
                    answer(self.address, 1)

        self.emulator = Stalling("127.0.0.1", 0, SimDriver("sota", 0, IDEAL), insecure_loopback=True)
        self.counts = self.emulator.run(self.STEPS * DT_S)
        self.emulator.close()
        engine.close()

    def rise_mmHg(self, first, last):
        """LV reservoir pressure rise between two deadlines, mmHg."""
        return (self.p_lv_Pa[last] - self.p_lv_Pa[first]) / (P_ATM_PA / 760.0)


MISSED = round(StallingEmulator.STALL_S / DT_S)
"""Deadlines the stalled loop misses (19 or 20 on the float clock)."""


def _rise_over_the_stall_in_periods(stalled):
    """LV pressure rise from the stall to the first deadline after it, in periods of the rise just before it."""
    step = StallingEmulator.STALL_STEP
    per_period = stalled.rise_mmHg(step - 1, step)
    assert per_period > 0.5  # the command inflates the LV reservoir
    return stalled.rise_mmHg(step, step + 1) / per_period


@pytest.mark.parametrize("answers", [0, 1])
def test_emulator_watchdog_counts_the_deadlines_a_stalled_loop_missed(monkeypatch, answers):
    """The engine fell silent at the stall (0), or its last answer came during it (1): the rig runs that command for at
    most 3 periods after the last answer, then is safe, as a hardware watchdog timer would have it."""
    stalled = StallingEmulator(monkeypatch, answers_in_stall=answers)
    assert abs(stalled.counts["missed_cycles"] - MISSED) <= 1 and stalled.counts["watchdog_trips"] == 1
    assert _rise_over_the_stall_in_periods(stalled) < 3.5 + answers


def test_emulator_runs_on_while_the_engine_answered_through_its_stall(monkeypatch):
    """An answer for every missed deadline waited in the socket: the link was alive, no watchdog, the rig followed."""
    stalled = StallingEmulator(monkeypatch, answers_in_stall=MISSED + 1)
    assert stalled.counts["watchdog_trips"] == 0
    assert _rise_over_the_stall_in_periods(stalled) > 10
