"""The dashboard's Protocols page (web/protocols.js) in headless Chromium against a real uvicorn.

One server with the shipped protocol library and no engine (pre-flight runs in its worker process); the
tests run in file order in one browser: an admin opens partial-91 from the library, sees an out-of-range
heart rate refused next to its field (the range from the schema) and a cross-field problem only the server
knows, fixes both, saves a new revision and creates a protocol under a new name; an operator edits,
cannot save, runs pre-flight and sees the verdict, warnings, metrics and SVG plots of the predicted run; a
viewer sees the library and a read-only form without save or pre-flight. Screenshots go to test-artifacts/.
"""

import httpx
import pytest

from api_support import bearer, open_context, LiveServer
from web_support import ARTIFACTS, TIMEOUT_MS, signed_in
from app.engine.physiology.patient_params import PATIENT_SET_NAMES
from app.engine.protocols.protocol import Protocol

PREFLIGHT_TIMEOUT_MS = 60_000
HR = 'input[data-path="segments[0].hr_bpm"]'
HR_PROBLEM = '.pl-field[data-path="segments[0].hr_bpm"] .pl-problem'
END = 'input[data-path="segments[0].analysis.end_s"]'
END_PROBLEM = '.pl-field[data-path="segments[0].analysis.end_s"] .pl-problem'


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    context, tokens = open_context(tmp_path_factory.mktemp("web-protocols"))
    with LiveServer(context) as live:
        yield live, tokens
    context.close()


def protocols_page(browser, server, role):
    live, tokens = server
    page = signed_in(browser, live.url, tokens[role], role)
    page.click("#pages button[data-page=protocols]")
    page.click("#pl-library button[data-name=partial-91]", timeout=TIMEOUT_MS)
    page.wait_for_function(f"() => document.querySelector('{HR}') && document.querySelector('{HR}').value === '91'",
                           timeout=TIMEOUT_MS)
    return page


def problem_text(page, selector, contains):
    page.wait_for_function("([s, c]) => document.querySelector(s).textContent.includes(c)", arg=[selector, contains],
                           timeout=TIMEOUT_MS)
    return page.locator(selector).inner_text()


def no_problem(page, selector):
    page.wait_for_function("s => document.querySelector(s).textContent === ''", arg=selector, timeout=TIMEOUT_MS)


def test_the_schema_states_the_ranges_and_choices_the_form_shows(server):
    live, tokens = server
    schema = httpx.get(live.url + "/api/v1/schemas/protocol", headers=bearer(tokens["viewer"])).json()
    hr = next(v for v in schema["$defs"]["Segment"]["properties"]["hr_bpm"]["anyOf"] if v["type"] == "number")
    assert (hr["minimum"], hr["maximum"]) == (30.0, 220.0)
    assert schema["$defs"]["Condition"]["properties"]["base"]["enum"] == list(PATIENT_SET_NAMES)
    Protocol.model_validate({"name": "x", "rig": "sota", "segments": [
        {"name": "a", "duration_s": 1, "condition": "partial", "hr_bpm": 30}]})  # the bounds themselves validate


def test_admin_sees_problems_next_to_their_fields_fixes_them_and_saves(browser, server):
    live, tokens = server
    page = protocols_page(browser, server, "admin")
    row = page.locator("#pl-library tr[data-name=partial-91]").inner_text()
    assert "rev 1" in row and "20 s" in row and "atraumatic" in row and "in use" in row
    # the form is generated from the schema: every segment field has an element, with the schema's range and unit
    schema = httpx.get(live.url + "/api/v1/schemas/protocol", headers=bearer(tokens["admin"])).json()
    for key in schema["$defs"]["Segment"]["properties"]:
        assert page.locator(f'[data-path="segments[0].{key}"]').count() >= 1, key
    assert (page.get_attribute(HR, "min"), page.get_attribute(HR, "max")) == ("30", "220")
    assert page.locator('.pl-field[data-path="segments[0].hr_bpm"] .pl-unit').inner_text() == "bpm"
    assert page.locator('select[data-path="segments[0].condition"]').is_visible()
    assert page.locator("#pl-save").is_visible() and page.locator("#pl-save").is_disabled()  # nothing changed yet

    page.fill(HR, "500")
    assert "500 bpm is outside the allowed range 30-220 bpm" in problem_text(page, HR_PROBLEM, "30-220 bpm")
    assert page.locator("#pl-preflight").is_disabled() and "1 problem" in page.inner_text("#pl-count")
    page.screenshot(path=str(ARTIFACTS / "web_protocols_invalid.png"), full_page=True)
    page.fill(HR, "")
    page.locator(HR).press_sequentially("9e")  # text that is no number: the browser's word stands
    page.wait_for_timeout(1000)  # past the server's check of the form (0.3 s after the last change)
    assert problem_text(page, HR_PROBLEM, "not a number") == "not a number"
    page.fill(HR, "91")
    no_problem(page, HR_PROBLEM)
    page.fill(END, "30")  # within the schema's range: only the server knows that the segment ends at 20 s
    assert "30 s is after the segment's end (20 s)" in problem_text(page, END_PROBLEM, "segment's end")
    page.fill(END, "20")
    no_problem(page, END_PROBLEM)
    assert page.locator("#pl-save").is_disabled()  # back to the stored revision

    page.fill('input[data-path="description"]', "Partial support at 91 bpm, edited in the browser")
    page.wait_for_function("() => !document.getElementById('pl-save').disabled", timeout=TIMEOUT_MS)
    assert page.inner_text("#pl-save") == "Save as new revision of partial-91"
    page.click("#pl-save")
    page.wait_for_function("() => document.getElementById('pl-action-status').textContent.includes('revision 2')",
                           timeout=TIMEOUT_MS)
    assert "rev 2" in page.locator("#pl-library tr[data-name=partial-91]").inner_text()
    stored = httpx.get(live.url + "/api/v1/protocols/partial-91", headers=bearer(tokens["admin"])).json()
    assert stored["revision"] == 2 and stored["protocol"]["description"].endswith("edited in the browser")
    assert stored["protocol"]["segments"][0]["hr_bpm"] == 91 and "hr_bpm: 91" in stored["yaml"]

    page.fill('input[data-path="name"]', "partial-91-browser")  # a new name creates a protocol
    page.wait_for_function("() => document.getElementById('pl-save').textContent === 'Create protocol "
                           "partial-91-browser' && !document.getElementById('pl-save').disabled", timeout=TIMEOUT_MS)
    page.click("#pl-save")
    page.wait_for_selector("#pl-library tr[data-name=partial-91-browser]", timeout=TIMEOUT_MS)
    assert "rev 1" in page.locator("#pl-library tr[data-name=partial-91-browser]").inner_text()
    page.screenshot(path=str(ARTIFACTS / "web_protocols_saved.png"), full_page=True)
    page.close()


def test_operator_cannot_save_but_runs_preflight_and_sees_the_prediction(browser, server):
    page = protocols_page(browser, server, "operator")
    assert not page.locator("#pl-save").is_visible() and not page.locator("#pl-new").is_visible()
    page.fill(HR, "500")
    problem_text(page, HR_PROBLEM, "30-220 bpm")
    page.fill(HR, "91")
    no_problem(page, HR_PROBLEM)
    page.click("#pl-preflight")
    # while it runs: its phase and the seconds so far beside a bar, not only "Simulating…"
    page.wait_for_function("() => document.getElementById('pl-action-status').textContent.includes('s so far')",
                           timeout=TIMEOUT_MS)
    assert page.locator("#pl-progress").is_visible()
    page.wait_for_function("() => /^(PASS|FAIL)/.test(document.getElementById('pl-verdict').textContent)",
                           timeout=PREFLIGHT_TIMEOUT_MS)
    assert page.locator("#pl-progress").is_hidden() and "Pre-flight done" in page.inner_text("#pl-action-status")
    assert page.inner_text("#pl-verdict").startswith("PASS: the run is predicted to stay within the safety limits")
    assert "atraumatic design, mimo controller" in page.inner_text("#pl-verdict")
    assert page.locator("#pl-warnings li").count() >= 1 and page.locator("#pl-saturations li").count() >= 1
    assert "valve_lv" in page.inner_text("#pl-saturations")
    metrics = page.inner_text("#pl-metrics")
    assert "e star rmse" in metrics and "mmHg" in metrics and "L/min" in metrics
    captions = page.locator("#pl-plots .chart figcaption").all_inner_texts()
    assert {"Pressures (mmHg)", "Levels (mm)", "Flows (L/min)"} <= set(captions)
    pressures = page.locator("#pl-plots .chart", has_text="Pressures (mmHg)")
    legend = pressures.locator(".u-legend").inner_text()
    assert all(name in legend for name in ("w_lv", "sensor_p_lv", "w_ao", "sensor_p_ao"))
    page.wait_for_function("() => document.querySelector('#pl-plots .chart').plot")  # uPlot, once laid out
    first = pressures.evaluate("figure => figure.plot.data[1].filter(Number.isFinite)")
    assert len(first) > 500  # the decimated 20 s of beats, not a stub
    assert max(first) - min(first) > 50  # the LV pressure swings by more than 50 mmHg
    page.screenshot(path=str(ARTIFACTS / "web_protocols_preflight.png"), full_page=True)
    page.close()


def test_viewer_reads_the_library_without_save_or_preflight(browser, server):
    page = protocols_page(browser, server, "viewer")
    for control in ("#pl-save", "#pl-preflight", "#pl-new"):
        assert not page.locator(control).is_visible(), control
    assert page.locator(HR).is_disabled() and "Read-only" in page.inner_text("#pl-status")
    page.screenshot(path=str(ARTIFACTS / "web_protocols_viewer.png"), full_page=True)
    page.close()
