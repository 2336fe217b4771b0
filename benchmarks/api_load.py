"""REST API under load (issue 5): status latency at 100 requests/s idle and during a paced run, the engine's
deadline statistics with and without that load, and exports of a long recording with the server's peak memory.

Starts `hmcl serve` (sim driver) in a child process on a temporary data directory, then:

1. idle: GET /api/v1/system at `--rate` requests/s for `--seconds` s, no run;
2. a paced run of `--seconds` s without load: the engine's deadline statistics (its final report);
3. the same paced run while GET /api/v1/runs/{id} is requested at `--rate` requests/s: latency and the
   engine's statistics side by side;
4. an unpaced run of `--export-s` s of run time, exported in each format (CSV, Parquet, MAT, HDF5);
   for each: wall time, bytes, and the server process's peak resident memory (VmHWM) so far, next to its
   resident memory after the export (VmRSS); the same pair is printed at start and before the exports.

    python3 benchmarks/api_load.py [--seconds 20] [--rate 100] [--export-s 3600]
"""

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
TOKEN = "api-load-benchmark-admin-token-0123456789"
PROTOCOL = """name: {name}
description: partial support, 91 bpm, {seconds} s
rig: atraumatic
controller: {{kind: mimo}}
segments:
  - name: steady
    duration_s: {seconds}
    condition: partial
    hr_bpm: 91
    analysis: {{start_s: 1, end_s: {seconds}}}
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def memory_line(pid: int) -> str:
    """A process's peak resident memory (VmHWM) and its resident memory now (VmRSS), MB."""
    status = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines())
    peak_mb, now_mb = (int(status[key].split()[0]) / 1024 for key in ("VmHWM", "VmRSS"))
    return f"server peak RSS {peak_mb:.0f} MB (now {now_mb:.0f} MB)"


@contextmanager
def serving(data_dir: str, admin_token: str, log_level: str = "warning", **popen):
    """`hmcl serve` (sim driver, 127.0.0.1, a free port) over data_dir with admin_token as HMCL_ADMIN_TOKEN: yields
    (the process, an httpx client of /api/v1 signed in as that admin) once /health answers; terminated on exit."""
    env = {**os.environ, "HMCL_ADMIN_TOKEN": admin_token}
    server = subprocess.Popen([sys.executable, "-m", "app", "serve", "--port", str(port := free_port()), "--data-dir",
                               data_dir, "--protocols-dir", str(ROOT / "protocols"), "--log-level", log_level],
                              env=env, cwd=ROOT, **popen)
    try:
        http = httpx.Client(base_url=f"http://127.0.0.1:{port}/api/v1", timeout=600,
                            headers={"Authorization": f"Bearer {admin_token}"})
        deadline = time.monotonic() + 60
        while True:
            try:
                if http.get("/health").status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline or server.poll() is not None:
                raise RuntimeError("hmcl serve did not start")
            time.sleep(0.2)
        yield server, http
    finally:
        server.terminate()
        server.wait(60)


def hammer(http: httpx.Client, path: str, rate_hz: float, seconds: float, until=None) -> np.ndarray:
    """GET path at rate_hz (fixed schedule, no catch-up bursts) for `seconds` or until until() is true; latencies in ms."""
    latencies, period, start = [], 1.0 / rate_hz, time.perf_counter()
    k = 0
    while time.perf_counter() - start < seconds and not (until and k % 10 == 0 and until()):
        due = start + k * period
        pause = due - time.perf_counter()
        if pause > 0:
            time.sleep(pause)
        t0 = time.perf_counter()
        response = http.get(path)
        latencies.append((time.perf_counter() - t0) * 1e3)
        response.raise_for_status()
        k += 1
    return np.array(latencies)


def latency_line(label: str, latencies: np.ndarray, seconds: float) -> str:
    return (f"{label:<26} n={len(latencies):5d} ({len(latencies) / seconds:5.1f}/s)  p50 {np.percentile(latencies, 50):6.2f} ms"
            f"  p99 {np.percentile(latencies, 99):6.2f} ms  max {latencies.max():7.2f} ms")


def timing_line(label: str, report: dict) -> str:
    timing = report["timing"]
    late, execution = timing["lateness"], timing["execution"]
    return (f"{label:<26} steps {timing['steps']:6d}  missed {timing['missed_deadlines']:4d} "
            f"({timing['missed_fraction'] * 100:.3f} %)  late p99 {late['p99_us']:7.1f} us max {late['max_us']:8.1f} us"
            f"  exec p99 {execution['p99_us']:6.1f} us max {execution['max_us']:7.1f} us  state {report['state']}")


def wait_finished(http: httpx.Client, run_id: str, timeout_s: float) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        run = http.get(f"/runs/{run_id}").json()
        if not run["active"] and run["state"] in ("stopped", "aborted", "faulted"):
            return run
        if time.monotonic() > deadline:
            raise TimeoutError(f"run {run_id} still {run['state']}")
        time.sleep(0.25)


def start(http: httpx.Client, name: str, paced: bool) -> str:
    response = http.post("/runs", json={"protocol": name, "paced": paced})
    response.raise_for_status()
    run_id = response.json()["run_id"]
    while http.get(f"/runs/{run_id}").json()["state"] == "idle":
        time.sleep(0.05)
    return run_id


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="length of each load phase and paced run, s")
    parser.add_argument("--rate", type=float, default=100.0, help="status requests per second")
    parser.add_argument("--export-s", type=float, default=3600.0, help="run time of the recording to export, s")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="hmcl-api-load-") as data_dir, serving(data_dir, TOKEN) as (server, http):
        for name, seconds in (("load-paced", args.seconds), ("load-export", args.export_s)):
            http.post("/protocols", content=PROTOCOL.format(name=name, seconds=f"{seconds:g}"),
                      headers={"Content-Type": "text/yaml"}).raise_for_status()
        print(f"hmcl serve pid {server.pid}, {args.rate:g} requests/s, {args.seconds:g} s phases; at start "
              f"{memory_line(server.pid)}")

        idle = hammer(http, "/system", args.rate, args.seconds)
        print(latency_line("GET /system, idle", idle, args.seconds))

        quiet_id = start(http, "load-paced", paced=True)
        quiet = wait_finished(http, quiet_id, args.seconds * 3 + 60)

        busy_id = start(http, "load-paced", paced=True)
        t0 = time.perf_counter()
        loaded = hammer(http, f"/runs/{busy_id}", args.rate, args.seconds * 2,
                        until=lambda: not http.get(f"/runs/{busy_id}").json()["active"])
        busy_seconds = time.perf_counter() - t0
        busy = wait_finished(http, busy_id, args.seconds * 3 + 60)
        print(latency_line("GET /runs/{id}, paced run", loaded, busy_seconds))
        print(timing_line("engine, no API load", quiet["report"]))
        print(timing_line("engine, API load", busy["report"]))

        t0 = time.perf_counter()
        export_id = start(http, "load-export", paced=False)
        wait_finished(http, export_id, args.export_s * 5 + 120)
        print(f"unpaced run of {args.export_s:g} s recorded in {time.perf_counter() - t0:.1f} s; before the exports "
              f"{memory_line(server.pid)}")
        for fmt in ("csv", "parquet", "mat", "h5"):
            t0, size = time.perf_counter(), 0
            with http.stream("GET", f"/runs/{export_id}/data", params={"format": fmt}) as response:
                response.raise_for_status()
                for chunk in response.iter_bytes():
                    size += len(chunk)
            print(f"export {fmt:<8} {size / 1e6:9.1f} MB in {time.perf_counter() - t0:6.1f} s; "
                  f"{memory_line(server.pid)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
