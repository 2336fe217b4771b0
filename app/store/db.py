"""Run records and their events in SQLite (WAL mode), the embedded default store.

A run row holds everything needed to reproduce the run: the protocol (name, revision, full text and
its SHA-256), every setting as JSON, rig design, driver, software version (`app.__version__`),
operator, created/started/ended times (UTC, ISO 8601), the fault cause and the run's start document. Events are
the run's log, one typed document each (app/engine/execution/documents.py): run time t_s, wall time, kind, source,
old -> new (JSON values), a message for people, and the document's JSON (format 2). Rows written before
the documents (format 1, kinds renamed by migration 2) are read back through `documents.from_legacy`.

The schema is versioned with `PRAGMA user_version`; opening a file migrates it step by step and
refuses one written by a newer version. Opening also recovers from crashes: a run left idle,
running or stopping by a process that no longer exists is marked aborted, with an event saying so.
A run's owner is the process that created it or set it running, identified by pid and start time
so that a reused pid is not mistaken for it; a run whose owner still lives is left alone, so the web
server and the engine process can both open the same file.

Thread use: one connection per thread (made on first use), one writer thread plus any number of
readers; WAL lets readers run while the writer commits. synchronous=NORMAL: a committed transaction
survives a crash of the process; a power cut may lose the last ones, never the file's consistency.
The engine thread itself must not call this (disk I/O): it hands events to a writer thread.
"""

import hashlib
import json
import os
import secrets
import sqlite3
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from app import __version__
from app.engine.execution.documents import EventKind, RunEvent, Start, State, from_json, from_legacy
from app.store.sqlite import SqliteFile
from app.engine.execution.run_state import TERMINAL_STATES, RunState, transition

SCHEMA_VERSION = 2
"""Version this code writes; `PRAGMA user_version` of an up-to-date file."""

_MIGRATIONS = (
    """
    CREATE TABLE runs (
        id                TEXT PRIMARY KEY,
        state             TEXT NOT NULL,
        protocol_name     TEXT NOT NULL,
        protocol_revision TEXT NOT NULL,
        protocol_sha256   TEXT NOT NULL,
        protocol_text     TEXT NOT NULL,
        settings_json     TEXT NOT NULL,
        rig_design        TEXT NOT NULL,
        driver            TEXT NOT NULL,
        software_version  TEXT NOT NULL,
        operator          TEXT NOT NULL,
        created_utc       TEXT NOT NULL,
        started_utc       TEXT,
        ended_utc         TEXT,
        fault_cause       TEXT,
        owner_pid         INTEGER NOT NULL,
        owner_token       TEXT NOT NULL
    );
    CREATE INDEX runs_by_state ON runs(state);
    CREATE TABLE events (
        id        INTEGER PRIMARY KEY AUTOINCREMENT,
        run_id    TEXT NOT NULL REFERENCES runs(id),
        t_s       REAL,
        wall_utc  TEXT NOT NULL,
        kind      TEXT NOT NULL,
        source    TEXT NOT NULL,
        old_json  TEXT,
        new_json  TEXT,
        message   TEXT NOT NULL,
        data_json TEXT
    );
    CREATE INDEX events_by_run ON events(run_id, id);
    """,
    # 2: typed run documents (app/engine/execution/documents.py). One name for one thing: the engine's refusals, the E-stop
    # and acknowledgements were all "operator", its final report "timing", its warnings "alarm".
    """
    ALTER TABLE runs ADD COLUMN start_json TEXT;
    ALTER TABLE events ADD COLUMN format INTEGER NOT NULL DEFAULT 1;
    UPDATE events SET kind='report' WHERE kind='timing';
    UPDATE events SET kind='warning' WHERE kind='alarm';
    UPDATE events SET kind='estop' WHERE kind='operator' AND message LIKE 'E-stop pressed by%';
    UPDATE events SET kind='acknowledged' WHERE kind='operator'
        AND (message LIKE 'fault acknowledged%' OR message='nothing to acknowledge');
    UPDATE events SET kind='rejected' WHERE kind='operator';
    UPDATE events SET kind='metrics' WHERE kind='recording' AND message LIKE 'metrics %';
    """,
)
"""_MIGRATIONS[i] takes a file from user_version i to i + 1."""

EVENT_KINDS = frozenset(kind.value for kind in EventKind)
"""Kinds of event a run's log accepts (documents.EventKind)."""
DOCUMENT_FORMAT = 2
"""events.format of a row whose data_json is its document's JSON (1: written before the documents)."""

_RUN_COLUMNS = ("id", "state", "protocol_name", "protocol_revision", "protocol_sha256", "protocol_text",
                "settings_json", "rig_design", "driver", "software_version", "operator", "created_utc",
                "started_utc", "ended_utc", "fault_cause", "start_json")


@dataclass(frozen=True)
class RunRecord:
    """One run as stored; times are UTC ISO 8601 strings (None until they happen)."""

    id: str
    state: RunState
    protocol_name: str
    protocol_revision: str
    protocol_sha256: str
    protocol_text: str
    settings: dict
    rig_design: str
    driver: str
    software_version: str
    operator: str
    created_utc: str
    started_utc: str | None
    ended_utc: str | None
    fault_cause: str | None
    start: Start | None
    """The run's start document (None for a run recorded before them: see `start_document`)."""


@dataclass(frozen=True)
class Event:
    """One entry of a run's log: its row (old, new and data as JSON values) and its typed document."""

    id: int
    run_id: str
    t_s: float | None
    wall_utc: str
    kind: str
    source: str
    old: object
    new: object
    message: str
    data: object
    document: RunEvent

    @property
    def command_id(self) -> str | None:
        """The command this event answers (parameter, rejected, fault, state, estop), if any."""
        return getattr(self.document, "command_id", None)


def utc_now() -> str:
    """Current UTC time, ISO 8601 with milliseconds and offset (2026-12-13T14:15:04.123+00:00)."""
    return _utc_text(datetime.now(timezone.utc))


def _utc_text(moment: datetime) -> str:
    """An aware datetime as the stored UTC text (2026-12-13T14:15:04.123+00:00), which sorts as time does."""
    return moment.astimezone(timezone.utc).isoformat(timespec="milliseconds")


def _boot_id() -> str:
    """This boot's id (Linux), so that a process token never matches across a reboot."""
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return "no-boot-id"


def process_token(pid: int) -> str | None:
    """Identity of a live process (boot, pid, start time), or None if no such process runs."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return None
    except OSError:  # no /proc: fall back to the pid alone
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return None
        except PermissionError:
            pass
        return f"pid:{pid}"
    fields = stat.rsplit(")", 1)[1].split()  # fields 3.. of proc(5); the name may hold spaces
    if fields[0] in ("Z", "X"):
        return None
    return f"{_boot_id()}:{pid}:{fields[19]}"


def _this_process() -> tuple[int, str]:
    """(pid, process token) of the calling process: the owner of the runs it creates or runs."""
    return os.getpid(), process_token(os.getpid())


class RunStore(SqliteFile):
    """The run database at `path` (created if missing), migrated and recovered on open."""

    def __init__(self, path: str | os.PathLike, known_faults: dict[str, str] | None = None) -> None:
        """known_faults: run id -> the fault that ended it, kept elsewhere (app/runtime/fault_latch.py) when this
        file could not be written: recovery marks such a run faulted with that cause, not aborted."""
        super().__init__(path)
        conn = self._conn()
        self._migrate(conn)
        self.recovered = self._recover(conn, known_faults or {})
        """Ids of the runs this open marked aborted (or faulted) because their process had died."""

    def _migrate(self, conn: sqlite3.Connection) -> None:
        """Apply the migrations this file lacks, each in its own transaction."""
        version = conn.execute("PRAGMA user_version").fetchone()[0]
        if version > SCHEMA_VERSION:
            raise RuntimeError(f"run database {self.path} has schema version {version}; this hmcl "
                               f"{__version__} reads up to {SCHEMA_VERSION}")
        for target in range(version + 1, SCHEMA_VERSION + 1):
            conn.execute("BEGIN IMMEDIATE")
            try:
                if conn.execute("PRAGMA user_version").fetchone()[0] == target - 1:
                    for statement in _MIGRATIONS[target - 1].split(";"):
                        if statement.strip():
                            conn.execute(statement)
                    conn.execute(f"PRAGMA user_version={target}")
                conn.execute("COMMIT")
            except BaseException:
                conn.execute("ROLLBACK")
                raise

    def _recover(self, conn: sqlite3.Connection, known_faults: dict[str, str]) -> tuple[str, ...]:
        """Mark aborted every non-terminal run whose owner process no longer exists (faulted if its fault is known)."""
        open_states = [s.value for s in RunState if s not in TERMINAL_STATES]
        marks = ",".join("?" * len(open_states))
        recovered = []
        conn.execute("BEGIN IMMEDIATE")
        try:
            rows = conn.execute(f"SELECT id, state, owner_pid, owner_token FROM runs WHERE state IN ({marks})",
                                open_states)
            for run_id, state, pid, token in rows.fetchall():
                if process_token(pid) == token:
                    continue
                ended = f"the process running it (pid {pid}) ended while the run was {state}"
                target, cause = ((RunState.FAULTED, known_faults[run_id]) if run_id in known_faults
                                 else (RunState.ABORTED, ended))
                conn.execute("UPDATE runs SET state=?, ended_utc=?, fault_cause=? WHERE id=?",
                             (target.value, utc_now(), cause, run_id))
                self._insert_event(conn, run_id, State(source="store", old=state, new=target.value,
                                                       message=f"marked {target.value} on reopening the store: {cause}"
                                                       + (f" ({ended})" if target is RunState.FAULTED else "")))
                recovered.append(run_id)
            conn.execute("COMMIT")
        except BaseException:
            conn.execute("ROLLBACK")
            raise
        return tuple(recovered)

    @staticmethod
    def _insert_event(conn, run_id: str, event: RunEvent) -> int:
        if not isinstance(event, RunEvent) or event.kind is EventKind.START:
            raise ValueError(f"an event is a run document other than start (documents.py), not {event!r}")
        old, new = getattr(event, "old", None), getattr(event, "new", getattr(event, "value", None))
        cursor = conn.execute(
            "INSERT INTO events (run_id, t_s, wall_utc, kind, source, old_json, new_json, message, data_json, format)"
            " VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (run_id, event.t_s, utc_now(), event.kind.value, event.source, None if old is None else json.dumps(old),
             None if new is None else json.dumps(new), event.text, json.dumps(event.for_run(run_id).to_json()),
             DOCUMENT_FORMAT))
        return cursor.lastrowid

    @staticmethod
    def new_run_id() -> str:
        """A run id: UTC time + random suffix (20261213T151504Z-3fa2c1)."""
        return f"{datetime.now(timezone.utc):%Y%m%dT%H%M%SZ}-{secrets.token_hex(3)}"

    def create_run(self, *, protocol_name: str, protocol_revision: str, protocol_text: str, settings: dict,
                   rig_design: str, driver: str, operator: str, start: Start | None = None) -> str:
        """Record a new run in state idle, owned by this process; return its id (start.run_id if given, else new).

        settings must be JSON-serialisable (a pydantic model's `model_dump(mode="json")`).
        """
        now = datetime.now(timezone.utc)
        run_id = start.run_id if start is not None and start.run_id else self.new_run_id()
        values = (run_id, RunState.IDLE.value, protocol_name, protocol_revision,
                  hashlib.sha256(protocol_text.encode()).hexdigest(), protocol_text,
                  json.dumps(settings, sort_keys=True), rig_design, driver, __version__, operator,
                  _utc_text(now), None, None, None,
                  None if start is None else json.dumps(start.for_run(run_id).to_json()), *_this_process())
        self._conn().execute(f"INSERT INTO runs ({', '.join(_RUN_COLUMNS)}, owner_pid, owner_token) VALUES "
                             f"({', '.join('?' * len(values))})", values)
        return run_id

    def set_state(self, run_id: str, state: RunState | str, *, source: str, t_s: float | None = None,
                  message: str = "", fault_cause: str | None = None, command_id: str | None = None) -> None:
        """Move a run to `state` (IllegalTransition if the state machine forbids it) and log a state event.

        Entering running stamps started_utc and makes this process the owner; a terminal state stamps
        ended_utc; fault_cause, if given, is stored with the run.
        """
        target = RunState(state)
        conn = self._conn()
        conn.execute("BEGIN IMMEDIATE")
        try:
            row = conn.execute("SELECT state FROM runs WHERE id=?", (run_id,)).fetchone()
            if row is None:
                raise KeyError(f"no run {run_id!r}")
            current = RunState(row[0])
            transition(current, target)
            now = utc_now()
            conn.execute(
                "UPDATE runs SET state=?, started_utc=COALESCE(?, started_utc), ended_utc=COALESCE(?, ended_utc),"
                " fault_cause=COALESCE(?, fault_cause), owner_pid=COALESCE(?, owner_pid),"
                " owner_token=COALESCE(?, owner_token) WHERE id=?",
                (target.value, now if target is RunState.RUNNING else None,
                 now if target in TERMINAL_STATES else None, fault_cause,
                 *(_this_process() if target is RunState.RUNNING else (None, None)), run_id))
            self._insert_event(conn, run_id, State(t_s=t_s, source=source, old=current.value, new=target.value,
                                                   message=message, command_id=command_id, fault_cause=fault_cause))
            conn.execute("COMMIT")
        except BaseException:
            conn.execute("ROLLBACK")
            raise

    def log_event(self, run_id: str, event: RunEvent) -> int:
        """Append a run document (any kind but start, JSON-serialisable fields); return its id."""
        return self._insert_event(self._conn(), run_id, event)

    def run(self, run_id: str) -> RunRecord:
        """The run with this id (KeyError if none)."""
        row = self._conn().execute(f"SELECT {', '.join(_RUN_COLUMNS)} FROM runs WHERE id=?", (run_id,)).fetchone()
        if row is None:
            raise KeyError(f"no run {run_id!r}")
        return _run_record(row)

    def runs(self, *, state: RunState | str | None = None, protocol: str | None = None,
             created_from: datetime | None = None, created_to: datetime | None = None,
             limit: int = 100) -> list[RunRecord]:
        """The newest runs first, optionally only those in one state, of one protocol (by name), or created
        within [created_from, created_to] (aware datetimes; compared in UTC)."""
        conditions, args = [], []
        for clause, value in (("state=?", None if state is None else RunState(state).value),
                              ("protocol_name=?", protocol),
                              ("created_utc>=?", None if created_from is None else _utc_text(created_from)),
                              ("created_utc<=?", None if created_to is None else _utc_text(created_to))):
            if value is not None:
                conditions.append(clause)
                args.append(value)
        where = f"WHERE {' AND '.join(conditions)}" if conditions else ""
        rows = self._conn().execute(f"SELECT {', '.join(_RUN_COLUMNS)} FROM runs {where} "
                                    "ORDER BY created_utc DESC, id DESC LIMIT ?", (*args, limit))
        return [_run_record(row) for row in rows.fetchall()]

    def events(self, run_id: str, *, kind: str | None = None, after_id: int = 0) -> list[Event]:
        """A run's events in the order they were logged (those with id > after_id), optionally of one kind."""
        where, args = ("AND kind=?", (kind,)) if kind is not None else ("", ())
        rows = self._conn().execute(
            "SELECT id, run_id, t_s, wall_utc, kind, source, old_json, new_json, message, data_json, format FROM events"
            f" WHERE run_id=? AND id>? {where} ORDER BY id", (run_id, after_id, *args))
        return [_event(row) for row in rows.fetchall()]

    def __enter__(self) -> "RunStore":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _event(row) -> Event:
    """An events row (the columns events() selects) as an Event with its document."""
    event_id, run_id, t_s, wall_utc, kind, source = row[:6]
    old, new, data = (None if v is None else json.loads(v) for v in (row[6], row[7], row[9]))
    message, row_format = row[8], row[10]
    if row_format >= DOCUMENT_FORMAT:
        document = from_json(data)
    else:
        document = from_legacy(kind, source, t_s, old, new, message, data).for_run(run_id)
    return Event(event_id, run_id, t_s, wall_utc, kind, source, old, new, message, data, document)


def _run_record(row) -> RunRecord:
    values = dict(zip(_RUN_COLUMNS, row))
    values["state"] = RunState(values["state"])
    values["settings"] = json.loads(values.pop("settings_json"))
    start = values.pop("start_json")
    values["start"] = None if start is None else from_json(json.loads(start))
    return RunRecord(**values)
