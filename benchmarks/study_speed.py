"""Study throughput (issue 17): members x simulated seconds per wall second, on this machine's cores and serially.

A patient study (virtual patient + HeartMate 3) of --members random members around hf-partial and a closed-loop
study (partial-91 through the engine's compiled step, --loop-members members) each run twice in the same process
tree: with every core (app.studies.runner, a spawn pool) and with workers=1 (the serial baseline, one member at a
time in this process). Prints both rates and their ratio.

    python3 benchmarks/study_speed.py [--members 400] [--loop-members 60] [--duration-s 20] [--json]
"""

import argparse
import json
import os
import tempfile
import time

from app.studies.runner import run_study
from app.studies.study import parse_study

PATIENT = """name: bench-patient
kind: patient
condition: hf-partial
duration_s: {duration_s}
design: {{kind: random, members: {members}, seed: 1}}
parameters:
  contractility: {{low: 0.8, high: 1.2}}
  systemic_resistance: {{low: 0.8, high: 1.2}}
"""

CLOSED_LOOP = """name: bench-loop
kind: closed-loop
protocol: partial-91
design: {{kind: random, members: {members}, seed: 1}}
parameters:
  pump_speed_rpm: {{low: 4200, high: 4700}}
"""


def rate(text: str, workers: int, simulated_s: float) -> float:
    """Members x simulated seconds per wall second of one run of the study."""
    study, protocol = parse_study(text, "<benchmark>")
    with tempfile.TemporaryDirectory() as out:
        started = time.perf_counter()
        summary = run_study(study, protocol, out, workers=workers)
        wall = time.perf_counter() - started
    assert summary["failed"] == 0, summary
    return summary["completed"] * simulated_s / wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--members", type=int, default=400)
    parser.add_argument("--loop-members", type=int, default=60)
    parser.add_argument("--duration-s", type=float, default=20.0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    cores = os.cpu_count() or 1
    patient = PATIENT.format(duration_s=args.duration_s, members=args.members)
    loop = CLOSED_LOOP.format(members=args.loop_members)
    rate(patient.replace(f"members: {args.members}", "members: 2"), 1, args.duration_s)  # compile / load kernels
    figures = {}
    for kind, text, simulated_s in (("patient", patient, args.duration_s), ("closed_loop", loop, 20.0)):
        pooled, serial = rate(text, cores, simulated_s), rate(text, 1, simulated_s)
        figures[kind] = {"member_s_per_s": pooled, "serial_member_s_per_s": serial, "ratio": pooled / serial}
    if args.json:
        print(json.dumps(figures))
        return
    for kind, f in figures.items():
        print(f"{kind:12s} {f['member_s_per_s']:8.0f} member·s per s on {cores} cores, serial "
              f"{f['serial_member_s_per_s']:8.0f}: {f['ratio']:.2f}x")


if __name__ == "__main__":
    main()
