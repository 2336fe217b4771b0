"""Issue 14's table: `mimo-ff` (and `mimo` for e*) on the `thesis-rig` realism, every case × design × seed, checked.

Runs what `hmcl run protocols/CASE.yaml --design D --controller C --realism thesis-rig --seed S --fast --json`
runs (execution/fast.run_fast) for the cases of protocols/tracking_targets.TRACKING_TARGETS, seeds 0-4, both
designs, and prints per window: LV e RMSE, AO e RMSE, LV e max, mimo-ff's e* (its e: tracking_targets) and mimo's e*, the
worst valve and the gear pump's saturated fraction, the level's mean and the pinch-valve std; and whether issue 14's bounds hold.

    python3 scripts/tracking_table.py                    # all cases, two processes (about 1 min)
    python3 scripts/tracking_table.py --cases partial-91 --seeds 0 1
    python3 scripts/tracking_table.py --learning off     # mimo-ff without its learning (what the learning buys)
"""

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.engine.execution.fast import run_fast, run_summary  # noqa: E402
from app.engine.protocols.tracking_targets import SEEDS, TRACKING_TARGETS, valve_saturation, window_failures  # noqa: E402,E501

from validate import DESIGNS, REALISM, load_case  # noqa: E402


def run_windows(case: str, design: str, controller: str, seed: int, learning: bool = True) -> list[dict]:
    """The analysis windows ({name, metrics} in the `hmcl run --json` schema) of one run on the thesis-rig;
    learning: mimo-ff's pressure learning on (the protocol's default) or off."""
    summary = run_summary(run_fast(load_case(case, REALISM, learning), design, controller, seed, keep_rows=False))
    if summary["state"] != "stopped":
        raise RuntimeError(f"{case} {design} {controller} seed {seed}: {summary['state']} ({summary['fault_cause']})")
    return summary["segments"]


def _job(key):
    return key, run_windows(*key)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", default=list(TRACKING_TARGETS), choices=list(TRACKING_TARGETS))
    parser.add_argument("--seeds", nargs="+", type=int, default=list(SEEDS))
    parser.add_argument("--designs", nargs="+", default=list(DESIGNS), choices=list(DESIGNS))
    parser.add_argument("--controller", default="mimo-ff")
    parser.add_argument("--learning", choices=("on", "off"), default="on", help="mimo-ff's pressure learning")
    parser.add_argument("--processes", type=int, default=2)
    args = parser.parse_args()
    keys = [(c, d, k, s, args.learning == "on") for c in args.cases for d in args.designs
            for k in (args.controller, "mimo") for s in args.seeds]
    with ProcessPoolExecutor(args.processes) as pool:
        results = dict(pool.map(_job, keys))
    print("| case | window | design | seed | LV e RMSE | AO e RMSE | LV e max | LV e*=e (mimo e*) | AO e*=e (mimo e*) "
          "| valve sat | gear pump sat | level mean | pinch std | verdict |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    all_ok = True
    for case in args.cases:
        for design in args.designs:
            for seed in args.seeds:
                ours = results[(case, design, args.controller, seed, args.learning == "on")]
                base = results[(case, design, "mimo", seed, args.learning == "on")]
                for window, mimo_window in zip(ours, base):
                    m = window["metrics"]
                    failures = window_failures(case, design, m, mimo_window["metrics"])
                    all_ok &= not failures
                    gear = m["saturated_fraction"].get("gear_pump")
                    gear = "-" if gear is None else f"{gear:.3f}"
                    pinch = f"{m['x_hv']['std_steps']:.2f}" if "x_hv" in m else "-"
                    print(f"| {case} | {window['name']} | {design} | {seed} | {m['p_lv']['e_rmse_mmHg']:.3f} "
                          f"| {m['p_ao']['e_rmse_mmHg']:.3f} | {m['p_lv']['e_max_mmHg']:.2f} "
                          f"| {m['p_lv']['e_rmse_mmHg']:.3f} ({mimo_window['metrics']['p_lv']['e_star_rmse_mmHg']:.3f}) "
                          f"| {m['p_ao']['e_rmse_mmHg']:.3f} ({mimo_window['metrics']['p_ao']['e_star_rmse_mmHg']:.3f}) "
                          f"| {valve_saturation(m):.4f} | {gear} | {m['h_ao']['mean_mm']:.2f} | {pinch} "
                          f"| {'ok' if not failures else '; '.join(failures)} |", flush=True)
    print("all targets met" if all_ok else "targets missed")
    return 0 if all_ok else 1


if __name__ == "__main__":
    sys.exit(main())
