"""`hmcl run`: a protocol in closed-loop simulation (patient, controller, simulated rig with realism).

Prints per analysis window the error measures of MODEL.md §9 (a table, or with --json one JSON object:
{"protocol", "design", "controller", "state", "fault_cause", "segments": [{"name", "start_s", "end_s",
"metrics"}], "rig_edges"}). The run is the engine's one step on the simulated rig with its safety
supervisor (execution/fast.py): a run the supervisor trips ends `faulted` with the cause. --fast runs
unpaced, as fast as it computes; without it the run is paced to real time.

With --driver (sim, or udp://HOST:PORT for a real-time target or `hmcl emulator`) the run goes through the
engine runtime instead: its own engine process, the safety supervisor, a recording and a run record in
--data-dir; the output adds `run_id` and `timing`. --realtime paces it (a UDP target always is).
Exit status: 0 for a run that completed (stopped), RUN_FAILED_EXIT (1) for one that faulted or was
aborted (its output still printed), 2 for bad input.
"""

import json

from app.engine.execution.run_state import RunState
from app.cli.errors import CliError
from app.engine.execution.fast import run_fast, run_summary
from app.engine.execution.metrics import segment_schema
from app.engine.control.controller import CONTROLLERS, DESIGNS
from app.engine.protocols.protocol import ProtocolError, load_protocol
from app.drivers.base import check_driver_spec
from app.engine.plant.realism import REALISM_PROFILES
from app.runtime.manager import FaultLatched, RunActive, RunManager, StorageFull

RUN_FAILED_EXIT = 1
"""Exit status of a run that ended faulted or aborted."""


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
    lines = [f"{summary['protocol']}: {summary['design']} design, {summary['controller']} controller"
             + (f", run {summary['run_id']}" if "run_id" in summary else "") + f", {summary['state']}"
             + (f" ({summary['fault_cause']})" if summary.get("fault_cause") else ""),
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
    _choice("realism", args.realism, REALISM_PROFILES)
    if args.realism is not None:
        if args.driver is not None:
            raise CliError("--realism applies to the in-process run; with --driver set realism.profile in the protocol")
        protocol = protocol.model_copy(update={"realism": protocol.realism.model_copy(update={"profile": args.realism})})
    if args.driver is None:
        summary = run_summary(run_fast(protocol, args.design, args.controller, args.seed, keep_rows=False,
                                       paced=not args.fast))
        summary["realism"] = protocol.realism.profile
    else:
        summary = _engine_run(args, protocol)
    print(json.dumps(summary) if args.json else _table(summary))
    return RUN_FAILED_EXIT if summary.get("state", RunState.STOPPED.value) != RunState.STOPPED.value else 0


def _engine_run(args, protocol) -> dict:
    """Run through the engine runtime and record it; the summary plus run id, final state and timing health."""
    try:
        check_driver_spec(args.driver)
    except ValueError as error:
        raise CliError(str(error)) from None
    paced = args.realtime or args.driver.startswith("udp://")
    manager = RunManager(args.data_dir, driver=args.driver)
    try:
        if args.acknowledge:
            manager.acknowledge("cli")
        with open(args.protocol, encoding="utf-8") as file:
            try:
                run_id = manager.start(file.read(), source=args.protocol, design=args.design,
                                       controller=args.controller, seed=args.seed, paced=paced, operator="cli")
            except FaultLatched as error:
                raise CliError(f"{args.data_dir}: {error} (--acknowledge does, once the cause is dealt with)") from None
            except (RunActive, StorageFull) as error:
                raise CliError(f"{args.data_dir}: {error}") from None
        manager.wait(run_id)
        record = manager.store.run(run_id)
        reader = manager.reader(run_id)
        report = reader.status()["report"] or {}
        segments = [{"name": w["name"], "start_s": w["start_s"], "end_s": w["end_s"],
                     "metrics": segment_schema(w["metrics"])} for w in reader.metrics()]
    finally:
        manager.close()
    return {"run_id": run_id, "state": record.state.value, "fault_cause": record.fault_cause,
            "protocol": protocol.name, "design": record.rig_design, "controller": record.settings["controller"],
            "segments": segments, "timing": report.get("timing")}


def register(subparsers) -> None:
    """Add `run` to the hmcl command parser."""
    parser = subparsers.add_parser(
        "run", help="run a protocol in closed-loop simulation and print its error measures",
        description="Run a protocol (YAML) with the virtual patient, the chosen controller and the simulated "
                    "rig with sensor noise, delay, valve lag and parameter mismatch; print the metrics of "
                    "each analysis window (thesis section 2.4.2). Exit status: 0 when the run completed, "
                    f"{RUN_FAILED_EXIT} when the run faulted or was aborted, "
                    "2 for bad input.")
    parser.add_argument("protocol", metavar="PROTOCOL.yaml", help="protocol file (see protocols/)")
    parser.add_argument("--design", default=None, help="rig design: sota | atraumatic (default: the protocol's)")
    parser.add_argument("--controller", default=None,
                        help="controller: siso | mimo | mimo-ff (default: the protocol's)")
    parser.add_argument("--seed", type=int, default=None,
                        help="seed of noise, offsets and mismatch, 0 or more (default: the protocol's)")
    parser.add_argument("--realism", default=None,
                        help=f"simulated rig's realism: {' | '.join(REALISM_PROFILES)} (default: the protocol's)")
    parser.add_argument("--fast", action="store_true", help="run unpaced, as fast as it computes")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.add_argument("--driver", default=None,
                        help="run through the engine runtime with this driver: sim | udp://HOST:PORT (recorded)")
    parser.add_argument("--realtime", action="store_true", help="with --driver sim: pace the run to real time")
    parser.add_argument("--data-dir", default="data", help="with --driver: where runs are recorded (default ./data)")
    parser.add_argument("--acknowledge", action="store_true",
                        help="with --driver: acknowledge the fault latched in the data directory (a faulted run's, kept "
                             "across restarts) before starting; logged as the cli's")
    parser.set_defaults(func=run)
