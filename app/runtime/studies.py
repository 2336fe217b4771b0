"""Studies started through the API: one at a time, each in a process of its own, its files in the data directory.

A study runs `studies.runner.run_study` in a spawned process at the lowest CPU priority (nice 19: a paced run's
engine and the server come first on a two-core machine) with its workers inheriting it. Its directory
`<data>/studies/<id>/` holds the study text (`study.yaml`), the rows (`members.parquet`) and, once it ended, the
summary (`summary.json`) and, for a sensitivity design, `indices.json`; the progress (studies.progress.Progress)
is shared memory the study's process writes after each chunk. A study runs on this machine unless the start names
a Dask scheduler the server allows (hmcl serve --allow-scheduler; none by default: a cluster runs the pickled
chunks the server sends and sends back pickled rows the server loads, so only an admin may vouch for one, and an
operator may not make the server open connections to any host and port). Cancelling sends
the process SIGINT: the runner keeps every finished row and writes the summary with `cancelled`. A study's state
is read from its directory, so the list survives a restart: running (its process lives), done, cancelled, or
failed (it ended without a summary).
"""

import json
import math
import multiprocessing
import os
import signal
import threading
from dataclasses import astuple, dataclass, fields
from datetime import datetime, timezone
from pathlib import Path

from app.runtime.orphan import exit_with_parent
from app.studies.progress import Progress
from app.studies.runner import run_study
from app.studies.schedulers import SchedulerError, connect
from app.studies.study import member_count, parse_study

STUDY_NICENESS = 19
"""CPU niceness of a study's processes (the lowest priority)."""


class StudyBusy(RuntimeError):
    """Another study is running (one at a time)."""


@dataclass
class _Running:
    study_id: str
    process: multiprocessing.process.BaseProcess
    progress: object
    """multiprocessing.Array of doubles: the Progress fields in their order (NaN for None)."""


def _study_main(text: str, out_dir: str, shared, parent_pid: int, scheduler: str | None) -> None:
    """Entry point of a study's process: lowest priority, then run_study with its progress in `shared`."""
    exit_with_parent(parent_pid)
    os.nice(STUDY_NICENESS)
    study, protocol = parse_study(text, "study.yaml")

    def progress(p: Progress) -> None:
        shared[:] = [math.nan if v is None else float(v) for v in astuple(p)]

    try:
        run_study(study, protocol, out_dir, progress=progress, scheduler=scheduler)
    except SchedulerError as error:  # the cluster went away after the start's check: the study failed, say why
        (Path(out_dir) / "error.txt").write_text(str(error))
        raise


def _progress(shared) -> dict:
    """Progress fields (JSON: None for NaN) of the shared array."""
    return {name: (None if math.isnan(v) else int(v) if name in ("done", "total", "failed") else v)
            for name, v in zip((f.name for f in fields(Progress)), shared[:])}


class StudyJobs:
    """The API's studies (module docstring) under root (`<data>/studies`)."""

    def __init__(self, root: str | Path, allowed_schedulers: tuple[str, ...] = ()) -> None:
        self.root = Path(root)
        self.allowed_schedulers = tuple(allowed_schedulers)
        """Dask schedulers a study may name (module docstring)."""
        self._lock = threading.Lock()
        self._running: _Running | None = None
        self._context = multiprocessing.get_context("spawn")

    def start(self, text: str, scheduler: str | None = None) -> dict:
        """Validate the study text (ProtocolError naming line and field) and start it, on this machine or on an allowed
        scheduler (SchedulerError if it is not one, or does not answer); StudyBusy if one runs."""
        study, _ = parse_study(text, "study.yaml")
        total = member_count(study)
        if scheduler is not None:
            if scheduler not in self.allowed_schedulers:
                raise SchedulerError(f"'{scheduler}' is not a scheduler of this server (allowed: "
                                     f"{', '.join(self.allowed_schedulers) or 'none'}; hmcl serve --allow-scheduler "
                                     f"adds one)")
            connect(scheduler).close()  # it answers now (else SchedulerError, nothing written)
        with self._lock:
            if self._running is not None and self._running.process.is_alive():
                raise StudyBusy(f"study {self._running.study_id} is running (one at a time; cancel it or wait)")
            study_id = f"{datetime.now(timezone.utc):%Y%m%dT%H%M%SZ}-{os.urandom(3).hex()}"
            out = self.root / study_id
            out.mkdir(parents=True)
            (out / "study.yaml").write_text(text)
            if scheduler is not None:
                (out / "scheduler.txt").write_text(scheduler)
            shared = self._context.Array("d", [0.0, total, 0.0, math.nan, math.nan, 0.0], lock=False)
            process = self._context.Process(target=_study_main, args=(text, str(out), shared, os.getpid(), scheduler),
                                            name=f"hmcl-study-{study_id}", daemon=False)
            process.start()
            self._running = _Running(study_id, process, shared)
        return self.get(study_id)

    def _directory(self, study_id: str) -> Path:
        out = self.root / study_id
        if Path(study_id).name != study_id or not (out / "study.yaml").is_file():
            raise KeyError(f"no study '{study_id}'")
        return out

    def get(self, study_id: str) -> dict:
        """{id, name, kind, design, parameters (names), state, members, completed, progress (while running), scheduler, started_utc,
        summary (once ended), error (why it failed, when known)}; KeyError if unknown."""
        out = self._directory(study_id)
        study, _ = parse_study((out / "study.yaml").read_text(), "study.yaml")
        summary_path = out / "summary.json"
        summary = json.loads(summary_path.read_text()) if summary_path.exists() else None
        running = self._running if self._running is not None and self._running.study_id == study_id else None
        progress = None
        if running is not None and running.process.is_alive():
            progress = _progress(running.progress)
            state, completed = "running", progress["done"]
        elif summary is not None:
            state, completed = ("cancelled" if summary["cancelled"] else "done"), summary["completed"]
        else:
            state, completed = "failed", 0
        started = datetime.strptime(study_id.split("-")[0], "%Y%m%dT%H%M%SZ").replace(tzinfo=timezone.utc)
        error = out / "error.txt"
        scheduler = out / "scheduler.txt"
        return {"id": study_id, "name": study.name, "kind": study.kind, "design": study.design.kind,
                "parameters": list(study.parameters), "state": state,
                "members": member_count(study), "completed": completed, "progress": progress,
                "scheduler": scheduler.read_text() if scheduler.exists() else "local",
                "started_utc": started.isoformat(), "summary": summary,
                "error": error.read_text() if state == "failed" and error.exists() else None}

    def list(self) -> list[dict]:
        """Every study in the directory, newest first."""
        if not self.root.is_dir():
            return []
        ids = sorted((p.name for p in self.root.iterdir() if (p / "study.yaml").is_file()), reverse=True)
        return [self.get(i) for i in ids]

    def members_file(self, study_id: str) -> Path | None:
        """The study's Parquet rows (None before the first batch is written); KeyError if unknown."""
        path = self._directory(study_id) / "members.parquet"
        return path if path.exists() else None

    def cancel(self, study_id: str) -> dict:
        """Ask a running study to stop (its finished rows are kept); KeyError if unknown."""
        self._directory(study_id)
        with self._lock:
            running = self._running
            if running is not None and running.study_id == study_id and running.process.is_alive():
                os.kill(running.process.pid, signal.SIGINT)
        return self.get(study_id)

    def close(self, timeout_s: float = 10.0) -> None:
        """Cancel a running study and wait for it to write its summary."""
        running = self._running
        if running is not None and running.process.is_alive():
            os.kill(running.process.pid, signal.SIGINT)
            running.process.join(timeout_s)
            if running.process.is_alive():
                running.process.kill()
