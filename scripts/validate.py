"""Regenerate docs/validation.md: hmcl beside the thesis, cell by cell, and every condition beside its targets.

Runs the thesis's experiments in closed-loop simulation on the `thesis-rig` realism (today's fast
path, as `hmcl run PROTOCOL --design D --controller C --realism thesis-rig --fast --json`): SISO at
91 bpm (Table 3.3), MIMO at 91 bpm (Table 3.4) and at 60 / 120 bpm (Table 3.5), both designs, partial
and full support, with the shipped protocols protocols/{partial,full}-{60,91,120}.yaml (analysis over
the last 10 s of 20 s). Prints each cell as it completes and writes the report.

    python3 scripts/validate.py                  # all tables, about 16 runs of 20 s on two processes
    python3 scripts/validate.py --out other.md   # write elsewhere
"""

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.engine.execution.fast import run_fast, run_summary  # noqa: E402
from app.engine.physiology.conditions import evaluate, library  # noqa: E402
from app.engine.protocols.protocol import load_protocol  # noqa: E402
from app.engine.protocols.tracking_targets import TRACKING_TARGETS  # noqa: E402
from app.engine.protocols.thesis_tables import (LEVEL_SPREAD_MM, TABLE_3_3_SISO_91, TABLE_3_4_MIMO_91,  # noqa: E402
                                                TABLE_3_5_MIMO_60_120)

REALISM = "thesis-rig"
DESIGNS = ("sota", "atraumatic")
CONDITIONS = ("partial", "full")
SIGNALS = ("p_lv", "p_ao")
PROCESSES = 2
"""Runs in parallel (the machine has 2 cores)."""
TOLERANCE = {"e_rmse_mmHg": 0.20, "e_max_mmHg": 0.30, "e_star_rmse_mmHg": 0.15}
"""Issue 13: e RMSE within ± 20 %, e max within ± 30 %, e* RMSE within ± 15 % of Table 3.4."""
GROWTH_TOLERANCE = 0.5
"""Issue 13: the e* growth with heart rate within ± 50 % of Table 3.5's (checked on the mean over the cells
and on each LV cell; the AO cells grow by 0.000-0.005 mmHg/bpm, too little for a ratio to mean anything)."""
LEVEL_TOLERANCE = 0.3
"""The level spread within ± 30 % of the thesis's (issue 13: 'the level spread is the thesis's')."""


def load_case(name: str, realism: str = REALISM, learning: bool = True, patient: dict | None = None):
    """protocols/NAME.yaml on the realism profile, mimo-ff's pressure learning on (its default) or off;
    patient: field -> value overrides of every segment's condition (clinical units, patient_params), or None."""
    protocol = load_protocol(ROOT / "protocols" / f"{name}.yaml")
    controller = protocol.controller
    settings = controller.model_copy(update={"pressure_learning": controller.pressure_learning.model_copy(
        update={"enabled": learning})})
    segments = [s.model_copy(update={"condition": s.condition.model_copy(
        update={"overrides": {**s.condition.overrides, **patient}})}) for s in protocol.segments] if patient \
        else protocol.segments
    return protocol.model_copy(update={"realism": protocol.realism.model_copy(update={"profile": realism}),
                                       "controller": settings, "segments": segments})


def run_cell(design: str, controller: str, condition: str, hr_bpm: int, realism: str = REALISM,
             learning: bool = True, patient: dict | None = None, seed: int | None = None) -> dict:
    """Metrics of one cell (the analysis window of protocols/{condition}-{hr}.yaml), JSON keys of `hmcl run`;
    patient: overrides of the condition's fields (load_case); seed: the realism seed (None: the protocol's, 0)."""
    protocol = load_case(f"{condition}-{hr_bpm}", realism, learning, patient)
    summary = run_summary(run_fast(protocol, design, controller, seed, keep_rows=False))
    return summary["segments"][0]["metrics"]


def _job(key):
    return key, run_cell(*key)


def run_all(keys, processes: int = PROCESSES) -> dict:
    """{(design, controller, condition, hr): metrics} for every key, runs in parallel."""
    with ProcessPoolExecutor(processes) as pool:
        results = {}
        for key, metrics in pool.map(_job, keys):
            print(" ".join(map(str, key)), "done", flush=True)
            results[key] = metrics
    return results


def growth_per_bpm(low: dict, high: dict, signal: str, measure: str = "e_star_rmse_mmHg") -> float:
    """(value at 120 bpm − value at 60 bpm) / 60 bpm, mmHg/bpm."""
    return (high[signal][measure] - low[signal][measure]) / 60.0


def _ratio_row(label: str, thesis: float, hmcl: float, tolerance: float | None = None) -> str:
    ratio = hmcl / thesis if thesis else float("nan")
    verdict = "" if tolerance is None else (" ok" if abs(ratio - 1.0) <= tolerance else " **outside**")
    band = "" if tolerance is None else f"± {100 * tolerance:.0f} %"
    return f"| {label} | {thesis:.3f} | {hmcl:.3f} | {ratio:.2f}{verdict} | {band} |"


def table_3_3(results) -> list[str]:
    lines = ["## Table 3.3: SISO, 91 bpm, e", "", "| cell | thesis | hmcl | ratio | band |", "|---|---|---|---|---|"]
    for (design, condition), cells in TABLE_3_3_SISO_91.items():
        got = results[(design, "siso", condition, 91)]
        for signal in SIGNALS:
            for measure, value in cells[signal].items():
                lines.append(_ratio_row(f"{design} {condition} {signal} {measure}", value, got[signal][measure]))
    return lines + [""]


def table_3_4(results) -> list[str]:
    lines = ["## Table 3.4: decoupling MIMO, 91 bpm", "", "| cell | thesis | hmcl | ratio | band |",
             "|---|---|---|---|---|"]
    for (design, condition), cells in TABLE_3_4_MIMO_91.items():
        got = results[(design, "mimo", condition, 91)]
        for signal in SIGNALS:
            for measure, value in cells[signal].items():
                lines.append(_ratio_row(f"{design} {condition} {signal} {measure}", value, got[signal][measure],
                                        TOLERANCE.get(measure)))
        spread = got["h_ao"]["std_mm"]
        lines.append(_ratio_row(f"{design} {condition} h_AO std (mm)", LEVEL_SPREAD_MM[(design, condition)], spread,
                                LEVEL_TOLERANCE))
    return lines + [""]


def table_3_5(results) -> list[str]:
    lines = ["## Table 3.5: decoupling MIMO at 60 and 120 bpm", "", "| cell | thesis | hmcl | ratio | band |",
             "|---|---|---|---|---|"]
    for hr, table in TABLE_3_5_MIMO_60_120.items():
        for (design, condition), cells in table.items():
            got = results[(design, "mimo", condition, hr)]
            for signal in SIGNALS:
                for measure, value in cells[signal].items():
                    lines.append(_ratio_row(f"{hr} bpm {design} {condition} {signal} {measure}", value,
                                            got[signal][measure]))
    lines += ["", "### e* growth with heart rate, (120 bpm − 60 bpm) / 60 bpm, mmHg/bpm", "",
              "| cell | thesis | hmcl | ratio | band |", "|---|---|---|---|---|"]
    for design in DESIGNS:
        for condition in CONDITIONS:
            for signal in SIGNALS:
                thesis = growth_per_bpm(TABLE_3_5_MIMO_60_120[60][(design, condition)],
                                        TABLE_3_5_MIMO_60_120[120][(design, condition)], signal)
                hmcl = growth_per_bpm(results[(design, "mimo", condition, 60)],
                                      results[(design, "mimo", condition, 120)], signal)
                lines.append(_ratio_row(f"{design} {condition} {signal}", thesis, hmcl,
                                        GROWTH_TOLERANCE if signal == "p_lv" else None))
    lines.append(_ratio_row("mean of the eight cells", *mean_growth(results), GROWTH_TOLERANCE))
    return lines + [""]


def mean_growth(results) -> tuple[float, float]:
    """(thesis, hmcl) e* growth with heart rate averaged over both designs, conditions and signals, mmHg/bpm."""
    pairs = [(growth_per_bpm(TABLE_3_5_MIMO_60_120[60][(d, c)], TABLE_3_5_MIMO_60_120[120][(d, c)], s),
              growth_per_bpm(results[(d, "mimo", c, 60)], results[(d, "mimo", c, 120)], s))
             for d in DESIGNS for c in CONDITIONS for s in SIGNALS]
    return sum(t for t, _ in pairs) / len(pairs), sum(h for _, h in pairs) / len(pairs)


def conditions_section() -> list[str]:
    lines = ["## The condition library beside its targets", "",
             "`hmcl simulate --condition NAME` (virtual patient with the HeartMate 3, no rig), the last 10 beats "
             "at the condition's heart rate and pump speed unless the target names another speed.", ""]
    for condition in library():
        lines += [f"### {condition.name}", "", condition.description, "",
                  "| target | at | band | reached | |", "|---|---|---|---|---|"]
        for r in evaluate(condition):
            at = f"{r.target.speed_rpm:g} rpm" if r.target.speed_rpm is not None else "default"
            lines.append(f"| {r.target.quantity} | {at} | {r.target.low:g} to {r.target.high:g} | {r.value:.3g} | "
                         f"{'ok' if r.met else '**missed**'} |")
        lines.append("")
    return lines


TRACKING_CASES = (("partial", 91), ("partial", 120), ("full", 91))
"""Issue 14's steady cases (protocols/{condition}-{hr}.yaml; hr-steps: scripts/tracking_table.py)."""
TRACKING_CONTROLLERS = (("siso", True), ("mimo", True), ("mimo-ff", False), ("mimo-ff", True))
"""(controller, learning) rows of the tracking section: mimo-ff without and with its pressure learning."""


def tracking_key(design: str, controller: str, condition: str, hr_bpm: int, learning: bool) -> tuple:
    """run_cell's arguments for a tracking row (with learning, the thesis tables' own cell key)."""
    return (design, controller, condition, hr_bpm) + (() if learning else (REALISM, False))


def tracking_section(results) -> list[str]:
    """Issue 14: the absolute error e = w − y of every controller beside the issue's targets (seed 0)."""
    lines = ["## Tracking the patient itself (issue 14)", "",
             "Absolute error e = w − y on the thesis-rig, seed 0, a row per controller (`mimo-ff` without and with "
             "its pressure learning, control/pressure_learning.py). Targets: app/engine/protocols/"
             "tracking_targets.py ('met': LV, AO and max all within); every case on seeds 0-4 and the hr-steps "
             "windows: `python3 scripts/tracking_table.py`. The e* columns are against G_c w, the reference "
             "behaviour of `mimo` (section 2.4.2); `mimo-ff`'s feedforward makes y = w its own reference behaviour, "
             "so its e* in that sense is its e.", "",
             "| case | design | controller | LV e RMSE | AO e RMSE | LV e max | LV e* RMSE | AO e* RMSE | target LV / AO / "
             "max | |", "|---|---|---|---|---|---|---|---|---|---|"]
    for condition, hr in TRACKING_CASES:
        target = TRACKING_TARGETS[f"{condition}-{hr}"]
        for design in DESIGNS:
            for controller, learning in TRACKING_CONTROLLERS:
                m = results[tracking_key(design, controller, condition, hr, learning)]
                lv, ao = m["p_lv"], m["p_ao"]
                met = (lv["e_rmse_mmHg"] <= target.lv_e_rmse_mmHg and ao["e_rmse_mmHg"] <= target.ao_e_rmse_mmHg
                       and lv["e_max_mmHg"] <= target.lv_e_max_mmHg)
                name = controller if controller != "mimo-ff" else f"mimo-ff, learning {'on' if learning else 'off'}"
                lines.append(f"| {condition}-{hr} | {design} | {name} | {lv['e_rmse_mmHg']:.3f} | "
                             f"{ao['e_rmse_mmHg']:.3f} | {lv['e_max_mmHg']:.2f} | {lv['e_star_rmse_mmHg']:.3f} | "
                             f"{ao['e_star_rmse_mmHg']:.3f} | {target.lv_e_rmse_mmHg} / {target.ao_e_rmse_mmHg} / "
                             f"{target.lv_e_max_mmHg} | {'met' if met else ''} |")
    return lines + [""]


def report(results) -> str:
    head = ["# Validation: hmcl beside the thesis", "",
            "Generated by `python3 scripts/validate.py` (do not edit by hand). Closed-loop simulation on the "
            f"`{REALISM}` realism (app/engine/plant/realism.py), seed 0 of each protocol, analysis over the last "
            "10 s of 20 s of protocols/{partial,full}-{60,91,120}.yaml. Ratio = hmcl / thesis; the bands are "
            "issue 13's. Thesis values: section 3.2 (app/engine/protocols/thesis_tables.py).", ""]
    return "\n".join(head + table_3_3(results) + table_3_4(results) + table_3_5(results) + tracking_section(results)
                     + conditions_section())


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "docs" / "validation.md"), help="report file")
    args = parser.parse_args()
    keys = [(d, "siso", c, 91) for d in DESIGNS for c in CONDITIONS]
    keys += [(d, "mimo", c, hr) for hr in (91, 60, 120) for d in DESIGNS for c in CONDITIONS]
    keys += [tracking_key(d, k, c, hr, learning) for c, hr in TRACKING_CASES for d in DESIGNS
             for k, learning in TRACKING_CONTROLLERS]
    text = report(run_all(list(dict.fromkeys(keys))))
    Path(args.out).write_text(text + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
