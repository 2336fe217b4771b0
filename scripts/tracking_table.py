"""Issue 14's table: `mimo-ff` (and `mimo` for e*) on the `thesis-rig` realism, every case × design × seed, checked.

Runs what `hmcl run protocols/CASE.yaml --design D --controller C --realism thesis-rig --seed S --fast --json`
runs (execution/fast.run_fast) for the cases of protocols/tracking_targets.TRACKING_TARGETS, seeds 0-4, both
designs, and prints per window: LV e RMSE, AO e RMSE, LV e max, mimo-ff's e* (its e: tracking_targets) and mimo's e*, the
worst valve and the gear pump's saturated fraction, the level's mean and the pinch-valve std; and whether issue 14's bounds hold.

    python3 scripts/tracking_table.py                    # all cases, two processes (about 1 min)
    python3 scripts/tracking_table.py --cases partial-91 --seeds 0 1
"""

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.engine.execution.fast import run_fast, run_summary  # noqa: E402
from app.engine.plant.rig_params import RigParams  # noqa: E402
from app.engine.protocols.protocol import load_protocol  # noqa: E402
from app.engine.protocols.tracking_targets import (E_STAR_SLACK, LEVEL_BANDS_MM, MAX_PINCH_STD_STEPS,  # noqa: E402
                                                   MAX_SATURATED_FRACTION, SEEDS, TRACKING_TARGETS,
                                                   VALVES)
from app.units import m_to_mm  # noqa: E402

REALISM = "thesis-rig"
LEVEL_TARGET_MM = m_to_mm(RigParams().level_target_m)
"""AO level target h_dmd, mm (Table 2.4)."""
DESIGNS = ("sota", "atraumatic")


def run_windows(case: str, design: str, controller: str, seed: int, realism: str = REALISM) -> list[dict]:
    """The analysis windows ({name, metrics} in the `hmcl run --json` schema) of one run."""
    protocol = load_protocol(ROOT / "protocols" / f"{case}.yaml")
    protocol = protocol.model_copy(update={"realism": protocol.realism.model_copy(update={"profile": realism})})
    summary = run_summary(run_fast(protocol, design, controller, seed, keep_rows=False))
    if summary["state"] != "stopped":
        raise RuntimeError(f"{case} {design} {controller} seed {seed}: {summary['state']} ({summary['fault_cause']})")
    return summary["segments"]


def valve_saturation(metrics: dict) -> float:
    """The largest saturated fraction of a window's valves (tracking_targets.VALVES), −."""
    return max(f for name, f in metrics["saturated_fraction"].items() if name in VALVES)


def window_failures(case: str, design: str, metrics: dict, mimo_metrics: dict | None) -> list[str]:
    """Which of issue 14's bounds one window of mimo-ff misses (empty: all met)."""
    target = TRACKING_TARGETS[case]
    lv, ao = metrics["p_lv"], metrics["p_ao"]
    failures = []
    if lv["e_rmse_mmHg"] > target.lv_e_rmse_mmHg:
        failures.append(f"LV e RMSE {lv['e_rmse_mmHg']:.3f} > {target.lv_e_rmse_mmHg}")
    if ao["e_rmse_mmHg"] > target.ao_e_rmse_mmHg:
        failures.append(f"AO e RMSE {ao['e_rmse_mmHg']:.3f} > {target.ao_e_rmse_mmHg}")
    if target.lv_e_max_mmHg is not None and lv["e_max_mmHg"] > target.lv_e_max_mmHg:
        failures.append(f"LV e max {lv['e_max_mmHg']:.3f} > {target.lv_e_max_mmHg}")
    worst_sat = valve_saturation(metrics)
    if worst_sat > MAX_SATURATED_FRACTION:
        failures.append(f"valve saturated {worst_sat:.4f} > {MAX_SATURATED_FRACTION}")
    level_mm = metrics["h_ao"]["mean_mm"]
    if abs(level_mm - LEVEL_TARGET_MM) > LEVEL_BANDS_MM[design]:
        failures.append(f"level mean {level_mm:.2f} mm outside {LEVEL_TARGET_MM} ± {LEVEL_BANDS_MM[design]}")
    if design == "atraumatic" and metrics["x_hv"]["std_steps"] > MAX_PINCH_STD_STEPS:
        failures.append(f"pinch std {metrics['x_hv']['std_steps']:.2f} > {MAX_PINCH_STD_STEPS}")
    if mimo_metrics is not None:
        for signal in ("p_lv", "p_ao"):
            ours, theirs = metrics[signal]["e_rmse_mmHg"], mimo_metrics[signal]["e_star_rmse_mmHg"]
            if ours > E_STAR_SLACK * theirs:
                failures.append(f"{signal} e* {ours:.3f} > mimo's {theirs:.3f}")
    return failures


def _job(key):
    return key, run_windows(*key)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", default=list(TRACKING_TARGETS), choices=list(TRACKING_TARGETS))
    parser.add_argument("--seeds", nargs="+", type=int, default=list(SEEDS))
    parser.add_argument("--designs", nargs="+", default=list(DESIGNS), choices=list(DESIGNS))
    parser.add_argument("--controller", default="mimo-ff")
    parser.add_argument("--processes", type=int, default=2)
    args = parser.parse_args()
    keys = [(c, d, k, s) for c in args.cases for d in args.designs for k in (args.controller, "mimo")
            for s in args.seeds]
    with ProcessPoolExecutor(args.processes) as pool:
        results = dict(pool.map(_job, keys))
    print("| case | window | design | seed | LV e RMSE | AO e RMSE | LV e max | LV e*=e (mimo e*) | AO e*=e (mimo e*) "
          "| valve sat | gear pump sat | level mean | pinch std | verdict |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    all_ok = True
    for case in args.cases:
        for design in args.designs:
            for seed in args.seeds:
                ours = results[(case, design, args.controller, seed)]
                base = results[(case, design, "mimo", seed)]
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
