"""Run documents (app/engine/execution/documents.py): one JSON form per kind, old records still read, the start document in
the ring's header, one read interface per run (app/runtime/reader.py) that never answers with a neighbour's data."""

import ast
import dataclasses
import json
import sqlite3
import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from api_support import TOLERANT, bearer, open_context
from app.api.app import create_app
from app.engine.execution import documents as D
from app.engine.execution.telemetry import TelemetryBuffer
from app.runtime.manager import RunManager
from app.store.db import _MIGRATIONS, SCHEMA_VERSION, RunStore
from test_runtime import protocol, wait_for_state

ROOT = Path(__file__).resolve().parent.parent

EXAMPLES = {
    D.EventKind.START: D.Start(run_id="r1", source="manager", protocol="partial-91", revision="3", design="sota",
                               controller="mimo", realism={"profile": "default", "seed": 3}, condition="partial",
                               segments=[{"name": "steady", "duration_s": 20.0, "condition": "partial"}],
                               dt_s=0.5e-3, seed=3, driver="sim", paced=True, software_version="0.1.0",
                               signals=[["t_s", "s"], ["sensor_p_lv_Pa", "Pa"]]),
    D.EventKind.STATE: D.State(run_id="r1", t_s=1.5, source="api:ada", old="running", new="stopping",
                               message="stop requested", command_id="a" * 32),
    D.EventKind.PARAMETER: D.Parameter(t_s=2.0, source="api:ada", name="hr_bpm", old=91.0, new=120.0,
                                       command_id="b" * 32),
    D.EventKind.REJECTED: D.Rejected(t_s=2.0, source="api:ada", name="condition", value="healthy",
                                     message="condition 'healthy' is not one of partial, full", command_id="c" * 32),
    D.EventKind.FAULT: D.Fault(t_s=3.0, source="safety", message="E-stop: pressed by viewer", signal=None,
                               command_id="d" * 32),
    D.EventKind.ENGINE_ERROR: D.EngineError(source="engine", message="OSError: no link", phase="setup"),
    D.EventKind.WARNING: D.EngineWarning(t_s=4.0, source="patient", message="LV suction"),
    D.EventKind.ALARM: D.Alarm(t_s=4.0, source="safety", warn_mask=5),
    D.EventKind.ESTOP: D.Estop(run_id="r1", source="viewer fay", command_id="e" * 32),
    D.EventKind.ACKNOWLEDGED: D.Acknowledged(source="operator bob", cause="E-stop: pressed by viewer fay"),
    D.EventKind.REPORT: D.Report(t_s=20.0, source="engine", state="stopped", steps=40000,
                                 timing={"missed_cycles": 0}, trip=None, link={"sent": 1}, scheduling="SCHED_FIFO 50"),
    D.EventKind.METRICS: D.Metrics(t_s=20.0, source="metrics", window={"name": "steady", "start_s": 1.0,
                                                                       "end_s": 20.0, "metrics": {}}),
    D.EventKind.RECORDING: D.Recording(t_s=7.5, source="store", message="recording kept up to 7.500 s"),
    D.EventKind.STOP: D.Stop(run_id="r1", t_s=20.0, source="manager", state="stopped", rows_written=40000,
                             rows_missed=0),
}


@pytest.mark.parametrize("kind", list(D.EventKind))
def test_every_kind_round_trips_through_its_json_form(kind):
    document = EXAMPLES[kind]
    assert type(document) is D.DOCUMENTS[kind] and document.kind is kind
    text = json.dumps(document.to_json())  # the one serialised form: plain JSON
    back = D.from_json(json.loads(text))
    assert back == document and json.loads(text)["kind"] == kind.value
    assert back.for_run("r2").run_id == "r2" and dataclasses.replace(back, run_id=document.run_id) == document


def test_a_bad_document_is_refused_naming_the_kind_or_field():
    with pytest.raises(ValueError, match="kind 'gossip'.*allowed: start, state"):
        D.from_json({"kind": "gossip"})
    with pytest.raises(ValueError, match="parameter document"):
        D.from_json({"kind": "parameter", "t_s": 1.0})  # no name, old, new


def test_command_ids_are_32_hex_digits_and_unique():
    ids = {D.new_command_id() for _ in range(1000)}
    assert len(ids) == 1000 and all(len(i) == 32 and int(i, 16) >= 0 for i in ids)


OLD_EVENTS = (  # (kind, source, t_s, old, new, message, data) as hmcl wrote them before the documents (schema 1)
    ("state", "engine", 0.0, "idle", "running", "run started", None),
    ("parameter", "token:2:web", 4.0, 91.0, 120.0, "hr_bpm", None),
    ("operator", "token:2:web", 5.0, None, None, "hr_bpm 500 bpm is outside the allowed range 30-220 bpm", None),
    ("alarm", "patient", 6.0, None, None, "LV suction: the pump inlet is obstructed", None),
    ("operator", "viewer fay", None, None, None, "E-stop pressed by viewer fay", None),
    ("fault", "safety", 7.25, None, None, "E-stop: pressed by viewer fay", {"signal": None}),
    ("state", "safety", 7.25, "running", "faulted", "E-stop: pressed by viewer fay",
     {"fault_cause": "E-stop: pressed by viewer fay"}),
    ("timing", "engine", 7.25, None, None, "14500 steps", {"missed_cycles": 0, "steps": 14480}),
    ("recording", "metrics", 7.25, None, None, "metrics steady", {"name": "steady", "start_s": 1.0, "end_s": 7.25,
                                                                  "metrics": None}),
    ("recording", "recorder", 7.25, None, None, "14500 rows written, 0 missed", {"rows_written": 14500}),
    ("operator", "operator bob", None, None, None, "fault acknowledged: E-stop: pressed by viewer fay", None),
)


def _schema_1_database(path: Path) -> str:
    """A run database as hmcl wrote it before the documents (user_version 1), with one run and its old events."""
    conn = sqlite3.connect(path)
    conn.executescript(_MIGRATIONS[0] + "PRAGMA user_version=1;")
    run_id = "20261217T101500Z-0a1b2c"
    conn.execute("INSERT INTO runs VALUES (?, 'faulted', 'partial-91', '1', 'x', ?, ?, 'atraumatic', 'sim', '0.1.0',"
                 " 'token:2:web', '2026-12-17T10:15:00.000+00:00', '2026-12-17T10:15:01.000+00:00',"
                 " '2026-12-17T10:15:09.000+00:00', 'E-stop: pressed by viewer fay', 1, 'gone')",
                 (run_id, (ROOT / "protocols" / "partial-91.yaml").read_text(),
                  json.dumps({"controller": "mimo", "seed": 3, "paced": True, "dt_s": 0.5e-3})))
    for kind, source, t_s, old, new, message, data in OLD_EVENTS:
        conn.execute("INSERT INTO events (run_id, t_s, wall_utc, kind, source, old_json, new_json, message, data_json)"
                     " VALUES (?, ?, '2026-12-17T10:15:05.000+00:00', ?, ?, ?, ?, ?, ?)",
                     (run_id, t_s, kind, source, None if old is None else json.dumps(old),
                      None if new is None else json.dumps(new), message, None if data is None else json.dumps(data)))
    conn.commit()
    conn.close()
    return run_id


def test_events_recorded_by_an_earlier_version_are_migrated_and_read_as_documents(tmp_path):
    run_id = _schema_1_database(tmp_path / "runs.sqlite")
    with RunStore(tmp_path / "runs.sqlite") as store:
        events = store.events(run_id)
        record = store.run(run_id)
        rejected = store.events(run_id, kind="rejected")
    assert SCHEMA_VERSION == 2 and record.start is None
    assert [e.kind for e in events] == ["state", "parameter", "rejected", "warning", "estop", "fault", "state",
                                        "report", "metrics", "recording", "acknowledged"]
    assert [type(e.document) for e in events] == [
        D.State, D.Parameter, D.Rejected, D.EngineWarning, D.Estop, D.Fault, D.State, D.Report, D.Metrics,
        D.Recording, D.Acknowledged]
    assert events[1].document == D.Parameter(run_id=run_id, t_s=4.0, source="token:2:web", name="hr_bpm", old=91.0,
                                             new=120.0)
    assert "outside the allowed range" in rejected[0].document.message and rejected[0].command_id is None
    assert events[6].document.fault_cause == "E-stop: pressed by viewer fay"
    assert events[7].document.timing == {"missed_cycles": 0, "steps": 14480} and events[7].document.steps == 14500
    assert events[8].document.window["name"] == "steady"
    assert events[10].document.cause == "E-stop: pressed by viewer fay"


def test_a_run_recorded_yesterday_still_opens_through_the_api(tmp_path):
    run_id = _schema_1_database(tmp_path / "hmcl.sqlite")
    context, tokens = open_context(tmp_path)
    with TestClient(create_app(context)) as client:
        detail = client.get(f"/api/v1/runs/{run_id}", headers=bearer(tokens["viewer"]))
        events = client.get(f"/api/v1/runs/{run_id}/events", headers=bearer(tokens["viewer"]))
        estops = client.get(f"/api/v1/runs/{run_id}/events?kind=estop", headers=bearer(tokens["viewer"]))
    assert detail.status_code == 200 and events.status_code == 200, (detail.text, events.text)
    body = detail.json()
    assert body["timing"] == {"missed_cycles": 0, "steps": 14480}  # the old "timing" row, now the report's
    assert body["start"]["design"] == "atraumatic" and body["start"]["protocol"] == "partial-91"
    assert body["start"]["segments"][0]["name"] and body["start"]["signals"] == []  # no recording kept here
    assert [e["kind"] for e in events.json()][2:5] == ["rejected", "warning", "estop"]
    assert [e["message"] for e in estops.json()] == ["E-stop pressed by viewer fay"]
    context.close()


def test_the_start_document_travels_in_the_rings_header(tmp_path):
    start = EXAMPLES[D.EventKind.START].to_json()
    signals = [("t_s", "s"), ("sensor_p_lv_Pa", "Pa")]
    with TelemetryBuffer(signals, 16, shared=True, start=start) as ring:
        other = TelemetryBuffer.attach(ring.name)
        assert other.start == start and other.signals == tuple(signals) and other.start["design"] == "sota"
        other.close()
    with TelemetryBuffer(signals, 16) as bare:
        assert bare.start is None


def test_nothing_outside_the_run_manager_touches_its_active_run():
    """The manager's active run is private (`_active`); everything else reads a run through `reader()`."""
    offenders = []
    for path in (*ROOT.glob("app/**/*.py"), *ROOT.glob("tests/*.py"), *ROOT.glob("benchmarks/*.py")):
        if path == ROOT / "app" / "runtime" / "manager.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            owner = getattr(node, "value", None)
            owner_name = getattr(owner, "id", None) or getattr(owner, "attr", "")  # manager, run_manager, x.run_manager
            if isinstance(node, ast.Attribute) and node.attr in ("active", "_active") and "manager" in owner_name:
                offenders.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert offenders == []
    assert not hasattr(RunManager, "active") and not hasattr(RunManager, "status")


@pytest.fixture
def manager(tmp_path):
    manager = RunManager(tmp_path, policy=TOLERANT)
    yield manager
    manager.close()


def test_a_reader_answers_for_its_run_only_never_a_neighbours(manager):
    """Issue 16: after run A ended and while B starts, nothing of A may show under B's id, nor B's under A's."""
    run_a = manager.start(protocol(4), paced=False)
    assert manager.wait(run_a, 120)
    last_reader = manager.reader()  # bound to A, the run started last
    a_beats, a_status = manager.reader(run_a).beats(), manager.reader(run_a).status()
    assert a_beats and a_status["latest_beat"] == a_beats[-1] and a_status["run_id"] == run_a
    run_b = manager.start(protocol(30), paced=True)
    reader_b, reader_a = manager.reader(run_b), manager.reader(run_a)
    assert reader_b.status()["run_id"] == run_b and reader_b.status()["latest_beat"] is None  # cleared at start
    assert reader_b.start.run_id == run_b and reader_a.start.run_id == run_a
    wait_for_state(manager, {"running"})
    deadline = time.monotonic() + 60
    while reader_b.status()["latest_beat"] is None:  # B's own first beat (91 bpm: about 1.3 s in)
        assert time.monotonic() < deadline
        time.sleep(0.05)
    b_beat = reader_b.status()["latest_beat"]
    assert b_beat["beat"] == 1 and b_beat != a_status["latest_beat"]
    assert reader_b.beats()[0]["beat"] == 1 and a_beats[-1]["beat"] > 1  # B's own count, not A's continued
    assert reader_a.status()["latest_beat"] is None and reader_a.status()["state"] == "stopped"
    assert reader_a.telemetry_since(None) is None and reader_a.live_state() is None and not reader_a.active
    assert reader_a.beats() == a_beats  # from A's recording, not B's accumulator
    assert last_reader.run_id == run_a and last_reader.status()["latest_beat"] == a_status["latest_beat"]
    view = reader_b.telemetry_since(None)
    assert view.run_id == run_b and manager.reader().run_id == run_b
    assert [e.kind for e in reader_a.events_since()] == [e.kind for e in manager.store.events(run_a)]
    assert all(e.run_id == run_b for e in reader_b.events_since())
    manager.abort("test")
    assert reader_b.wait(60)


def test_the_openapi_document_gives_every_command_answer_its_id(tmp_path):
    context, _ = open_context(tmp_path)
    schema = create_app(context).openapi()
    components = schema["components"]["schemas"]
    for model in ("RunChanges", "RunCommand", "EstopAccepted"):
        assert "command_id" in components[model]["required"], model
    paths = schema["paths"]
    answers = {("patch", "/api/v1/runs/{run_id}"): "RunChanges", ("post", "/api/v1/estop"): "EstopAccepted",
               ("post", "/api/v1/runs/{run_id}/stop"): "RunCommand", ("post", "/api/v1/runs/{run_id}/abort"): "RunCommand"}
    for (method, path), model in answers.items():
        ok = next(v for k, v in paths[path][method]["responses"].items() if k.startswith("2"))
        assert ok["content"]["application/json"]["schema"]["$ref"].endswith(f"/{model}"), (method, path)
    kinds = components["EventOut"]["properties"]["kind"]["enum"]
    assert kinds == [kind.value for kind in D.EventKind]
    context.close()
