"""Pre-flight speed: wall time to simulate and evaluate a 60 s protocol (the API's POST /preflight work).

Prints, best of 5 after a warm-up that compiles, the time of `app.api.preflight.evaluate` on `full-60`
and `partial-91` stretched to 60 s, and its ratio to the 0.2 s issue 12 allows. --json prints only
{"seconds_per_60s_protocol": …}, the slower of the two.

    python3 benchmarks/preflight_speed.py [--json]
"""

import argparse
import json
import time
from pathlib import Path

from app.api.preflight import evaluate
from app.engine.protocols.protocol import parse_protocol

PROTOCOLS = Path(__file__).resolve().parents[1] / "protocols"
ALLOWED_S = 0.2


def sixty_seconds(name: str):
    """The shipped protocol with its one 20 s segment stretched to 60 s (analysis window to its end)."""
    text = (PROTOCOLS / f"{name}.yaml").read_text()
    text = text.replace("duration_s: 20", "duration_s: 60").replace("end_s: 20", "end_s: 60")
    return parse_protocol(text, f"{name} (60 s)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print only the headline figure as JSON")
    args = parser.parse_args()
    slowest = 0.0
    for name in ("full-60", "partial-91"):
        protocol = sixty_seconds(name)
        evaluate(protocol, revision=None, sha256="")
        times = []
        for _ in range(5):
            started = time.perf_counter()
            report = evaluate(protocol, revision=None, sha256="")
            times.append(time.perf_counter() - started)
        best = min(times)
        slowest = max(slowest, best)
        if args.json:
            continue
        print(f"{name:12s} 60 s protocol: best {best:.3f} s, median {sorted(times)[2]:.3f} s "
              f"({best / ALLOWED_S:.2f} of the {ALLOWED_S:g} s allowed), verdict {report['verdict']}")


    if args.json:
        print(json.dumps({"seconds_per_60s_protocol": slowest}))


if __name__ == "__main__":
    main()
