"""The audit log of every write request, bounded: no request waits for it, and no flood fills the disk with it.

`AuditLog` (ASGI middleware) notes every POST, PUT, PATCH and DELETE with the token (or none),
method, path and final status when the response starts, and hands the note to the `AuditWriter`
thread: the response never waits for the database and never fails because of it (a full disk costs
audit rows, counted in `AuditWriter.failed` and logged, never an E-stop answer).

Bounds (a flood of anonymous requests must not grow the data directory, issue 15):
- a request with no valid token (401) or a role too low (403) is counted, not stored: per flush
  window (AUDIT_FLUSH_S) one row per (method, path, status, token) with its `count`, at most
  AUDIT_COUNTED_KEYS such rows, the rest under the path COUNTED_OVERFLOW_PATH;
- a stored path is cut to AUDIT_PATH_CHARS characters (no body is stored);
- the table keeps the newest AUDIT_MAX_ROWS rows (app/store/api_db.py `prune_audit`);
- at most AUDIT_QUEUE notes wait for the writer; beyond, they are counted in `dropped`.
"""

import logging
import queue
import sqlite3
import threading
from collections import Counter

from starlette.requests import HTTPConnection

from app.api.auth import AUDIT_KEY, Principal, token_from
from app.store.api_db import ApiStore

WRITE_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})
AUDIT_PATH_CHARS = 200
"""Longest path stored, characters (longer ones are cut and end in '…')."""
AUDIT_FLUSH_S = 5.0
"""How often the counted (401/403) requests are written, s."""
AUDIT_COUNTED_KEYS = 64
"""Most counted rows one flush window writes."""
COUNTED_OVERFLOW_PATH = "(other paths)"
AUDIT_MAX_ROWS = 100_000
"""Rows the audit table keeps (about 15 MB); older ones are deleted."""
AUDIT_QUEUE = 10_000
"""Notes waiting for the writer at most."""
PRUNE_EVERY = 1000
"""Rows written between two retention passes."""
COUNTED_STATUSES = frozenset({401, 403})

_log = logging.getLogger("hmcl.api")


def _cut(path: str) -> str:
    return path if len(path) <= AUDIT_PATH_CHARS else path[:AUDIT_PATH_CHARS - 1] + "…"


class AuditWriter:
    """The thread that writes audit notes to the store (module docstring); started on the first note."""

    def __init__(self, store: ApiStore) -> None:
        self.store = store
        self._notes: queue.Queue = queue.Queue(AUDIT_QUEUE)
        self._thread: threading.Thread | None = None
        self._start_lock = threading.Lock()
        self._counted: Counter = Counter()
        self._since_prune = 0
        self.dropped = 0
        """Notes refused because the queue was full."""
        self.failed = 0
        """Rows that could not be written (the database refused: disk full, I/O error)."""

    def record(self, scope: dict, principal: Principal | None, status: int) -> None:
        """Queue one write request's note; never blocks, never raises."""
        client = scope.get("client")
        note = (scope.get("headers", ()), principal, scope["method"], _cut(scope["path"]), status,
                f"{client[0]}:{client[1]}" if client else None)
        try:
            self._notes.put_nowait(note)
        except queue.Full:
            self.dropped += 1
            return
        if self._thread is None:
            with self._start_lock:
                if self._thread is None:
                    self._thread = threading.Thread(target=self._run, name="hmcl-audit", daemon=True)
                    self._thread.start()

    def flush(self, timeout: float = 10.0) -> None:
        """Block until every note queued so far, counted ones too, is written (or failed)."""
        if self._thread is None:
            return
        done = threading.Event()
        try:
            self._notes.put(done, timeout=timeout)
        except queue.Full:
            return
        done.wait(timeout)

    def close(self) -> None:
        """Write what is queued and end the thread."""
        if self._thread is not None:
            self._notes.put(None)
            self._thread.join(10.0)
            self._thread = None

    def _run(self) -> None:
        while True:
            try:
                note = self._notes.get(timeout=AUDIT_FLUSH_S)
            except queue.Empty:
                self._write_counted()
                continue
            if note is None or isinstance(note, threading.Event):
                self._write_counted()
                if note is None:
                    return
                note.set()
                continue
            self._write(note)

    def _write(self, note: tuple) -> None:
        headers, principal, method, path, status, client = note
        try:
            if principal is None and status not in COUNTED_STATUSES:  # refused before a route looked (413, 422)
                token = token_from(HTTPConnection({"type": "http", "headers": headers, "query_string": b""}))
                info = self.store.token_for(token) if token else None
                principal = Principal(info.id, info.role, info.label) if info else None
            if principal is None or status in COUNTED_STATUSES:
                key = (method, path, status, principal and principal.token_id, principal and principal.role)
                if key not in self._counted and len(self._counted) >= AUDIT_COUNTED_KEYS:
                    key = (method, COUNTED_OVERFLOW_PATH, status, None, None)
                self._counted[key] += 1
                return
            self.store.audit(token_id=principal.token_id, role=principal.role, method=method, path=path,
                             status=status, client=client)
            self._wrote(1)
        except sqlite3.Error as error:
            self._failed(1, error)

    def _write_counted(self) -> None:
        counted, self._counted = self._counted, Counter()
        for (method, path, status, token_id, role), count in counted.items():
            try:
                self.store.audit(token_id=token_id, role=role, method=method, path=path, status=status,
                                 client=None, count=count)
                self._wrote(1)
            except sqlite3.Error as error:
                self._failed(count, error)

    def _wrote(self, rows: int) -> None:
        self._since_prune += rows
        if self._since_prune >= PRUNE_EVERY:
            self._since_prune = 0
            self.store.prune_audit(AUDIT_MAX_ROWS)

    def _failed(self, count: int, error: sqlite3.Error) -> None:
        if not self.failed:
            _log.error("audit log: cannot write (%s); requests are served, their audit rows counted as lost", error)
        self.failed += count


class AuditLog:
    """ASGI middleware: every write request's note goes to the AuditWriter with its final status."""

    def __init__(self, app, writer: AuditWriter) -> None:
        self.app, self._writer = app, writer

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope["method"] not in WRITE_METHODS:
            await self.app(scope, receive, send)
            return
        audit = scope[AUDIT_KEY] = {}
        noted = False

        async def audited_send(message):
            nonlocal noted
            if message["type"] == "http.response.start" and not noted:
                noted = True
                self._writer.record(scope, audit.get("principal"), message["status"])
            await send(message)

        try:
            await self.app(scope, receive, audited_send)
        except BaseException:
            if not noted:
                self._writer.record(scope, audit.get("principal"), 500)
            raise
