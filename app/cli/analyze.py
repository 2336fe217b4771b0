"""`hmcl analyze`: bandwidth, rise time, settling time and overshoot of the reference behaviour (section 3.1.3)."""

import json

from app.cli.errors import require_in_range
from app.engine.control.reference import (
    ReferencePoles,
    level_coefficients,
    level_filter,
    pressure_coefficient,
    pressure_filter,
    response_figures,
)
from app.engine.limits import ENGINE_STEP_S, LEVEL_POLE_RAD_S, PRESSURE_POLE_RAD_S

_DEFAULTS = ReferencePoles()


def register(subparsers) -> None:
    """Add the `analyze` subcommand."""
    parser = subparsers.add_parser(
        "analyze",
        help="bandwidth, rise time, settling time and overshoot of the reference behaviour G_c1 and G_c3",
        description="Analyse the discretised (zero-order hold, 0.5 ms) reference filters G_c1 = G_c2 "
                    "(pressures) and G_c3 (level, state-of-the-art design), thesis (3.1a/b), Table 3.2.",
    )
    parser.add_argument(
        "--pressure-pole", type=float, default=_DEFAULTS.pressure_pole_rad_s, metavar="P",
        help=f"pole of G_c1 = G_c2 in rad/s (default {_DEFAULTS.pressure_pole_rad_s:g}; "
             f"allowed {PRESSURE_POLE_RAD_S.low:g} to {PRESSURE_POLE_RAD_S.high:g})")
    parser.add_argument(
        "--level-poles", type=float, nargs=3, default=list(_DEFAULTS.level_poles_rad_s),
        metavar=("P1", "P2", "P3"),
        help="poles of G_c3 in rad/s (default {}; allowed {:g} to {:g} each)".format(
            " ".join(f"{p:g}" for p in _DEFAULTS.level_poles_rad_s), LEVEL_POLE_RAD_S.low, LEVEL_POLE_RAD_S.high))
    parser.add_argument("--json", action="store_true", help="print the figures as JSON instead of a table")
    parser.set_defaults(func=run)


def analysis(poles: ReferencePoles) -> dict:
    """Figures of G_c1 and G_c3 for the given poles, as a JSON-ready dict."""
    a32, a31, a30 = level_coefficients(poles)
    entries = {
        "G_c1": ([poles.pressure_pole_rad_s], {"a10": pressure_coefficient(poles)}, pressure_filter(poles)),
        "G_c3": (list(poles.level_poles_rad_s), {"a32": a32, "a31": a31, "a30": a30}, level_filter(poles)),
    }
    result = {"dt_s": ENGINE_STEP_S, "discretisation": "zero-order hold"}
    for name, (pole_list, coefficients, filt) in entries.items():
        figures = response_figures(filt)
        result[name] = {"poles_rad_s": pole_list, "coefficients": coefficients, **figures._asdict()}
    return result


def _table(result: dict) -> str:
    """The figures as a fixed-width table."""
    header = f"{'filter':<12}{'poles rad/s':<20}{'bandwidth Hz':>14}{'rise 10-90% s':>15}" \
             f"{'settling 2% s':>15}{'overshoot %':>13}"
    lines = [f"reference behaviour, {result['discretisation']} at {result['dt_s'] * 1e3:g} ms", header]
    labels = {"G_c1": "G_c1 = G_c2", "G_c3": "G_c3"}
    for name, label in labels.items():
        entry = result[name]
        poles = ", ".join(f"{p:g}" for p in entry["poles_rad_s"])
        lines.append(f"{label:<12}{poles:<20}{entry['bandwidth_Hz']:>14.4f}{entry['rise_time_s']:>15.4f}"
                     f"{entry['settling_time_s']:>15.4f}{entry['overshoot_pct']:>13.2f}")
    for name, label in labels.items():
        coefficients = ", ".join(f"{k} = {v:.6g}" for k, v in result[name]["coefficients"].items())
        lines.append(f"{label} coefficients: {coefficients}")
    return "\n".join(lines)


def run(args) -> int:
    """Validate the poles, analyse, print a table or JSON."""
    require_in_range("pressure pole", args.pressure_pole, PRESSURE_POLE_RAD_S, "rad/s")
    for pole in args.level_poles:
        require_in_range("level pole", pole, LEVEL_POLE_RAD_S, "rad/s")
    poles = ReferencePoles(pressure_pole_rad_s=args.pressure_pole, level_poles_rad_s=tuple(args.level_poles))
    result = analysis(poles)
    print(json.dumps(result, indent=2) if args.json else _table(result))
    return 0
