"""A protocol never holds the event loop: bounded input (size 413, segments, nesting, aliases 422), parsed off the
loop, linear checks, parsed once per revision; the E-stop answers while protocols are parsed (issue 15, items 1, 10)."""

import threading
import time

import httpx
import pytest
from fastapi.testclient import TestClient

from api_support import LiveServer, bearer, open_context
from app.api.app import create_app
from app.api.context import AppContext
from app.engine.protocols import protocol as protocol_module
from app.engine.protocols.protocol import MAX_NESTING_DEPTH, MAX_PROTOCOL_BYTES, MAX_SEGMENTS
from app.runtime.manager import RunManager

YAML = {"Content-Type": "text/yaml"}
HEAD = "name: big\nrig: atraumatic\nsegments:\n"


def segments(count: int, padding: int = 0) -> str:
    """A protocol of `count` one-second segments, each padded with a comment of `padding` characters."""
    comment = f"  # {'x' * padding}" if padding else ""
    return HEAD + "".join(f"  - {{name: s{i}, duration_s: 1, condition: partial, hr_bpm: 91}}{comment}\n"
                          for i in range(count))


@pytest.fixture()
def api(tmp_path):
    context, tokens = open_context(tmp_path)
    yield TestClient(create_app(context)), context, tokens
    context.close()


def test_size_segment_count_nesting_and_aliases_are_bounded(api):
    client, _, tokens = api
    admin = {**YAML, **bearer(tokens["admin"])}
    big = segments(16_000)  # the review's 1 MB protocol of 16 000 segments
    assert len(big) > MAX_PROTOCOL_BYTES
    response = client.post("/api/v1/protocols/validate", content=big, headers=admin)
    assert response.status_code == 413 and str(MAX_PROTOCOL_BYTES) in response.json()["detail"]
    many = segments(MAX_SEGMENTS + 1)
    response = client.post("/api/v1/protocols/validate", content=many, headers=admin)
    assert response.status_code == 422
    assert response.json()["errors"][0]["field"] == "segments" and str(MAX_SEGMENTS) in response.json()["detail"]
    assert client.post("/api/v1/protocols/validate", content=segments(MAX_SEGMENTS), headers=admin).status_code == 200
    for depth in (100, 5000):  # libyaml itself refuses beyond 1000 levels
        for deep in ("a: " + "[" * depth + "]" * depth, "x:\n" + "".join(" " * i + f"k{i}:\n" for i in range(1, min(depth, 400)))):
            response = client.post("/api/v1/protocols/validate", content=deep, headers=admin)
            assert response.status_code == 422, response.text  # not a RecursionError (500)
            detail = response.json()["detail"]
            assert f"more than {MAX_NESTING_DEPTH} levels" in detail or "exceeded maximum nesting depth" in detail
    bomb = "a: &a [x, x, x, x, x, x, x, x, x]\nb: &b [*a, *a, *a, *a, *a, *a, *a, *a, *a]\n" + HEAD
    response = client.post("/api/v1/protocols/validate", content=bomb, headers=admin)
    assert response.status_code == 422 and "aliases" in response.json()["detail"]
    response = client.post("/api/v1/preflight", json={"yaml": big}, headers=bearer(tokens["operator"]))
    assert response.status_code == 413


def test_a_duplicate_segment_name_is_named_at_its_second_use():
    names = [f"s{i}" for i in range(MAX_SEGMENTS - 1)] + ["s7"]
    text = HEAD + "".join(f"  - {{name: {n}, duration_s: 1, condition: partial, hr_bpm: 91}}\n" for n in names)
    with pytest.raises(protocol_module.ProtocolError, match=rf"segments\[{MAX_SEGMENTS - 1}\].name.*used twice"):
        protocol_module.parse_protocol(text)


def test_listing_parses_each_revision_once(api, monkeypatch):
    """GET /protocols re-parsed every protocol per request (54 s once a big one was stored)."""
    client, _, tokens = api
    parsed = []
    real = protocol_module.parse_protocol
    monkeypatch.setattr("app.api.library.parse_protocol", lambda *a: parsed.append(a) or real(*a))
    first = client.get("/api/v1/protocols", headers=bearer(tokens["viewer"])).json()
    count = len(parsed)
    for _ in range(3):
        assert client.get("/api/v1/protocols", headers=bearer(tokens["viewer"])).json() == first
    assert len(parsed) == count <= len(first)


def test_estop_answers_while_protocols_are_parsed(tmp_path):
    """The review's reproduction: an E-stop 0.3 s after a 1 MB protocol was answered after 123 s."""
    manager = RunManager(tmp_path)
    context = AppContext.open(tmp_path, run_manager=manager)
    tokens = {role: context.api.create_token(role)[0] for role in ("viewer", "operator")}
    heavy = segments(MAX_SEGMENTS, padding=400)
    assert len(heavy) <= MAX_PROTOCOL_BYTES
    finished = []
    with LiveServer(context) as live:
        def validate(text):
            with httpx.Client(base_url=live.url, timeout=120) as http:
                response = http.post("/api/v1/protocols/validate", content=text,
                                     headers={**YAML, **bearer(tokens["operator"])})
            finished.append((time.monotonic(), response.status_code))

        senders = [threading.Thread(target=validate, args=(segments(16_000),))]
        senders += [threading.Thread(target=validate, args=(heavy,)) for _ in range(12)]
        for sender in senders:
            sender.start()
        time.sleep(0.1)
        with httpx.Client(base_url=live.url, timeout=5) as http:
            response = http.post("/api/v1/estop", headers=bearer(tokens["viewer"]))
        answered = time.monotonic()
        assert response.status_code == 200 and manager.system_state()["estop"]
        for sender in senders:
            sender.join()
    assert sorted(status for _, status in finished) == [200] * 12 + [413]
    assert answered < max(t for t, _ in finished), "the E-stop waited for every protocol parse"
    context.close()
