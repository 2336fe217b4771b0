"""Study throughput (issue 17): members x simulated seconds per wall second, on this machine's cores and serially.

A patient study (virtual patient + HeartMate 3) of --members random members around hf-partial and a closed-loop
study (partial-91 through the engine's compiled step, --loop-members members) each run twice in the same process
tree: with every core (app.studies.runner, a spawn pool) and with workers=1 (the serial baseline, one member at a
time in this process). Prints both rates and their ratio. --dask also runs the patient study on a Dask LocalCluster
of one worker process per core on loopback (the path of `hmcl study --scheduler`, its cost against the local pool).

    python3 benchmarks/study_speed.py [--members 400] [--loop-members 60] [--duration-s 20] [--dask] [--json]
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


def rate(text: str, workers: int, simulated_s: float, scheduler: str | None = None) -> float:
    """Members x simulated seconds per wall second of one run of the study."""
    study, protocol = parse_study(text, "<benchmark>")
    with tempfile.TemporaryDirectory() as out:
        started = time.perf_counter()
        summary = run_study(study, protocol, out, workers=workers, scheduler=scheduler)
        wall = time.perf_counter() - started
    assert summary["failed"] == 0, summary
    return summary["completed"] * simulated_s / wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--members", type=int, default=400)
    parser.add_argument("--loop-members", type=int, default=60)
    parser.add_argument("--duration-s", type=float, default=20.0)
    parser.add_argument("--dask", action="store_true", help="also on a Dask LocalCluster (needs hmcl[dask])")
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
    if args.dask:
        from distributed import LocalCluster

        with LocalCluster(n_workers=cores, threads_per_worker=1, processes=True, host="127.0.0.1",
                          dashboard_address=None, silence_logs=40) as cluster:
            rate(patient.replace(f"members: {args.members}", "members: 8"), cores, args.duration_s,
                 cluster.scheduler_address)  # the workers import and load the kernels
            dask = rate(patient, cores, args.duration_s, cluster.scheduler_address)
        figures["patient"].update(dask_member_s_per_s=dask, dask_ratio=dask / figures["patient"]["member_s_per_s"])
    if args.json:
        print(json.dumps(figures))
        return
    for kind, f in figures.items():
        print(f"{kind:12s} {f['member_s_per_s']:8.0f} member·s per s on {cores} cores, serial "
              f"{f['serial_member_s_per_s']:8.0f}: {f['ratio']:.2f}x"
              + (f"; on a Dask LocalCluster {f['dask_member_s_per_s']:8.0f} ({f['dask_ratio']:.2f}x the local pool)"
                 if "dask_member_s_per_s" in f else ""))


if __name__ == "__main__":
    main()
