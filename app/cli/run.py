"""`hmcl run`: a protocol in closed-loop simulation (patient, controller, simulated rig with realism).

Prints per analysis window the error measures of MODEL.md §9 (a table, or with --json the one JSON
object of issue 3: {"protocol", "design", "controller", "segments": [{"name", "start_s", "end_s",
"metrics"}]}). --fast runs unpaced, as fast as it computes; without it the run is paced to real time.
"""

import json

from app.cli.errors import CliError
from app.engine.closed_loop import run_protocol, run_summary
from app.engine.control.controller import CONTROLLERS, DESIGNS
from app.engine.protocol import ProtocolError, load_protocol


def _choice(name: str, value, allowed) -> None:
    """CliError naming the value and the allowed ones unless value is None or allowed."""
    if value is not None and value not in allowed:
        raise CliError(f"{name} '{value}' is unknown (allowed: {', '.join(allowed)})")


def _pair(e: dict) -> str:
    """'e RMSE/max  e* RMSE/max' of one pressure, mmHg."""
    return (f"{e['e_rmse_mmHg']:5.2f}/{e['e_max_mmHg']:5.2f}  "
            f"{e['e_star_rmse_mmHg']:5.2f}/{e['e_star_max_mmHg']:5.2f}")


def _table(summary: dict) -> str:
    """The summary as a plain-text table, one line per analysis window."""
    lines = [f"{summary['protocol']}: {summary['design']} design, {summary['controller']} controller",
             "  window                 LV e RMSE/max  e* RMSE/max   AO e RMSE/max  e* RMSE/max   "
             "h_AO mean±std (max dev)"]
    for s in summary["segments"]:
        m = s["metrics"]
        lv, ao, h = m["p_lv"], m["p_ao"], m["h_ao"]
        lines.append(f"  {s['name'][:12]:<12} {s['start_s']:4.1f}-{s['end_s']:<4.1f}  {_pair(lv)}   {_pair(ao)}"
                     f"   {h['mean_mm']:5.2f}±{h['std_mm']:.2f} mm ({h['max_dev_pct']:.1f} %)")
    lines.append("  (pressures in mmHg)")
    return "\n".join(lines)


def run(args) -> int:
    """Validate, run the protocol, print."""
    _choice("design", args.design, DESIGNS)
    _choice("controller", args.controller, CONTROLLERS)
    if args.seed is not None and args.seed < 0:
        raise CliError(f"seed {args.seed} is outside the allowed range 0 or more")
    try:
        protocol = load_protocol(args.protocol)
    except ProtocolError as error:
        raise CliError(str(error)) from None
    result = run_protocol(protocol, args.design, args.controller, args.seed, paced=not args.fast)
    summary = run_summary(result)
    print(json.dumps(summary) if args.json else _table(summary))
    return 0


def register(subparsers) -> None:
    """Add `run` to the hmcl command parser."""
    parser = subparsers.add_parser(
        "run", help="run a protocol in closed-loop simulation and print its error measures",
        description="Run a protocol (YAML) with the virtual patient, the chosen controller and the simulated "
                    "rig with sensor noise, delay, valve lag and parameter mismatch; print the metrics of "
                    "each analysis window (thesis section 2.4.2).")
    parser.add_argument("protocol", metavar="PROTOCOL.yaml", help="protocol file (see protocols/)")
    parser.add_argument("--design", default=None, help="rig design: sota | atraumatic (default: the protocol's)")
    parser.add_argument("--controller", default=None,
                        help="controller: siso | mimo | mimo-ff (default: the protocol's)")
    parser.add_argument("--seed", type=int, default=None,
                        help="seed of noise, offsets and mismatch, 0 or more (default: the protocol's)")
    parser.add_argument("--fast", action="store_true", help="run unpaced, as fast as it computes")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.set_defaults(func=run)
