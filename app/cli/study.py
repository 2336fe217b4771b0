"""`hmcl study FILE.yaml`: run a study's members (app.studies) and write members.parquet and summary.json."""

import json
import sys
import time

from app.cli.errors import CliError
from app.engine.protocols.protocol import ProtocolError
from app.studies.progress import Progress
from app.studies.runner import run_study
from app.studies.schedulers import SchedulerError
from app.studies.study import load_study

LINE_PERIOD_S = 5.0
"""Off a terminal, a progress line at most this often, s (and one at the end)."""


def _words(p: Progress) -> str:
    rate = f"{p.members_per_s:.1f} members/s" if p.members_per_s else "— members/s"
    eta = f"eta {p.eta_s:.0f} s" if p.eta_s is not None else "eta —"
    return f"{p.done}/{p.total} members ({p.failed} failed), {rate}, {eta}"


def terminal_bar(p: Progress) -> None:
    """A progress bar redrawn on one line of the terminal (stderr)."""
    width = 30
    filled = width * p.done // max(1, p.total)
    sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {_words(p)}\x1b[K")
    if p.done == p.total:
        sys.stderr.write("\n")
    sys.stderr.flush()


class PlainLines:
    """A plain progress line on stderr at most every LINE_PERIOD_S, and at the end (a log, not a terminal)."""

    def __init__(self) -> None:
        self._next = time.monotonic() + LINE_PERIOD_S

    def __call__(self, p: Progress) -> None:
        if p.done == p.total or time.monotonic() >= self._next:
            self._next = time.monotonic() + LINE_PERIOD_S
            print(f"study: {_words(p)}", file=sys.stderr, flush=True)


def _run(args) -> int:
    try:
        study, protocol = load_study(args.study)
    except ProtocolError as error:
        raise CliError(str(error)) from None
    out = args.out or f"study-{study.name}"
    progress = None if args.json else terminal_bar if sys.stderr.isatty() else PlainLines()
    try:
        summary = run_study(study, protocol, out, workers=args.workers, progress=progress, scheduler=args.scheduler)
    except SchedulerError as error:
        raise CliError(f"--scheduler: {error}") from None
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{summary['study']}: {summary['completed']} of {summary['members']} members in "
              f"{summary['seconds']:.1f} s ({summary['failed']} failed){', cancelled' if summary['cancelled'] else ''}; "
              f"results in {out}/members.parquet, {out}/summary.json"
              f"{f', {out}/indices.json' if 'indices' in summary else ''}")
    return 1 if summary["cancelled"] else 0


def register(subparsers) -> None:
    """Add `study` to the hmcl command parser."""
    parser = subparsers.add_parser(
        "study", help="run a parameter sweep, a virtual cohort or a sensitivity study (a study file, see studies/)",
        description="Expand a study file into its members (a grid, random draws, or a Sobol or Morris design), run "
                    "them on this machine's cores or on a Dask cluster (the patient with the HeartMate 3, or the "
                    "closed loop as hmcl run --fast), and write a row per member to OUT/members.parquet, a summary "
                    "to OUT/summary.json and, for a sensitivity design, the indices to OUT/indices.json. Exit "
                    "status: 0 when every member ran, 1 when cancelled (finished rows are kept), 2 for a bad file "
                    "or a scheduler that does not answer (nothing written).")
    parser.add_argument("study", metavar="STUDY.yaml", help="study file")
    parser.add_argument("--out", default=None, help="output directory (default: study-NAME)")
    parser.add_argument("--workers", type=int, default=None,
                        help="cores to use: the patient kind's threads, the closed-loop kind's worker processes "
                             "(default: every core)")
    parser.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                        help="run the chunks on this existing Dask distributed cluster (needs hmcl[dask])")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.set_defaults(func=_run)
