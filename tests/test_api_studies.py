"""Studies through the API (issue 17): start (operator), follow, read the rows as JSON, CSV and Parquet, one at a
time, cancel with the finished rows kept; bad files are a 422 naming line and field."""

import io
import time

import pyarrow.parquet as pq
import pytest
from fastapi.testclient import TestClient

from api_support import bearer, open_context
from app.api.app import create_app

SMALL = """name: speeds
kind: patient
condition: hf-partial
duration_s: 8
parameters:
  pump_speed_rpm: {values: [4000, 5000]}
"""

LONG = """name: cohort
kind: patient
condition: hf-partial
duration_s: 30
design: {kind: random, members: 200, seed: 1}
parameters:
  contractility: {low: 0.8, high: 1.2}
"""


@pytest.fixture()
def api(tmp_path):
    context, tokens = open_context(tmp_path)
    with TestClient(create_app(context)) as client:
        yield client, tokens
    context.close()


def _post(client, token, text):
    return client.post("/api/v1/studies", content=text, headers={"Content-Type": "text/yaml", **bearer(token)})


def _wait(client, token, location, states, timeout_s=120.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        study = client.get(location, headers=bearer(token)).json()
        if study["state"] in states:
            return study
        time.sleep(0.2)
    raise AssertionError(f"the study stayed {study['state']} ({study['completed']} of {study['members']})")


def test_a_study_runs_in_its_own_process_and_its_rows_come_as_json_csv_and_parquet(api):
    client, tokens = api
    started = _post(client, tokens["operator"], SMALL)
    assert started.status_code == 202 and started.json()["members"] == 2
    location = started.headers["Location"]
    done = _wait(client, tokens["viewer"], location, {"done", "failed"})
    assert done["state"] == "done" and done["completed"] == 2 and done["summary"]["failed"] == 0
    rows = client.get(f"{location}/members", headers=bearer(tokens["viewer"])).json()["rows"]
    assert [r["pump_speed_rpm"] for r in rows] == [4000.0, 5000.0]
    assert rows[1]["mean_q_pump_L_min"] > rows[0]["mean_q_pump_L_min"]
    csv = client.get(f"{location}/members?format=csv", headers=bearer(tokens["viewer"])).text
    assert csv.splitlines()[0].startswith('"member","pump_speed_rpm"') and len(csv.splitlines()) == 3
    parquet = client.get(f"{location}/members?format=parquet", headers=bearer(tokens["viewer"])).content
    assert pq.read_table(io.BytesIO(parquet)).num_rows == 2
    assert [s["id"] for s in client.get("/api/v1/studies", headers=bearer(tokens["viewer"])).json()] == [done["id"]]


def test_one_study_at_a_time_and_a_cancelled_one_keeps_its_finished_rows(api):
    client, tokens = api
    location = _post(client, tokens["operator"], LONG).headers["Location"]
    assert _post(client, tokens["operator"], SMALL).status_code == 409
    _wait(client, tokens["viewer"], location, {"running"})
    deadline = time.monotonic() + 120
    while client.get(location, headers=bearer(tokens["viewer"])).json()["completed"] < 70 and time.monotonic() < deadline:
        time.sleep(0.2)  # more than one batch of rows (BATCH_ROWS) written
    for query in ("", "?format=csv", "?format=parquet"):  # the table is written until the study ends
        unfinished = client.get(f"{location}/members{query}", headers=bearer(tokens["viewer"]))
        assert unfinished.status_code == 404 and "can be read once it ended" in unfinished.json()["detail"], query
    assert client.delete(location, headers=bearer(tokens["operator"])).status_code == 202
    cancelled = _wait(client, tokens["viewer"], location, {"cancelled", "done", "failed"})
    assert cancelled["state"] == "cancelled" and 0 < cancelled["completed"] < 200
    rows = client.get(f"{location}/members?limit=1000", headers=bearer(tokens["viewer"])).json()
    assert rows["total"] == len(rows["rows"]) == cancelled["completed"]


PAGED = LONG.replace("duration_s: 30", "duration_s: 8").replace("members: 200", "members: 150")


def test_the_members_come_a_page_at_a_time_sorted_by_any_column_and_bad_pages_are_422s(api):
    client, tokens = api
    location = _post(client, tokens["operator"], PAGED).headers["Location"]
    assert _wait(client, tokens["viewer"], location, {"done", "failed"})["state"] == "done"
    whole = pq.read_table(io.BytesIO(client.get(f"{location}/members?format=parquet",
                                                headers=bearer(tokens["viewer"])).content)).to_pylist()

    def page(query):
        answer = client.get(f"{location}/members?{query}", headers=bearer(tokens["viewer"]))
        assert answer.status_code == 200, answer.text
        return answer.json()

    first = page("")  # the default page: member order, DEFAULT_PAGE_ROWS rows
    assert first["total"] == 150 and first["offset"] == 0 and first["limit"] == 100 and first["sort"] is None
    assert first["columns"][:2] == ["member", "contractility"]
    assert [r["member"] for r in first["rows"]] == list(range(100))
    assert [r["member"] for r in page("limit=25&offset=140")["rows"]] == list(range(140, 150))  # across row groups
    by_flow = sorted(whole, key=lambda r: -r["mean_q_pump_L_min"])
    fast = page("limit=30&offset=60&sort=mean_q_pump_L_min&order=desc")
    assert [r["member"] for r in fast["rows"]] == [r["member"] for r in by_flow[60:90]]
    assert fast["rows"][0] == by_flow[60]  # the whole row, as the file holds it
    assert fast["sort"] == "mean_q_pump_L_min" and fast["order"] == "desc"
    weak = page("limit=5&sort=contractility")["rows"]
    assert [r["contractility"] for r in weak] == sorted(r["contractility"] for r in whole)[:5]
    assert page("offset=150")["rows"] == []
    for query, field, words in (("limit=0", "query.limit", "greater than or equal to 1"),
                                ("limit=1001", "query.limit", "less than or equal to 1000"),
                                ("offset=-1", "query.offset", "greater than or equal to 0"),
                                ("offset=151", "query.offset", "0 to 150"),
                                ("sort=flow", "query.sort",
                                 "'flow' is not a column of the study's rows (columns: member, contractility,"),
                                ("order=up", "query.order", "'asc' or 'desc'"),
                                ("format=csv&limit=5", "query.limit", "pages are JSON only"),
                                ("format=parquet&order=desc", "query.order", "format=parquet is the whole table")):
        answer = client.get(f"{location}/members?{query}", headers=bearer(tokens["viewer"]))
        assert answer.status_code == 422, (query, answer.text)
        error = answer.json()["errors"][0]
        assert error["field"] == field and words in error["message"], (query, error)


def test_a_bad_study_is_a_422_naming_line_and_field_and_starts_nothing(api):
    client, tokens = api
    bad = _post(client, tokens["operator"], SMALL.replace("values: [4000, 5000]", "values: [4000, 12000]"))
    assert bad.status_code == 422
    error = bad.json()["errors"][0]
    assert error["field"] == "parameters.pump_speed_rpm" and error["line"] == 6 and "0-9000 rpm" in error["message"]
    paths = _post(client, tokens["operator"], SMALL.replace("kind: patient", "kind: closed-loop").replace(
        "condition: hf-partial\nduration_s: 8\n", "protocol: ../../etc/passwd\n"))
    assert paths.status_code == 422 and "not a shipped protocol" in paths.text
    assert client.get("/api/v1/studies", headers=bearer(tokens["viewer"])).json() == []


def _events(client, token, location):
    """(event, data) of a study's SSE stream until it ends."""
    import json

    seen, event = [], None
    with client.stream("GET", f"{location}/events", headers=bearer(token)) as stream:
        assert stream.status_code == 200 and stream.headers["content-type"].startswith("text/event-stream")
        for line in stream.iter_lines():
            if line.startswith("event:"):
                event = line.split(":", 1)[1].strip()
            elif line.startswith("data:"):
                seen.append((event, json.loads(line.split(":", 1)[1])))
    return seen


def test_a_studys_events_are_its_progress_then_finished(api):
    client, tokens = api
    location = _post(client, tokens["operator"], LONG.replace("members: 200", "members: 12").replace(
        "duration_s: 30", "duration_s: 8")).headers["Location"]
    events = _events(client, tokens["viewer"], location)
    kinds = [kind for kind, _ in events]
    assert kinds[-1] == "finished" and set(kinds[:-1]) <= {"progress"}, kinds
    done = [data["progress"]["done"] for kind, data in events if kind == "progress"]
    assert done == sorted(done) and all(data["progress"]["total"] == 12 for kind, data in events if kind == "progress")
    assert events[-1][1]["state"] == "done" and events[-1][1]["summary"]["completed"] == 12
    assert client.get(f"{location}/events").status_code == 401  # the header, as every route; no token in the URL
    assert client.get(f"{location}/events?token={tokens['viewer']}").status_code == 401


def test_a_scheduler_the_server_does_not_allow_is_a_422_and_starts_nothing(api):
    client, tokens = api
    answer = client.post("/api/v1/studies?scheduler=tcp://10.0.0.1:8786", content=SMALL,
                         headers={"Content-Type": "text/yaml", **bearer(tokens["operator"])})
    assert answer.status_code == 422
    error = answer.json()["errors"][0]
    assert error["field"] == "query.scheduler" and "allowed: none; hmcl serve --allow-scheduler" in error["message"]
    assert client.get("/api/v1/studies", headers=bearer(tokens["viewer"])).json() == []


def test_the_shipped_studies_are_listed_valid_with_their_member_counts(api):
    client, tokens = api
    examples = {e["file"]: e for e in client.get("/api/v1/studies/examples", headers=bearer(tokens["viewer"])).json()}
    assert set(examples) == {"speed-window.yaml", "hf-partial-cohort.yaml", "hf-partial-sensitivity.yaml"}
    assert examples["speed-window.yaml"]["members"] == 7 * 17  # seven conditions x 17 speeds
    assert examples["hf-partial-cohort.yaml"]["members"] == 1000
    assert examples["hf-partial-sensitivity.yaml"]["design"] == "sobol"
    assert examples["hf-partial-sensitivity.yaml"]["members"] == 64 * (4 + 2)  # Saltelli: N x (D + 2)
    assert examples["speed-window.yaml"]["yaml"].startswith("name: speed-window")
