"""Try a model change against the validation's banded cells before adopting it: MIMO's Table 3.4 cells and the
Table 3.5 e* growth, with patient-field and thesis-rig realism overrides, in this process (about 1 s a cell).

Prints the banded rows of docs/validation.md's Tables 3.4 and 3.5 (`scripts/validate.py`'s own rows) for the
12 MIMO runs and how many are outside their band. Nothing is written; adopt a change in the data files
(app/engine/physiology/data/patients/, app/engine/plant/realism.py) and regenerate docs/validation.md.

    python3 scripts/validation_probe.py                                   # as shipped
    python3 scripts/validation_probe.py --patient timing_exponent=0.5     # Bazett's rule instead of Fridericia's
    python3 scripts/validation_probe.py --realism delay_steps=4 --realism valve_time_constant_s=0.004 --seed 1

--patient FIELD=VALUE: a condition field in clinical units (patient_params, as a protocol's condition overrides),
on both thesis conditions. --realism FIELD=VALUE: a `Realism` field of the thesis-rig profile, SI (realism.py).
"""

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import validate  # noqa: E402
from app.engine.plant import realism  # noqa: E402


def _pairs(parser, items: list[str], what: str) -> dict:
    """FIELD=VALUE items as {field: float}; a malformed one ends the script (exit 2)."""
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            out[name] = float(value) if sep else parser.error(f"--{what} {item}: expected FIELD=VALUE")
        except ValueError:
            parser.error(f"--{what} {item}: {value!r} is not a number")
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--patient", action="append", default=[], help="FIELD=VALUE on both thesis conditions")
    parser.add_argument("--realism", action="append", default=[], help="FIELD=VALUE of the thesis-rig profile")
    parser.add_argument("--seed", type=int, default=None, help="realism seed (default: the protocols', 0)")
    args = parser.parse_args()
    patient = _pairs(parser, args.patient, "patient")
    rig = realism.REALISM_PROFILES[validate.REALISM]
    fields = _pairs(parser, args.realism, "realism")
    for name in fields:
        if name not in rig._fields:
            parser.error(f"--realism {name}: not a Realism field ({', '.join(rig._fields)})")
    realism.REALISM_PROFILES[validate.REALISM] = rig._replace(
        **{name: type(getattr(rig, name))(value) for name, value in fields.items()})
    try:
        results = {(d, "mimo", c, hr): validate.run_cell(d, "mimo", c, hr, patient=patient, seed=args.seed)
                   for hr in (91, 60, 120) for d in validate.DESIGNS for c in validate.CONDITIONS}
    except ValueError as error:
        parser.error(f"--patient: {error}")
    rows = [r for r in validate.table_3_4(results) + validate.table_3_5(results) if " ok |" in r or "outside" in r]
    print("\n".join(["| cell | thesis | hmcl | ratio | band |", "|---|---|---|---|---|"] + rows))
    print(f"{sum('outside' in r for r in rows)} of {len(rows)} banded cells outside their band")


if __name__ == "__main__":
    main()
