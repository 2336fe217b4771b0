"""`hmcl study FILE.yaml`: run a study's members (app.studies) and write members.parquet and summary.json."""

import json
import sys

from app.cli.errors import CliError
from app.engine.protocols.protocol import ProtocolError
from app.studies.runner import run_study
from app.studies.study import load_study


def _progress_bar(done: int, total: int) -> None:
    """A one-line progress bar on the terminal (stderr)."""
    width = 40
    filled = width * done // total
    sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total} members")
    if done == total:
        sys.stderr.write("\n")
    sys.stderr.flush()


def _run(args) -> int:
    try:
        study, protocol = load_study(args.study)
    except ProtocolError as error:
        raise CliError(str(error)) from None
    out = args.out or f"study-{study.name}"
    summary = run_study(study, protocol, out, workers=args.workers,
                        progress=_progress_bar if sys.stderr.isatty() and not args.json else None)
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{summary['study']}: {summary['completed']} of {summary['members']} members in "
              f"{summary['seconds']:.1f} s ({summary['failed']} failed){', cancelled' if summary['cancelled'] else ''}; "
              f"results in {out}/members.parquet, {out}/summary.json")
    return 1 if summary["cancelled"] else 0


def register(subparsers) -> None:
    """Add `study` to the hmcl command parser."""
    parser = subparsers.add_parser(
        "study", help="run a parameter sweep or a virtual cohort (a study file, see studies/)",
        description="Expand a study file into its members (a grid, or random draws), run each on this machine's "
                    "cores (the patient with the HeartMate 3, or the closed loop as hmcl run --fast), and write a "
                    "row per member to OUT/members.parquet and a summary to OUT/summary.json. Exit status: 0 when "
                    "every member ran, 1 when cancelled (finished rows are kept), 2 for a bad file.")
    parser.add_argument("study", metavar="STUDY.yaml", help="study file")
    parser.add_argument("--out", default=None, help="output directory (default: study-NAME)")
    parser.add_argument("--workers", type=int, default=None,
                        help="cores to use: the patient kind's threads, the closed-loop kind's worker processes "
                             "(default: every core)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.set_defaults(func=_run)
