"""`hmcl simulate`: the virtual patient with the HeartMate 3, no rig (app.engine.physiology.heart_sim).

Prints the hemodynamics over the last 10 beats (a table, or one JSON object with --json) and
optionally writes the waveforms as CSV (only after the run succeeded).
"""

import argparse
import json
from pathlib import Path

import numpy as np

from app.cli.errors import CliError, require_in_range
from app.engine.physiology.heart_sim import SimulationResult, simulate, summarize, summary_clinical
from app.engine.limits import HEART_RATE_BPM, LIVE_PARAMETERS, PATIENT_INPUTS, PUMP_SPEED_RPM, SIMULATION_DURATION_S
from app.engine.physiology.patient_params import (CONDITION_ALIASES, CONDITION_NAMES, PATIENT_SET_NAMES,
                                                  load_patient_file, load_patient_set)
from app.units import m3_to_ml, m3s_to_lmin, ml_to_m3, pa_to_mmhg

CONDITIONS = CONDITION_NAMES + tuple(CONDITION_ALIASES)
"""Conditions of the library (patient_params) and the thesis's older names partial / full."""

SUMMARY_BEATS = 10
"""Beats the summary averages over."""

CSV_COLUMNS = ("t_s", "p_lv_mmHg", "p_ao_mmHg", "p_la_mmHg", "v_lv_mL", "q_pump_L_min",
               "q_aortic_valve_L_min", "q_mitral_L_min")


def waveform_columns(r: SimulationResult) -> np.ndarray:
    """Waveforms as an (n, 8) array in clinical units, columns CSV_COLUMNS."""
    return np.column_stack([r.t_s, pa_to_mmhg(r.p_lv_Pa), pa_to_mmhg(r.p_ao_Pa), pa_to_mmhg(r.p_la_Pa),
                            m3_to_ml(r.v_lv_m3), m3s_to_lmin(r.q_pump_m3_s),
                            m3s_to_lmin(r.q_aortic_valve_m3_s), m3s_to_lmin(r.q_mitral_m3_s)])


def _patient_set(patient: str):
    """A shipped set by name, or a YAML file given by path."""
    try:
        if patient in PATIENT_SET_NAMES:
            return load_patient_set(patient)
        if patient.endswith((".yaml", ".yml")):
            return load_patient_file(patient)
    except ValueError as error:
        raise CliError(str(error)) from None
    raise CliError(f"patient '{patient}' is neither a shipped set ({', '.join(PATIENT_SET_NAMES)}) "
                   "nor a .yaml parameter file")


def _table(values: dict, title: str) -> str:
    width = max(len(k) for k in values)
    lines = [title]
    for key, value in values.items():
        if isinstance(value, list):
            shown = f"{len(value):10d}  " + " ".join(f"{t:.2f}" for t in value[:5]) + (" ..." if len(value) > 5 else "")
        elif isinstance(value, float) and not key.endswith("drift_mL"):
            shown = f"{value:10.2f}"
        else:
            shown = f"{value:10.3g}"
        lines.append(f"  {key:<{width}}  {shown}")
    return "\n".join(lines)


def run(args) -> int:
    """Validate, simulate, print, then write the CSV."""
    if args.condition not in CONDITIONS:
        raise CliError(f"condition '{args.condition}' is unknown (allowed: {', '.join(CONDITIONS)})")
    if args.hr is not None:
        require_in_range("heart rate", args.hr, HEART_RATE_BPM, "bpm")
    if not (args.duration > 0.0 and SIMULATION_DURATION_S.contains(args.duration)):
        raise CliError(f"duration {args.duration:g} s is outside the allowed range "
                       f"{SIMULATION_DURATION_S.low:g} (exclusive)-{SIMULATION_DURATION_S.high:g} s")
    if args.speed is not None:
        require_in_range("pump speed", args.speed, PUMP_SPEED_RPM, "rpm")
    for name in PATIENT_INPUTS:
        spec = LIVE_PARAMETERS[name]
        require_in_range(name, getattr(args, name), spec.allowed, spec.unit)
    condition_set = load_patient_set(args.condition)
    patient_set = condition_set if args.patient is None else _patient_set(args.patient)
    speed = condition_set.default_pump_speed_rpm if args.speed is None else args.speed
    hr = condition_set.default_heart_rate_bpm if args.hr is None else args.hr
    try:
        result = simulate(patient_set, hr, args.duration, speed_rpm=speed, pump_on=not args.no_pump,
                          contractility=args.contractility, systemic_resistance=args.systemic_resistance,
                          blood_volume_change_m3=ml_to_m3(args.blood_volume_change_mL))
    except ValueError as error:  # blood volume on an open circulation
        raise CliError(str(error)) from None
    try:
        summary = summarize(result, SUMMARY_BEATS)
    except ValueError:
        needed = (SUMMARY_BEATS + 1) * 60.0 / hr
        raise CliError(f"duration {args.duration:g} s holds fewer than {SUMMARY_BEATS} complete beats at "
                       f"{hr:g} bpm (allowed range: at least {needed:.1f} s)") from None
    values = summary_clinical(summary)
    if args.json:
        print(json.dumps(values))
    else:
        pump = "no pump" if args.no_pump or not patient_set.pump else f"{speed:g} rpm"
        print(_table(values, f"{patient_set.name}, {hr:g} bpm, {pump}: last {SUMMARY_BEATS} beats"))
    if args.out:
        try:
            np.savetxt(Path(args.out), waveform_columns(result), delimiter=",", header=",".join(CSV_COLUMNS),
                       comments="", fmt="%.6g")
        except OSError as error:
            raise CliError(f"cannot write {args.out}: {error.strerror}") from None
    return 0


def register(subparsers) -> None:
    """Add `simulate` to the hmcl command parser."""
    parser = subparsers.add_parser(
        "simulate", help="virtual patient + HeartMate 3 without the rig",
        description="Simulate the virtual patient with the HeartMate 3 (no rig) and summarise the last "
                    f"{SUMMARY_BEATS} beats.", formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--condition", required=True, help=f"condition: {' | '.join(CONDITIONS)}")
    parser.add_argument("--hr", type=float, default=None, help="heart rate, bpm (30-220); default: the condition's")
    parser.add_argument("--duration", type=float, required=True, help="simulated time, s")
    parser.add_argument("--speed", type=float, default=None,
                        help="pump speed, rpm (0-9000); default: the condition's (4450 hf-partial, 5450 hf-full)")
    parser.add_argument("--patient", default=None,
                        help=f"parameter set ({' | '.join(PATIENT_SET_NAMES)}) or a .yaml file; "
                             "default: the condition's set (the speed stays the condition's)")
    for name, help_text in (("contractility", "factor on the ESPVR"), ("systemic_resistance", "factor on R_s"),
                            ("blood_volume_change_mL", "blood given (+) or withdrawn (-), closed circulation")):
        spec = LIVE_PARAMETERS[name]
        parser.add_argument(f"--{name.replace('_', '-')}", dest=name, type=float,
                            default=0.0 if spec.unit == "mL" else 1.0,
                            help=f"{help_text}, {spec.unit} ({spec.allowed.low:g} to {spec.allowed.high:g})")
    parser.add_argument("--no-pump", action="store_true", help="run without the pump (Q_p = 0)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.add_argument("--out", default=None, help="write the waveforms to this CSV file")
    parser.set_defaults(func=run)
