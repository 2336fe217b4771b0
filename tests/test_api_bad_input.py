"""Bad input never yields a 5xx: each malformed request is a 4xx problem+json naming the offending field."""

import pytest
from fastapi.testclient import TestClient

from api_support import bearer, open_context
from app.api.app import create_app

DEMO = "name: demo\nrig: atraumatic\nsegments:\n  - name: rest\n    duration_s: 4\n    condition: partial\n    hr_bpm: 91\n"
JSON = {"Content-Type": "application/json"}
YAML = {"Content-Type": "text/yaml"}
BOMB = "\n".join(["name: bomb", "rig: sota", "anchors:", "  a0: &a0 [x, x, x, x, x, x, x, x, x]",
                  *[f"  a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 9)],
                  "segments: *a8"])

# (id, method, path, role, request options, status, a field the problem must name)
CASES = [
    ("nan", "POST", "/api/v1/preflight", "operator", {"content": '{"name": "full-60", "seed": NaN}', "headers": JSON},
     422, "body.seed"),
    ("+inf", "POST", "/api/v1/preflight", "operator",
     {"content": '{"name": "full-60", "points": Infinity}', "headers": JSON}, 422, "body.points"),
    ("-inf", "POST", "/api/v1/preflight", "operator",
     {"content": '{"name": "full-60", "nested": {"x": [1, -Infinity]}}', "headers": JSON}, 422, "body.nested.x[1]"),
    ("1e999", "POST", "/api/v1/preflight", "operator", {"content": '{"name": "full-60", "points": 1e999}',
                                                          "headers": JSON}, 422, "body.points"),
    ("negative", "POST", "/api/v1/preflight", "operator", {"json": {"name": "full-60", "seed": -1}}, 422, "body.seed"),
    ("huge", "POST", "/api/v1/preflight", "operator", {"json": {"name": "full-60", "seed": 10**30}}, 422, "body.seed"),
    ("huge points", "POST", "/api/v1/preflight", "operator", {"json": {"name": "full-60", "points": 10**6}}, 422,
     "body.points"),
    ("5000 digits", "POST", "/api/v1/preflight", "operator",
     {"content": '{"seed": ' + "9" * 5000 + "}", "headers": JSON}, 422, "body"),
    ("wrong type", "POST", "/api/v1/preflight", "operator", {"json": {"name": 5}}, 422, "body.name"),
    ("wrong type str", "POST", "/api/v1/preflight", "operator", {"json": {"name": "full-60", "points": "many"}}, 422,
     "body.points"),
    ("unknown field", "POST", "/api/v1/preflight", "operator", {"json": {"name": "full-60", "speed": 1}}, 422,
     "body.speed"),
    ("name and yaml", "POST", "/api/v1/preflight", "operator", {"json": {"name": "full-60", "yaml": DEMO}}, 422,
     "body.name"),
    ("neither", "POST", "/api/v1/preflight", "operator", {"json": {}}, 422, "body.name"),
    ("bad design", "POST", "/api/v1/preflight", "operator", {"json": {"name": "full-60", "design": "tesla"}}, 422,
     "body.design"),
    ("revision 0", "POST", "/api/v1/preflight", "operator", {"json": {"name": "full-60", "revision": 0}}, 422,
     "body.revision"),
    ("no protocol", "POST", "/api/v1/preflight", "operator", {"json": {"name": "nope"}}, 404, None),
    ("too long", "POST", "/api/v1/preflight", "operator",
     {"json": {"yaml": DEMO.replace("duration_s: 4", "duration_s: 400")}}, 422, "body.yaml"),
    ("invalid yaml", "POST", "/api/v1/preflight", "operator", {"json": {"yaml": "name: [unclosed"}}, 422, "body"),
    ("yaml nan", "POST", "/api/v1/preflight", "operator", {"json": {"yaml": DEMO.replace("hr_bpm: 91", "hr_bpm: .nan")}},
     422, "segments[0].hr_bpm"),
    ("yaml inf", "POST", "/api/v1/protocols/validate", "operator",
     {"content": DEMO.replace("duration_s: 4", "duration_s: .inf"), "headers": YAML}, 422, "segments[0].duration_s"),
    ("yaml negative", "POST", "/api/v1/protocols/validate", "operator",
     {"content": DEMO.replace("duration_s: 4", "duration_s: -4"), "headers": YAML}, 422, "segments[0].duration_s"),
    ("yaml huge", "POST", "/api/v1/protocols/validate", "operator",
     {"content": DEMO.replace("hr_bpm: 91", "hr_bpm: 1e300"), "headers": YAML}, 422, "segments[0].hr_bpm"),
    ("yaml wrong type", "POST", "/api/v1/protocols/validate", "operator",
     {"content": DEMO.replace("hr_bpm: 91", "hr_bpm: fast"), "headers": YAML}, 422, "segments[0].hr_bpm"),
    ("yaml unknown field", "POST", "/api/v1/protocols/validate", "operator",
     {"content": DEMO + "colour: red\n", "headers": YAML}, 422, "colour"),
    ("yaml not a mapping", "POST", "/api/v1/protocols/validate", "operator", {"content": "- 1\n- 2\n", "headers": YAML},
     422, "body"),
    ("yaml alias bomb", "POST", "/api/v1/protocols/validate", "operator", {"content": BOMB, "headers": YAML}, 422,
     "body"),  # issue 15: aliases are refused before any expansion
    ("unicode name", "POST", "/api/v1/protocols", "admin",
     {"content": DEMO.replace("name: demo", "name: démo✓💓"), "headers": YAML}, 422, "name"),
    ("not utf-8", "POST", "/api/v1/protocols/validate", "operator", {"content": b"name: \xff\xfe", "headers": YAML}, 422,
     "body"),
    ("NUL", "POST", "/api/v1/protocols/validate", "operator", {"content": DEMO + "\x00", "headers": YAML}, 422, "body"),
    ("not yaml", "POST", "/api/v1/protocols/validate", "operator",
     {"content": "<p>", "headers": {"Content-Type": "text/html"}}, 415, None),
    ("json yaml wrong type", "POST", "/api/v1/protocols/validate", "operator", {"json": {"yaml": 5}}, 422, "body.yaml"),
    ("json unknown field", "POST", "/api/v1/protocols/validate", "operator", {"json": {"yaml": DEMO, "x": 1}}, 422,
     "body.x"),
    ("json array", "POST", "/api/v1/protocols/validate", "operator", {"content": "[1, 2]", "headers": JSON}, 422,
     "body"),
    ("invalid json", "POST", "/api/v1/protocols", "admin", {"content": '{"yaml": ', "headers": JSON}, 422, "body"),
    ("oversized", "POST", "/api/v1/protocols", "admin", {"content": "#" * (2 << 20), "headers": YAML}, 413, "body"),
    ("oversized json", "POST", "/api/v1/preflight", "operator",
     {"content": '{"yaml": "' + "x" * (1 << 20) + '"}', "headers": JSON}, 413, "body"),
    ("bad role", "POST", "/api/v1/tokens", "admin", {"json": {"role": "god"}}, 422, "body.role"),
    ("long label", "POST", "/api/v1/tokens", "admin", {"json": {"role": "viewer", "label": "x" * 101}}, 422,
     "body.label"),
    ("token id text", "DELETE", "/api/v1/tokens/abc", "admin", {}, 422, "path.token_id"),
    ("token id huge", "DELETE", "/api/v1/tokens/" + "9" * 30, "admin", {}, 422, "path.token_id"),
    ("revision negative", "GET", "/api/v1/protocols/full-60?revision=-1", "viewer", {}, 422, "query.revision"),
    ("revision float", "GET", "/api/v1/protocols/full-60?revision=1.5", "viewer", {}, 422, "query.revision"),
    ("revision huge", "GET", "/api/v1/protocols/full-60?revision=99999999999", "viewer", {}, 422, "query.revision"),
    ("revision beyond sqlite", "POST", "/api/v1/preflight", "operator",
     {"json": {"name": "full-60", "revision": 2**63}}, 422, "body.revision"),
    ("date beyond the calendar", "GET", "/api/v1/runs?created_from=0001-01-01T00:00:00%2B23:59", "viewer", {}, 422,
     "query.created_from"),
    ("dates reversed", "GET", "/api/v1/runs?created_from=2026-12-02&created_to=2026-12-01", "viewer", {}, 422,
     "query.created_to"),
    ("audit limit", "GET", "/api/v1/audit?limit=0", "admin", {}, 422, "query.limit"),
    ("unicode path", "GET", "/api/v1/protocols/%F0%9F%92%A9%00", "viewer", {}, 404, None),
]


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    context, tokens = open_context(tmp_path_factory.mktemp("bad"))
    with TestClient(create_app(context), raise_server_exceptions=False) as client:
        yield client, tokens
    context.close()


@pytest.mark.parametrize("method,path,role,options,status,field", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_is_a_4xx_naming_the_field(api, method, path, role, options, status, field):
    client, tokens = api
    headers = {**options.get("headers", {}), **bearer(tokens[role])}
    response = client.request(method, path, **{**options, "headers": headers})
    assert response.status_code == status, response.text
    assert response.headers["content-type"] == "application/problem+json"
    problem = response.json()
    assert problem["status"] == status and problem["title"] and problem["instance"] == response.request.url.path
    if field is not None:
        assert field in [e["field"] for e in problem["errors"]], problem


def test_unicode_where_text_is_free_is_fine(api):
    client, tokens = api
    text = DEMO.replace("rig:", "description: Ventrikel — ♥ 91/min, ≈ 4 s\nrig:")
    response = client.post("/api/v1/protocols/validate", content=text.encode(), headers={**YAML, **bearer(tokens["operator"])})
    assert response.status_code == 200 and response.json()["name"] == "demo"
