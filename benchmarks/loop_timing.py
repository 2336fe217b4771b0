"""Deadline statistics of the paced engine, idle and next to a busy API, in-thread and in its own process.

For each placement of the engine — a thread of this process, or its own process (app/runtime) — it
runs a paced protocol (partial support, 91 bpm, sim driver) once idle and once while a thread of this
process does steady CPU and JSON work like a busy API, and prints missed deadlines, lateness
(p99, p99.9, max) and execution time side by side. Then it runs `--soak` seconds of simulated time
unpaced in the engine process and prints its resident memory at the start and the end, and the
recording's size per minute.

    python3 benchmarks/loop_timing.py [--seconds 60] [--soak 600]
"""

import argparse
import json
import tempfile
import threading
from pathlib import Path

from app.drivers.sim import SimDriver
from app.engine.limits import ENGINE_STEP_S
from app.engine.execution.loop import Command, Engine
from app.engine.execution.step import telemetry_signals
from app.engine.execution.program import ProtocolProgram
from app.engine.protocols.protocol import parse_protocol
from app.engine.execution.safety import SafetySupervisor
from app.engine.execution.telemetry import TelemetryBuffer
from app.engine.execution.timing import OverrunPolicy
from app.runtime.manager import RunManager

PROTOCOL_TEMPLATE = """
name: timing-{seconds:g}s
description: partial support at 91 bpm for the loop timing benchmark
rig: atraumatic
controller: {{kind: mimo}}
realism: {{profile: default, seed: 0}}
segments:
  - name: steady
    duration_s: {seconds:g}
    condition: partial
    hr_bpm: 91
"""
TOLERANT = OverrunPolicy(max_missed_cycles=10**9)
"""The benchmark measures misses; it must not fault on them."""


def busy_api(stop: threading.Event) -> None:
    """What a busy API thread does: build, serialise and parse JSON documents, and compute."""
    document = {"runs": [{"id": i, "state": "running", "metrics": {"e_rmse_mmHg": i * 0.1, "values": list(range(50))}}
                         for i in range(40)]}
    while not stop.is_set():
        json.loads(json.dumps(document))
        sum(i * i for i in range(3000))


def run_in_thread(text: str) -> dict:
    """The engine as a thread of this process; returns its timing summary."""
    protocol = parse_protocol(text, "<benchmark>")
    program = ProtocolProgram(protocol)
    driver = SimDriver(program.design, program.seed, program.realism)
    driver.plant[:] = program.initial_plant_state()
    telemetry = TelemetryBuffer(telemetry_signals(program.signals), int(10 / ENGINE_STEP_S))
    engine = Engine(driver, program, SafetySupervisor(), telemetry, ENGINE_STEP_S, TOLERANT)
    result = {}
    thread = threading.Thread(target=lambda: result.update(engine.run(paced=True).timing))
    thread.start()
    thread.join(program.duration_s)  # wall time: a starved thread executes fewer steps than the protocol has
    engine.submit(Command("stop", "benchmark"))
    thread.join()
    telemetry.close()
    return result


def run_in_process(manager: RunManager, text: str, paced: bool = True) -> tuple[str, dict]:
    """The engine in its own process through the run manager; returns (run id, its report)."""
    run_id = manager.start(text, source="<benchmark>", paced=paced)
    manager.wait(run_id)
    return run_id, manager.reader(run_id).status()["report"]


def with_load(loaded: bool, work):
    """Run work() with or without the busy API thread beside it."""
    stop = threading.Event()
    load = threading.Thread(target=busy_api, args=(stop,), daemon=True)
    if loaded:
        load.start()
    try:
        return work()
    finally:
        stop.set()
        if loaded:
            load.join()


def print_row(name: str, timing: dict) -> None:
    late, execution = timing["lateness"], timing["execution"]
    print(f"{name:34s} {timing['missed_fraction'] * 100:8.3f} % {timing['missed_cycles']:8d} "
          f"{late['p99_us']:9.1f} {late['p99_9_us']:9.1f} {late['max_us']:10.1f}   "
          f"{execution['mean_us']:7.1f} {execution['p99_us']:8.1f}")


def rss_mb(pid: int) -> float:
    """Resident memory of a process, MB (Linux /proc)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def soak(manager: RunManager, seconds: float) -> None:
    """Unpaced soak in the engine process: resident memory at start and end, recording size per minute."""
    run_id = manager.start(PROTOCOL_TEMPLATE.format(seconds=seconds), source="<soak>", paced=False)
    reader = manager.reader(run_id)
    samples = []
    while not reader.wait(1.0):
        t_s = reader.status()["t_s"]
        if reader.active and t_s > 0.0:
            samples.append((t_s, rss_mb(reader.engine_pid)))
    size_mb = sum(f.stat().st_size for f in manager.recording_dir(run_id).iterdir()) / 1e6
    samples = [(t, rss) for t, rss in samples if rss == rss]  # NaN once the process has ended
    first, last = samples[0], samples[-1]
    print(f"soak: {seconds:g} s simulated unpaced, {reader.status()['state']}")
    print(f"  engine process RSS at t = {first[0]:.0f} s: {first[1]:.1f} MB; at t = {last[0]:.0f} s: {last[1]:.1f} MB "
          f"(growth {last[1] - first[1]:+.1f} MB)")
    print(f"  recording: {size_mb:.1f} MB for {seconds / 60:.1f} min = {size_mb / (seconds / 60):.1f} MB per minute")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="paced run length, s (default 60)")
    parser.add_argument("--soak", type=float, default=600.0, help="unpaced soak length, simulated s (default 600)")
    args = parser.parse_args()
    text = PROTOCOL_TEMPLATE.format(seconds=args.seconds)
    print(f"paced {args.seconds:g} s at dt = {ENGINE_STEP_S * 1e3:g} ms; lateness and execution in µs")
    print(f"{'placement':34s} {'missed':>10s} {'cycles':>8s} {'late p99':>9s} {'p99.9':>9s} {'max':>10s}   "
          f"{'exec':>7s} {'p99':>8s}")
    with tempfile.TemporaryDirectory() as data_dir:
        manager = RunManager(data_dir, policy=TOLERANT)
        for loaded in (False, True):
            label = "loaded" if loaded else "idle"
            print_row(f"engine thread, {label}", with_load(loaded, lambda: run_in_thread(text)))
            print_row(f"engine process, {label}", with_load(loaded, lambda: run_in_process(manager, text)[1]["timing"]))
        soak(manager, args.soak)
        manager.close()


if __name__ == "__main__":
    main()
