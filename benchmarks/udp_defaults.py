"""The README's emulator and UDP run commands, as written, N times: how many runs complete (issue 15, item 12).

    python benchmarks/udp_defaults.py [--runs 10] [--protocol protocols/partial-91.yaml]

Each round starts `hmcl emulator --port 0 --key-file KEY --design <the protocol's rig>` (its defaults:
real-time scheduling where the OS allows it), then `hmcl run PROTOCOL --driver
udp://127.0.0.1:PORT?key-file=KEY --json --data-dir TMP`, and reads the final state and the timing
health. Prints one line per round and the count of completed (stopped) runs; loopback only.
"""

import argparse
import json
import re
import secrets
import select
import subprocess
import sys
import tempfile
from pathlib import Path

import yaml


def one_round(protocol: str, rig: str, key_file: Path, data_dir: Path) -> dict:
    emulator = subprocess.Popen([sys.executable, "-m", "app", "emulator", "--port", "0", "--key-file", str(key_file),
                                 "--design", rig], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        ready, _, _ = select.select([emulator.stdout], [], [], 120)
        line = emulator.stdout.readline() if ready else ""
        match = re.search(r"udp://127\.0\.0\.1:(\d+),.*scheduling (.*)$", line)
        if match is None:
            return {"state": "emulator did not start", "line": line}
        run = subprocess.run([sys.executable, "-m", "app", "run", protocol, "--driver",
                              f"udp://127.0.0.1:{match.group(1)}?key-file={key_file}", "--json",
                              "--data-dir", str(data_dir)], capture_output=True, text=True, timeout=600)
        out = json.loads(run.stdout) if run.stdout.strip() else {"state": f"no output: {run.stderr[-300:]}"}
        return {"state": out["state"], "exit": run.returncode, "fault_cause": out.get("fault_cause"),
                "emulator_scheduling": match.group(2), "timing": out.get("timing")}
    finally:
        emulator.terminate()
        emulator.communicate(timeout=10)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--protocol", default="protocols/partial-91.yaml")
    args = parser.parse_args()
    rig = yaml.safe_load(Path(args.protocol).read_text())["rig"]
    completed = 0
    with tempfile.TemporaryDirectory() as tmp:
        key_file = Path(tmp) / "rig.key"
        key_file.write_text(secrets.token_hex(32))
        key_file.chmod(0o600)
        for index in range(args.runs):
            result = one_round(args.protocol, rig, key_file, Path(tmp) / f"data-{index}")  # independent rounds
            completed += result["state"] == "stopped"
            timing = result.get("timing") or {}
            print(f"run {index + 1}: {result['state']} (exit {result.get('exit')}), emulator "
                  f"{result.get('emulator_scheduling')}, missed {timing.get('missed_deadlines')}, "
                  f"cause {result.get('fault_cause')}", flush=True)
    print(f"completed {completed} of {args.runs}")


if __name__ == "__main__":
    main()
