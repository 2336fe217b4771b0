"""Re-fit the thesis conditions hf-partial / hf-full and write the fitted values into their data files.

Least squares at 91 bpm with the HeartMate 3 at the conditions' speeds (4450 / 5450 rpm) towards
the conditions' own targets (the `targets` of the YAML files at the default operating point: thesis
2.2.1 means, section 3.2.2 measured extremes, the diastolic backflow, a failing heart's relaxation).
Each residual is OUTSIDE_WEIGHT times the distance outside the band plus CENTRE_WEIGHT times the distance from its middle,
both per half band, so bands that squeeze one another (full support: mean AoP 84 ± 3 but the measured
AO maximum 78.2 ± 4) are met together where they can be. Both conditions share every fitted value
(thesis 2.2.1 changes only the ESPVR peak pressure and the speed). The fit runs on the open circulation
(fixed P_pv and P_RA, fast to settle); the closed circulation then gets the same steady state: the
right-heart gain carries the fitted output at P_RA = 10 mmHg, the venous volumes are C × pressure, and
the initial LV / LA / arterial state is the fitted steady state at a beat start. The YAML comments and
every unfitted value stay; fitted lines are rewritten. The residuals jump where a valve event moves by a
step, so the search is derivative-free: differential evolution over the bounds, then a Powell polish,
in bound-normalised coordinates, bounded to about (GENERATIONS + 1) × POPULATION × 9 + POLISH_EVALUATIONS
evaluations (a few minutes on one core).

    python3 scripts/fit_patient.py            # fit, write, print the result
    python3 scripts/fit_patient.py --check    # no fit: rewrite the files' fit-result blocks and print them
"""

import argparse
import re
import sys
from pathlib import Path

import numpy as np
from scipy.optimize import differential_evolution, minimize

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.engine.physiology.conditions import evaluate  # noqa: E402
from app.engine.physiology.heart_sim import simulate, summarize, summary_clinical  # noqa: E402
from app.engine.physiology.patient_params import load_patient_file  # noqa: E402
from app.units import m3_to_ml, m3s_to_lmin, pa_to_mmhg  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "app/engine/physiology/data/patients"
CONDITIONS = ("hf-partial", "hf-full")
FITTED = {  # field: search bounds, each a physiological range with its source
    "r_s_mmHg_s_per_mL": (0.5, 2.0),      # SVR 670-2670 dyn.s/cm5, heart failure (Cotter 2003 [M])
    "c_a_mL_per_mmHg": (0.5, 4.0),        # total arterial compliance 0.5-2.5 mL/mmHg in HF (Segers 2002 [M])
    "p_pv_mmHg": (8.0, 25.0),             # pulmonary venous pressure: PCWP range of HF patients
    "v_pk_mL": (150.0, 500.0),
    "t_max_ref_s": (0.15, 0.40),          # time to peak elastance 0.15-0.35 s (Suga 1973 [M])
    "relaxation_exponent": (4.0, 40.0),   # Stergiopulos 1996: 21.9 in the normal heart
    "edpvr_k_per_mL": (0.003, 0.05),      # EDPVR stiffness (PATIENT.md §2: 0.01284)
    "edpvr_a_mmHg": (0.1, 2.0),           # EDPVR scale (PATIENT.md §2: 0.35)
    "r_c_mmHg_s_per_mL": (0.0, 0.15),     # characteristic resistance; 0 = Frank's two-element windkessel
}
FIXED = {  # field: value and its source, written to the files (not fitted: free, the fit drives them to 0)
    "r_pv_mmHg_s_per_mL": (0.0056, "Ursino 1998: pulmonary veins 0.0056 mmHg.s/mL"),
    "v_s0_mL": (20.0, "PATIENT.md §2"),
}
CENTRE_WEIGHT = 0.1
"""Pull towards the middle of a band relative to the penalty outside it (inside a band only this acts)."""
OUTSIDE_WEIGHT = 20.0
"""Penalty per half band outside a band."""
MARGIN = 0.05
"""The fit aims inside each band by this fraction of its half width (the closed circulation and another
heart rate's settling move the values by a few hundredths)."""
POPULATION, GENERATIONS, SEED = 8, 25, 13
"""Differential evolution (global, derivative-free): population per parameter, generations, seed."""
POLISH_EVALUATIONS = 600
"""Powell polish of the best point, evaluations."""
FIT_DURATION_S = 20.0
"""Simulated time per evaluation, s (the open circulation settles within about 10 s)."""
FIT_QUANTITIES = ("mean_p_ao_mmHg", "mean_p_la_mmHg", "cardiac_output_L_min", "mean_q_pump_L_min",
                  "p_lv_max_mmHg", "p_lv_min_mmHg", "p_ao_max_mmHg", "p_ao_min_mmHg", "min_q_pump_L_min",
                  "dp_lv_min_mmHg_s", "mean_q_aortic_valve_L_min", "lag_lv_rmse_mmHg", "lag_lv_max_mmHg",
                  "lag_ao_rmse_mmHg", "lag_ao_max_mmHg")
FLOW_WEIGHT = 0.1
"""Weight of the pump-flow and cardiac-output residuals: the pressures come first (issue 13 item 1; the Boës
HeartMate 3 fit delivers more flow than the thesis's pump at the thesis's pressures, notes/models.md §3.5)."""
FLOWS = ("mean_q_pump_L_min", "cardiac_output_L_min")
AORTIC_VALVE_FLOW_L_MIN = {"hf-partial": (1.0, 4.0), "hf-full": (0.0, 0.05)}
"""Band on the mean aortic-valve flow that stands for 'opens every beat' / 'stays closed' in the fit."""


def open_set(name, values=None):
    """The condition file's set on the open circulation, with fitted values replaced."""
    base = load_patient_file(DATA / f"{name}.yaml")
    data = base.model_dump()
    data["parameters"]["circulation"] = "open"
    for field, (value, _) in FIXED.items():
        data["parameters"][field] = value
    for field, value in (values or {}).items():
        data["parameters"][field] = float(value)
    return type(base).model_validate(data)


def bands(name):
    """quantity -> (low, high) of the condition's default-point targets used by the fit."""
    condition = load_patient_file(DATA / f"{name}.yaml")
    out = {t.quantity: (t.low, t.high) for t in condition.targets
           if t.speed_rpm is None and t.hr_bpm is None and t.quantity in FIT_QUANTITIES}
    out["mean_q_aortic_valve_L_min"] = AORTIC_VALVE_FLOW_L_MIN[name]
    return out


def residuals(x, band_of):
    values = dict(zip(FITTED, x))
    out = []
    for name in CONDITIONS:
        ps = open_set(name, values)
        s = summary_clinical(summarize(simulate(ps, ps.default_heart_rate_bpm, FIT_DURATION_S)))
        for quantity, (low, high) in band_of[name].items():
            half = max(0.5 * (high - low), 1e-3)
            low, high = low + MARGIN * half, high - MARGIN * half
            v = s[quantity]
            outside = max(0.0, v - high) + max(0.0, low - v)
            weight = FLOW_WEIGHT if quantity in FLOWS else 1.0
            out.append(weight * (OUTSIDE_WEIGHT * outside + CENTRE_WEIGHT * (v - 0.5 * (low + high))) / half)
    return np.array(out)


def closed_fields(name, values):
    """The closed circulation's derived fields: the open fit's steady state carried over."""
    ps = open_set(name, values)
    r = simulate(ps, ps.default_heart_rate_bpm, FIT_DURATION_S)
    s = summarize(r)
    prm = ps.parameters
    i = r.beat_start[-1]
    return {
        "rh_gain_mL_s_per_mmHg": m3s_to_lmin(s.cardiac_output_m3_s) * 1000.0 / 60.0
        / (prm.p_ra_mmHg - prm.rh_threshold_mmHg),
        "initial_v_lv_mL": m3_to_ml(r.v_lv_m3[i - 1]),
        "initial_v_la_mL": _la_volume_mL(prm, pa_to_mmhg(r.p_la_Pa[i - 1])),
        "initial_p_a_mmHg": pa_to_mmhg(r.p_ao_Pa[i - 1]),
        "initial_v_sv_mL": prm.c_sv_mL_per_mmHg * prm.p_ra_mmHg,
        "initial_v_pv_mL": prm.c_pv_mL_per_mmHg * pa_to_mmhg(float(r.p_pv_Pa[-1])),
    }


def _la_volume_mL(prm, p_la_mmHg):
    """LA volume at a relaxed-atrium pressure: V_A0 + P / E_Amin."""
    return prm.v_a0_mL + p_la_mmHg / prm.e_a_min_mmHg_per_mL


def write(name, fields, note):
    """Rewrite `  field: value  # comment` lines of the condition's YAML file."""
    path = DATA / f"{name}.yaml"
    text = path.read_text()
    for field, value in fields.items():
        pattern = re.compile(rf"^(  {field}:)\s*\S+(\s*)(#.*)?$", re.M)
        if not pattern.search(text):
            raise SystemExit(f"{path}: no line for field '{field}'")
        comment = note.get(field, "fit")
        text = pattern.sub(lambda m: f"{m.group(1)} {value:.5g}".ljust(35) + f"# {comment}", text)
    path.write_text(text)


RESULT_START = "# Fit result (written by scripts/fit_patient.py):"
RESULT_END = "# End of fit result."


def result_lines(name):
    """The condition's targets beside what it reaches, as YAML comment lines."""
    lines = [RESULT_START]
    for r in evaluate(load_patient_file(DATA / f"{name}.yaml")):
        at = "" if r.target.speed_rpm is None else f" at {r.target.speed_rpm:g} rpm"
        verdict = "ok" if r.met else f"MISSED by {max(r.target.low - r.value, r.value - r.target.high):.3g}"
        lines.append(f"#   {r.target.quantity + at:<36} {r.value:9.3f}  [{r.target.low:g}, {r.target.high:g}]  "
                     f"{verdict}{'' if r.target.binding else ' (non-binding)'}")
    return lines + [RESULT_END]


def write_result(name):
    """Replace the fit-result comment block at the top of the condition's file (or add it)."""
    path = DATA / f"{name}.yaml"
    text = path.read_text()
    block = "\n".join(result_lines(name)) + "\n"
    if RESULT_START in text:
        start, end = text.index(RESULT_START), text.index(RESULT_END) + len(RESULT_END) + 1
        text = text[:start] + block + text[end:]
    else:
        text = block + text
    path.write_text(text)


def report():
    for name in CONDITIONS:
        print(name)
        print("\n".join(line[1:] for line in result_lines(name)[1:-1]))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="no fit: rewrite the fit-result blocks and print them")
    args = parser.parse_args()
    if not args.check:
        band_of = {name: bands(name) for name in CONDITIONS}
        start = open_set(CONDITIONS[0]).parameters
        x0 = np.clip([getattr(start, f) for f in FITTED], *np.array(list(FITTED.values())).T)
        lower, upper = np.array(list(FITTED.values())).T
        scale = upper - lower

        def cost(u):
            return float(np.sum(residuals(lower + u * scale, band_of) ** 2))

        unit = [(0.0, 1.0)] * len(FITTED)
        search = differential_evolution(cost, unit, x0=(x0 - lower) / scale, popsize=POPULATION,
                                        maxiter=GENERATIONS, seed=SEED, polish=False, tol=1e-3)
        fit = minimize(cost, search.x, method="Powell", bounds=unit,
                       options={"maxfev": POLISH_EVALUATIONS, "xtol": 1e-3, "ftol": 1e-4})
        values = dict(zip(FITTED, lower + fit.x * scale))
        for field, value in values.items():
            low, high = FITTED[field]
            flag = "  ON A BOUND" if min(value - low, high - value) < 1e-3 * (high - low) else ""
            print(f"{field}: {value:.5g}  (bounds {low:g}-{high:g}){flag}")
        print(f"sum of squared residuals {fit.fun:.3f}, evaluations {search.nfev + fit.nfev}")
        for name in CONDITIONS:
            derived = closed_fields(name, values)
            write(name, values, {})
            write(name, {f: v for f, (v, _) in FIXED.items()}, {f: why for f, (_, why) in FIXED.items()})
            write(name, derived, {f: "derived (scripts/fit_patient.py)" for f in derived})
    for name in CONDITIONS:
        write_result(name)
    report()


if __name__ == "__main__":
    main()
