"""Studies started through the API: one at a time, each in a process of its own, its files in the data directory.

A study runs `studies.runner.run_study` in a spawned process at the lowest CPU priority (nice 19: a paced run's
engine and the server come first on a two-core machine) with its workers inheriting it. Its directory
`<data>/studies/<id>/` holds the study text (`study.yaml`), the rows (`members.parquet`) and, once it ended, the
summary (`summary.json`); members done so far are counted in shared memory for the progress. Cancelling sends
the process SIGINT: the runner keeps every finished row and writes the summary with `cancelled`. A study's state
is read from its directory, so the list survives a restart: running (its process lives), done, cancelled, or
failed (it ended without a summary).
"""

import json
import multiprocessing
import os
import signal
import threading
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from app.runtime.orphan import exit_with_parent
from app.studies.runner import run_study
from app.studies.study import members, parse_study

STUDY_NICENESS = 19
"""CPU niceness of a study's processes (the lowest priority)."""


class StudyBusy(RuntimeError):
    """Another study is running (one at a time)."""


@dataclass
class _Running:
    study_id: str
    process: multiprocessing.process.BaseProcess
    done: object
    """multiprocessing.Value: members finished."""
    total: int


def _study_main(text: str, out_dir: str, done, parent_pid: int) -> None:
    """Entry point of a study's process: lowest priority, then run_study with its progress in `done`."""
    exit_with_parent(parent_pid)
    os.nice(STUDY_NICENESS)
    study, protocol = parse_study(text, "study.yaml")

    def progress(finished: int, total: int) -> None:
        done.value = finished

    run_study(study, protocol, out_dir, progress=progress)


class StudyJobs:
    """The API's studies (module docstring) under root (`<data>/studies`)."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self._lock = threading.Lock()
        self._running: _Running | None = None
        self._context = multiprocessing.get_context("spawn")

    def start(self, text: str) -> dict:
        """Validate the study text (ProtocolError naming line and field) and start it; StudyBusy if one runs."""
        study, _ = parse_study(text, "study.yaml")
        total = len(members(study))
        with self._lock:
            if self._running is not None and self._running.process.is_alive():
                raise StudyBusy(f"study {self._running.study_id} is running (one at a time; cancel it or wait)")
            study_id = f"{datetime.now(timezone.utc):%Y%m%dT%H%M%SZ}-{os.urandom(3).hex()}"
            out = self.root / study_id
            out.mkdir(parents=True)
            (out / "study.yaml").write_text(text)
            done = self._context.Value("i", 0, lock=False)
            process = self._context.Process(target=_study_main, args=(text, str(out), done, os.getpid()),
                                            name=f"hmcl-study-{study_id}", daemon=False)
            process.start()
            self._running = _Running(study_id, process, done, total)
        return self.get(study_id)

    def _directory(self, study_id: str) -> Path:
        out = self.root / study_id
        if Path(study_id).name != study_id or not (out / "study.yaml").is_file():
            raise KeyError(f"no study '{study_id}'")
        return out

    def get(self, study_id: str) -> dict:
        """{id, name, kind, state, members, completed, started_utc, summary (once ended)}; KeyError if unknown."""
        out = self._directory(study_id)
        study, _ = parse_study((out / "study.yaml").read_text(), "study.yaml")
        summary_path = out / "summary.json"
        summary = json.loads(summary_path.read_text()) if summary_path.exists() else None
        running = self._running if self._running is not None and self._running.study_id == study_id else None
        if running is not None and running.process.is_alive():
            state, completed = "running", running.done.value
        elif summary is not None:
            state, completed = ("cancelled" if summary["cancelled"] else "done"), summary["completed"]
        else:
            state, completed = "failed", 0
        started = datetime.strptime(study_id.split("-")[0], "%Y%m%dT%H%M%SZ").replace(tzinfo=timezone.utc)
        return {"id": study_id, "name": study.name, "kind": study.kind, "state": state,
                "members": len(members(study)), "completed": completed, "started_utc": started.isoformat(),
                "summary": summary}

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
