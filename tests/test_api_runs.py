"""Runs through the REST API against a real uvicorn with the engine process behind it.

In file order on one server: the auth matrix of the run and stream endpoints while idle; a paced run
(409 on a second start, bad live changes 422, a live change logged, the WebSocket stream with
sequence numbers, SSE) ended by a viewer's E-stop (faulted, cause shown, start refused until an
operator acknowledges); a short unpaced run's lifecycle and every export format read back with its
own library and compared with the recording; then a restart of the server on the same data directory.
"""

import io
import json
import threading
import time
from types import SimpleNamespace

import anyio
import h5py
import httpx
import numpy as np
import pyarrow.parquet as pq
import pytest
import scipy.io
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from api_support import PROTOCOLS_DIR, ROLES, LiveServer, bearer
from app.api.auth import WS_SUBPROTOCOL
from app.api.context import AppContext
from app.api.routes.runs import EXPORT_STREAMS, _admitted
from app.client import ApiError, HmclClient
from app.engine.execution.loop import WARMUP_STEPS
from app.engine.execution.timing import OverrunPolicy
from app.runtime.manager import RunManager
from app.store.clinical import clinical_column
from app.store.recording import open_recording

PROTOCOL = """
name: {name}
description: partial support, 91 bpm
rig: atraumatic
controller: {{kind: mimo}}
realism: {{profile: default, seed: 3}}
segments:
  - name: steady
    duration_s: {seconds}
    condition: partial
    hr_bpm: 91
    analysis: {{start_s: 1, end_s: {seconds}}}
"""
SHORT, LONG = "api-short", "api-long"
RANK = {role: i for i, role in enumerate(ROLES)}


def open_server_context(data_dir):
    manager = RunManager(data_dir, policy=OverrunPolicy(max_missed_cycles=10**6))  # timing is test_engine_loop's
    return AppContext.open(data_dir, protocols_dir=PROTOCOLS_DIR, run_manager=manager)


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("runs")


@pytest.fixture(scope="module")
def server(data_dir):
    context = open_server_context(data_dir)
    tokens = {role: context.api.create_token(role, label=f"test {role}")[0] for role in ROLES}
    context.library.create(PROTOCOL.format(name=SHORT, seconds=2), author="test")
    context.library.create(PROTOCOL.format(name=LONG, seconds=30), author="test")
    with LiveServer(context) as live:
        yield live, context, tokens
    if context.api is not None:  # test_restart_keeps_runs_and_data closes it itself
        context.close()


@pytest.fixture(scope="module")
def clients(server):
    live, _, tokens = server
    made = {role: HmclClient(live.url, tokens[role]) for role in ROLES}
    yield made
    for client in made.values():
        client.close()


def ws_url(live, query=""):
    return live.url.replace("http", "ws", 1) + "/api/v1/stream" + query


def wait_for(predicate, timeout_s=60.0, what="condition"):
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


# (method, path, least role, request options); run ids that do not exist answer 404 to a caller with the role.
ENDPOINTS = [
    ("POST", "/api/v1/runs", "operator", {"json": {"protocol": "no-such"}}),
    ("GET", "/api/v1/runs", "viewer", {}),
    ("GET", "/api/v1/runs/no-such", "viewer", {}),
    ("POST", "/api/v1/runs/no-such/stop", "operator", {}),
    ("POST", "/api/v1/runs/no-such/abort", "operator", {}),
    ("PATCH", "/api/v1/runs/no-such", "operator", {"json": {"hr_bpm": 100}}),
    ("GET", "/api/v1/runs/no-such/metrics", "viewer", {}),
    ("GET", "/api/v1/runs/no-such/beats", "viewer", {}),
    ("GET", "/api/v1/runs/no-such/events", "viewer", {}),
    ("GET", "/api/v1/runs/no-such/data", "viewer", {}),
    ("POST", "/api/v1/faults/acknowledge", "operator", {}),
    ("POST", "/api/v1/estop", "viewer", {}),
]


def test_auth_matrix_of_run_endpoints(server):
    live, context, tokens = server
    with httpx.Client(base_url=live.url, timeout=30) as http:
        for method, path, least, options in ENDPOINTS:
            for who in (None, *ROLES):
                response = http.request(method, path, headers=bearer(tokens.get(who)), **options)
                status = response.status_code
                assert status < 500, (method, path, who, response.text)
                if who is None:
                    assert status == 401, (method, path)
                elif RANK[who] < RANK[least]:
                    assert status == 403 and least in response.json()["detail"], (method, path, who)
                else:
                    assert status in (200, 202, 404), (method, path, who, status, response.text)
        http.post("/api/v1/faults/acknowledge", headers=bearer(tokens["operator"]))  # after the E-stops above
    context.audit.flush()  # rejected (401, 403) requests are counted per path at the audit writer's flush
    audited = {(a.method, a.path, a.role) for a in context.api.audit_log(limit=1000)}
    for method, path, _, _ in ENDPOINTS:
        if method != "GET":
            assert {(method, path, None), (method, path, "viewer"), (method, path, "admin")} <= audited, path


def test_auth_of_websocket_and_sse(server):
    live, _, tokens = server
    with pytest.raises(InvalidStatus) as refused:
        connect(ws_url(live), open_timeout=10)
    assert refused.value.response.status_code == 403
    with pytest.raises(InvalidStatus):
        connect(ws_url(live), subprotocols=[WS_SUBPROTOCOL, "bearer.not-a-token"], open_timeout=10)
    for role in ROLES:
        with connect(ws_url(live), subprotocols=[WS_SUBPROTOCOL, f"bearer.{tokens[role]}"], open_timeout=10) as ws:
            assert ws.subprotocol == WS_SUBPROTOCOL
            assert json.loads(ws.recv(timeout=10))["type"] == "idle"
        with pytest.raises(InvalidStatus) as refused:  # a token in the URL is not read
            connect(ws_url(live, f"?token={tokens[role]}"), open_timeout=10)
        assert refused.value.response.status_code == 403
    with httpx.Client(base_url=live.url, timeout=10) as http:
        assert http.get("/api/v1/events").status_code == 401
        assert http.get("/api/v1/events", headers=bearer("wrong")).status_code == 401
        for role in ROLES:
            assert http.get(f"/api/v1/events?token={tokens[role]}").status_code == 401
            with http.stream("GET", "/api/v1/events", headers=bearer(tokens[role])) as response:
                assert response.status_code == 200
                assert response.headers["content-type"].startswith("text/event-stream")
                lines = response.iter_lines()
                assert next(lines) == "event: status"


def read_sse(live, token, until_kind, found):
    """Collect SSE events into `found` until one of kind until_kind arrives (run in a thread)."""
    with httpx.Client(base_url=live.url, timeout=60) as http:
        with http.stream("GET", "/api/v1/events", headers=bearer(token)) as response:
            for line in response.iter_lines():
                if line.startswith("data: "):
                    event = json.loads(line[6:])
                    found.append(event)
                    if event.get("kind") == until_kind:
                        return


def test_paced_run_conflict_live_changes_stream_and_estop(server, clients):
    live, context, tokens = server
    operator, viewer = clients["operator"], clients["viewer"]
    sse_events: list = []
    listener = threading.Thread(target=read_sse, args=(live, tokens["viewer"], "stop", sse_events), daemon=True)
    listener.start()
    wait_for(lambda: sse_events, timeout_s=30, what="the SSE stream's first event")  # subscribed: sees "created"
    run_id = operator.start_run(LONG).run_id
    with pytest.raises(ApiError) as second:
        operator.start_run(SHORT, paced=False)
    assert second.value.status == 409 and run_id in second.value.problem.detail
    wait_for(lambda: viewer.run(run_id).state == "running", what="running")

    for body, field, words in (({"hr_bpm": 250}, "body.hr_bpm", "30 to 220 bpm"),
                               ({"pump_speed_rpm": -5}, "body.pump_speed_rpm", "0 to 9000 rpm"),
                               ({"pressure_pole_rad_s": 5}, "body.pressure_pole_rad_s", "-500 to -10 rad/s"),
                               ({"contractility": 5}, "body.contractility", "0.2 to 2.5 x condition"),
                               ({"systemic_resistance": 0.1}, "body.systemic_resistance", "0.3 to 3 x condition"),
                               ({"condition": "healthy"}, "body.condition", ""),
                               ({"hr_bpm": "fast"}, "body.hr_bpm", ""),
                               ({"hr_bpm": 90, "volume": 1}, "body.volume", "unknown"),
                               ({}, "body", "at least one")):
        response = httpx.patch(f"{live.url}/api/v1/runs/{run_id}", json=body, headers=bearer(tokens["operator"]))
        assert response.status_code == 422, (body, response.text)
        problem = response.json()
        assert problem["errors"][0]["field"] == field and words in problem["errors"][0]["message"], problem
    hr = operator.change(run_id, hr_bpm=100)
    assert hr.requested == {"hr_bpm": 100.0} and len(hr.command_id) == 32
    contractility = operator.change(run_id, contractility=1.2)
    assert contractility.requested == {"contractility": 1.2} and contractility.command_id != hr.command_id
    # a change the API passes on and the engine refuses (no PATCH field of this protocol is one): the manager's path
    refused = context.run_manager.change({"pressure_learning": "maybe"}, "test")

    messages = []
    for message in viewer.stream(signals=["sensor_p_lv_mmHg", "sensor_h_ao_m"], rate_hz=20, sample_hz=100):
        messages.append(message)
        if sum(len(m["t_s"]) for m in messages if m["type"] == "data") >= 50:  # 0.5 s of run time
            break
    start, meta = messages[0], messages[1]
    assert start["type"] == "start" and start["run_id"] == run_id == start["document"]["run_id"]
    assert start["document"]["design"] == "atraumatic" and start["document"]["protocol"] == LONG
    assert ["sensor_p_lv_Pa", "Pa"] in start["document"]["signals"] and ["t_s", "s"] in start["document"]["signals"]
    assert meta["type"] == "meta" and meta["run_id"] == run_id
    assert meta["units"] == {"sensor_p_lv_mmHg": "mmHg", "sensor_h_ao_mm": "mm"}
    data = [m for m in messages if m["type"] == "data"]
    for before, after in zip(data, data[1:]):
        assert after["seq"] == before["next_seq"]
    t = np.concatenate([m["t_s"] for m in data])
    assert len(t) >= 50 and np.allclose(np.diff(t), 0.01) and all(m["missed"] == 0 for m in data)
    assert 5 < np.nanmean(np.concatenate([m["signals"]["sensor_h_ao_mm"] for m in data])) < 100

    detail = viewer.run(run_id)
    assert detail.active and detail.segment == "steady" and detail.elapsed_s > 0
    assert detail.timing["window_s"] > 0 and detail.safety.tripped is False

    estop = viewer.estop()
    assert estop.run_id == run_id and len(estop.command_id) == 32
    final = viewer.wait_for_run(run_id, timeout_s=60)
    assert final.state == "faulted" and "E-stop" in final.fault_cause
    with pytest.raises(ApiError) as latched:
        operator.start_run(SHORT, paced=False)
    assert latched.value.status == 409 and "E-stop" in latched.value.problem.detail
    cleared = operator.acknowledge().cleared
    assert cleared["run_id"] == run_id and "E-stop" in cleared["cause"]

    events = viewer.events(run_id)
    by_id = {e.command_id: e for e in events if e.kind in ("parameter", "rejected")}
    assert (by_id[hr.command_id].kind, by_id[hr.command_id].message, by_id[hr.command_id].new) == \
        ("parameter", "hr_bpm", 100.0)
    assert by_id[contractility.command_id].document["new"] == 1.2
    assert by_id[refused].kind == "rejected" and "not true or false" in by_id[refused].message
    assert any("E-stop" in e.message and "viewer" in e.source for e in events if e.kind == "estop")
    (fault,) = [e for e in events if e.kind == "fault"]
    assert fault.command_id == estop.command_id and "E-stop" in fault.message
    assert [e.kind for e in viewer.events(run_id, after_id=fault.id)] == [e.kind for e in events if e.id > fault.id]
    listener.join(20)
    kinds = [e["kind"] for e in sse_events]
    assert kinds.index("start") < kinds.index("state") and "estop" in kinds and kinds[-1] == "stop"
    started = sse_events[kinds.index("start")]
    assert started["run_id"] == run_id and ["sensor_h_ao_m", "m"] in started["signals"]
    sse_by_id = {e.get("command_id"): e for e in sse_events if e["kind"] in ("parameter", "rejected", "fault")}
    assert sse_by_id[hr.command_id]["kind"] == "parameter" and sse_by_id[refused]["kind"] == "rejected"
    assert sse_by_id[estop.command_id]["kind"] == "fault"
    assert [e["new"] for e in sse_events if e["kind"] == "state"][-1] == "faulted"
    assert sse_events[-1]["state"] == "faulted" and sse_events[-1]["rows_written"] > 0
    seqs = [e["seq"] for e in sse_events if "seq" in e]
    assert seqs == sorted(seqs)


def recorded_clinical(context, run_id, names):
    recording = open_recording(context.recording_dir(run_id))
    units = dict(recording.signals)
    rows = np.concatenate(list(recording.iter_chunks(names)))
    return {clinical_column(n, units[n]).name: clinical_column(n, units[n]).values(rows[:, i])
            for i, n in enumerate(names)}


def test_unpaced_lifecycle_metrics_events_and_every_export_format(server, clients):
    live, context, tokens = server
    operator, viewer = clients["operator"], clients["viewer"]
    response = httpx.post(f"{live.url}/api/v1/runs", json={"protocol": SHORT, "paced": False, "notes": "lifecycle"},
                          headers=bearer(tokens["operator"]))
    assert response.status_code == 202
    run_id = response.json()["run_id"]
    assert response.headers["location"] == f"/api/v1/runs/{run_id}"
    run = viewer.wait_for_run(run_id, timeout_s=120)
    assert run.state == "stopped" and run.settings["notes"] == "lifecycle" and run.settings["paced"] is False
    assert run.timing["steps"] == 4000 - WARMUP_STEPS and run.timing["overrun_fault"] is False
    assert [e.new for e in viewer.events(run_id, kind="state")] == ["running", "stopping", "stopped"]
    assert [r.id for r in viewer.runs(state="stopped", protocol=SHORT)] == [run_id]
    assert viewer.runs(created_from="2999-01-01T00:00:00") == []
    assert {r.protocol_name for r in viewer.runs()} == {SHORT, LONG}
    metrics = viewer.metrics(run_id)
    assert [m.name for m in metrics] == ["steady"] and metrics[0].metrics["p_lv"]["e_star_rmse_mmHg"] < 10
    beats = viewer.beats(run_id)
    assert len(beats) >= 2 and all(0.62 < b.metrics["duration_s"] < 0.7 for b in beats)  # 60/91 s per beat
    assert [b.beat for b in viewer.beats(run_id, last=1)] == [beats[-1].beat]

    names = ["t_s", "sensor_p_lv_Pa", "sensor_h_ao_m"]
    expected = recorded_clinical(context, run_id, names)
    assert len(expected["t_s"]) == 4000
    selection = dict(signals=["sensor_p_lv_mmHg", "sensor_h_ao_m"], t0=0.5, t1=1.5, every=2)
    inside = (expected["t_s"] >= 0.5) & (expected["t_s"] < 1.5)
    want = {k: v[inside][::2] for k, v in expected.items()}

    table = pq.read_table(io.BytesIO(operator.export(run_id, "parquet", **selection)))
    with h5py.File(io.BytesIO(viewer.export(run_id, "h5", **selection)), "r") as h5:
        h5_columns = {k: h5["signals"][k][()] for k in h5["signals"]}
        assert h5["signals"]["sensor_p_lv_mmHg"].attrs["unit"] == "mmHg"
        assert json.loads(h5.attrs["metadata"])["run_id"] == run_id
    mat = scipy.io.loadmat(io.BytesIO(viewer.export(run_id, "mat", **selection)))
    csv_lines = viewer.export(run_id, "csv", **selection).decode().splitlines()
    rows = [line for line in csv_lines if not line.startswith("#")]
    header = [h.strip('"') for h in rows[0].split(",")]
    csv_columns = dict(zip(header, np.array([[float(v) for v in r.split(",")] for r in rows[1:]]).T))
    assert any(line.startswith("# event") and "parameter" not in line for line in csv_lines)
    for column, values in want.items():
        assert np.array_equal(table.column(column).to_numpy(), values), column
        assert np.array_equal(h5_columns[column], values), column
        assert np.array_equal(mat[column].ravel(), values), column
        assert np.allclose(csv_columns[column], values, rtol=1e-12, atol=0), column
    columns = viewer.data(run_id, signals=["sensor_p_lv_mmHg"])
    assert list(columns) == ["t_s", "sensor_p_lv_mmHg"] and np.array_equal(columns["sensor_p_lv_mmHg"], expected["sensor_p_lv_mmHg"])

    bad = httpx.get(f"{live.url}/api/v1/runs/{run_id}/data?format=csv&signals=nope&t0=2&t1=1",
                    headers=bearer(tokens["viewer"]))
    assert bad.status_code == 422 and bad.json()["errors"][0]["field"] == "query.signals"
    bad = httpx.get(f"{live.url}/api/v1/runs/{run_id}/data?format=xlsx", headers=bearer(tokens["viewer"]))
    assert bad.status_code == 422 and bad.json()["errors"][0]["field"] == "query.format"
    with pytest.raises(ApiError) as done:
        operator.stop(run_id)
    assert done.value.status == 409


def test_restart_keeps_runs_and_data(server, data_dir):
    live, context, tokens = server
    before = {r.id: r.state for r in context.runs.runs()}
    stopped = next(run_id for run_id, state in before.items() if state.value == "stopped")
    exported = HmclClient(live.url, tokens["viewer"]).export(stopped, "parquet")
    live.__exit__(None, None, None)
    context.close()
    context.api = None
    reopened = open_server_context(data_dir)
    try:
        with LiveServer(reopened) as again, HmclClient(again.url, tokens["viewer"]) as viewer:
            assert {r.id: r.state for r in viewer.runs()} == {k: v.value for k, v in before.items()}
            assert viewer.export(stopped, "parquet") == exported
            assert [m.name for m in viewer.metrics(stopped)] == ["steady"]
            assert viewer.system().engine == "idle"
    finally:
        reopened.close()


def test_at_most_export_streams_exports_stream_at_once():
    """The E-stop review: every export in flight added a step of about 1 ms per MiB to each turn of the event loop
    that an E-stop waits behind; more exports wait for a slot instead."""
    streaming, peak = [], []

    def chunks():
        streaming.append(1)
        peak.append(len(streaming))
        try:
            for _ in range(3):
                time.sleep(0.01)
                yield b"rows"
        finally:
            streaming.pop()

    request = SimpleNamespace(app=SimpleNamespace(state=SimpleNamespace()))
    received = []

    async def download():
        received.append(b"".join([chunk async for chunk in _admitted(request, chunks())]))

    async def downloads():
        async with anyio.create_task_group() as group:
            for _ in range(2 * EXPORT_STREAMS + 1):
                group.start_soon(download)

    anyio.run(downloads)
    assert received == [b"rowsrowsrows"] * (2 * EXPORT_STREAMS + 1)
    assert max(peak) == EXPORT_STREAMS and not streaming
