"""The audit log is bounded: anonymous and rejected writes are counted, paths cut, rows pruned; it never fails
a response, nor makes one wait (app/api/audit.py)."""

import sqlite3
import threading

import httpx
import pytest
from fastapi.testclient import TestClient

from api_support import LiveServer, bearer, open_context
from app.api.app import create_app
from app.api.audit import AUDIT_PATH_CHARS, AuditWriter
from app.api.auth import Principal


def _data_bytes(directory) -> int:
    return sum(p.stat().st_size for p in directory.rglob("*") if p.is_file())


def test_anonymous_flood_is_counted_not_stored(tmp_path):
    """The review's flood: long-path anonymous writes grew the data dir 8 MB in 73 requests (issue 15, item 3)."""
    context, tokens = open_context(tmp_path)
    long_path = "/api/v1/protocols/" + "x" * 20_000 + "/archive"
    with LiveServer(context) as live, httpx.Client(base_url=live.url, timeout=30) as http:
        http.post("/api/v1/protocols/no-such/archive", headers=bearer(tokens["admin"]))
        context.audit.flush()
        before = _data_bytes(tmp_path)
        statuses = []

        def flood(first: int) -> None:  # 16 clients at once: one alone waits ~45 ms an answer on this machine
            with httpx.Client(base_url=live.url, timeout=60) as client:
                statuses.extend(client.post(long_path if i % 2 else f"/api/v1/estop/{i}").status_code
                                for i in range(first, 10_000, 16))

        senders = [threading.Thread(target=flood, args=(first,)) for first in range(16)]
        for sender in senders:
            sender.start()
        for sender in senders:
            sender.join()
        assert len(statuses) == 10_000 and set(statuses) <= {401, 405}
        context.audit.flush()
        grown = _data_bytes(tmp_path) - before
        entries = context.api.audit_log(limit=1000)
    assert grown < 1_000_000, f"10 000 anonymous requests grew the data dir by {grown} bytes"
    counted = [e for e in entries if e.token_id is None]
    assert sum(e.count for e in counted) == 10_000
    assert len(counted) <= 2 * 65  # at most AUDIT_COUNTED_KEYS (+ overflow) rows per flush window
    assert max(len(e.path) for e in entries) <= AUDIT_PATH_CHARS
    context.close()


def test_a_failing_audit_write_fails_no_request(tmp_path):
    """Disk full under the audit table: the write requests (E-stop included) still answer, the loss is counted."""
    context, tokens = open_context(tmp_path)

    def full(**_):
        raise sqlite3.OperationalError("database or disk is full")

    context.api.audit = full
    client = TestClient(create_app(context))
    assert client.post("/api/v1/protocols/no-such/archive", headers=bearer(tokens["admin"])).status_code == 404
    assert client.post("/api/v1/estop", headers=bearer(tokens["viewer"])).status_code == 503  # no engine here
    context.audit.flush()
    assert context.audit.failed == 2
    context.close()


def test_retention_keeps_the_newest_rows(tmp_path):
    context, _ = open_context(tmp_path)
    for i in range(30):
        context.api.audit(token_id=None, role=None, method="POST", path=f"/p/{i}", status=200, client=None)
    assert context.api.prune_audit(10) == 20
    assert [e.path for e in context.api.audit_log(limit=100)] == [f"/p/{i}" for i in range(29, 19, -1)]
    context.close()


@pytest.mark.parametrize("length", [10, 5000])
def test_stored_paths_are_cut(tmp_path, length):
    context, tokens = open_context(tmp_path)
    writer = AuditWriter(context.api)
    principal = context.api.token_for(tokens["admin"])
    writer.record({"method": "POST", "path": "/" + "a" * length, "headers": [], "client": None},
                  Principal(principal.id, principal.role, principal.label), 404)
    writer.close()
    path = context.api.audit_log(limit=1)[0].path
    assert len(path) == min(length + 1, AUDIT_PATH_CHARS)
    context.close()
