"""The browser dashboard (web/, served at / by app/api/web.py) in headless Chromium against a real uvicorn.

One server with the engine behind it and the live view mounted; the tests run in file order in one
browser: a wrong token refused in words; an operator starts a paced run, watches its state and
per-beat numbers change, presses E-stop (well before the 20 s protocol ends) and sees the faulted
state with its cause, acknowledges it, starts again and stops; a viewer sees only the E-stop among
the controls, and pressing it between runs latches a fault. Screenshots go to test-artifacts/.
"""

import httpx
import pytest

from web_support import ARTIFACTS, TIMEOUT_MS, engine_server, text
from web_support import signed_in as signed_in_at

PROTOCOL = """
name: web-live
description: partial support, 91 bpm, for the dashboard test
rig: atraumatic
controller: {kind: mimo}
realism: {profile: default, seed: 3}
segments:
  - name: steady
    duration_s: 20
    condition: partial
    hr_bpm: 91
    analysis: {start_s: 1, end_s: 20}
"""


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with engine_server(tmp_path_factory.mktemp("web"), PROTOCOL, live_view=True) as served:
        yield served


def signed_in(browser, server, token):
    """A new page of the server's dashboard with token submitted (not waiting for the answer)."""
    return signed_in_at(browser, server[0].url, token)


def test_api_and_view_still_answer_beside_the_dashboard(server):
    live, tokens = server
    with httpx.Client(base_url=live.url, timeout=10) as http:
        assert http.get("/api/v1/health").status_code == 200
        assert http.get("/api/v1/no-such").headers["content-type"].startswith("application/problem+json")
        assert http.get("/view/").status_code == 401
        page = http.get("/")
        assert page.status_code == 200 and "E-STOP" in page.text


def test_wrong_token_is_refused_in_words(browser, server):
    page = signed_in(browser, server, "not-a-token")
    page.wait_for_function("() => document.getElementById('message').textContent.includes('not accepted')",
                           timeout=TIMEOUT_MS)
    assert page.locator("#signin").is_visible() and not page.locator("#live").is_visible()
    assert page.evaluate("() => sessionStorage.getItem('hmcl_token')") is None
    page.screenshot(path=str(ARTIFACTS / "web_bad_token.png"))
    page.close()


def test_operator_runs_watches_estops_and_acknowledges(browser, server):
    _, tokens = server
    page = signed_in(browser, server, tokens["operator"])
    page.wait_for_selector("#protocol option[value=web-live]", state="attached", timeout=TIMEOUT_MS)
    assert "(operator)" in text(page, "#who")
    assert page.evaluate("() => sessionStorage.getItem('hmcl_token')") == tokens["operator"]
    page.select_option("#protocol", "web-live")
    page.select_option("#controller", "mimo")
    page.click("#start")
    # while the engine process starts (seconds), the page says so instead of the record's "idle"
    page.wait_for_function("() => document.getElementById('run-state').textContent === 'starting…'",
                           timeout=TIMEOUT_MS)
    page.wait_for_function("() => document.getElementById('run-state').textContent === 'running'",
                           timeout=TIMEOUT_MS)
    # the per-beat numbers appear with their units and move on from beat to beat
    page.wait_for_function("() => /^#\\d+/.test(document.getElementById('m-beat').textContent)", timeout=TIMEOUT_MS)
    first = text(page, "#m-beat")
    elapsed = float(text(page, "#run-elapsed").removesuffix(" s"))
    page.wait_for_function("b => document.getElementById('m-beat').textContent !== b", arg=first, timeout=TIMEOUT_MS)
    page.wait_for_function("e => parseFloat(document.getElementById('run-elapsed').textContent) > e", arg=elapsed,
                           timeout=TIMEOUT_MS)
    # protocol progress: one mark per segment, the fill grows and the time remaining falls with the run
    page.wait_for_function("() => document.querySelectorAll('#progress-marks .mark').length === 1", timeout=TIMEOUT_MS)
    fill = page.evaluate("() => parseFloat(document.getElementById('progress-fill').style.width)")
    remaining = float(text(page, "#run-remaining").split(" s of ")[0])
    assert text(page, "#run-remaining").endswith("of 20 s") and "(1 of 1)" in text(page, "#run-segment")
    page.wait_for_function("f => parseFloat(document.getElementById('progress-fill').style.width) > f", arg=fill,
                           timeout=TIMEOUT_MS)
    page.wait_for_function("r => parseFloat(document.getElementById('run-remaining').textContent) < r", arg=remaining,
                           timeout=TIMEOUT_MS)
    page.wait_for_function("() => document.getElementById('m-pao').textContent.endsWith('mmHg')", timeout=TIMEOUT_MS)
    mean_ao = float(text(page, "#m-pao").removesuffix(" mmHg"))
    lv_max, lv_min = (float(v.removesuffix(" mmHg")) for v in text(page, "#m-plv").split(" / "))
    assert 30 < mean_ao < 150 and lv_max > lv_min
    assert text(page, "#m-qp").endswith("L/min") and text(page, "#m-hao").endswith("mm")
    assert text(page, "#m-xhv").endswith("steps") and text(page, "#m-erms").count("mmHg") == 2
    assert text(page, "#m-hr") == "91 bpm"
    page.screenshot(path=str(ARTIFACTS / "web_live_running.png"))

    page.click("#estop")
    page.wait_for_function("() => document.getElementById('run-state').textContent === 'faulted'",
                           timeout=TIMEOUT_MS)
    page.wait_for_function("() => document.getElementById('fault-cause').textContent.includes('E-stop')",
                           timeout=TIMEOUT_MS)
    assert "FAULT LATCHED" in text(page, "#safety-state") and "safe state" in text(page, "#message")
    assert "success" not in page.get_attribute("#message", "class")  # the E-stop is danger, in red
    # the run's state says faulted at once; the engine process ends a moment later (0.16 s), and with it the run
    page.wait_for_function("() => document.getElementById('stop').disabled", timeout=TIMEOUT_MS)
    assert page.locator("#start").is_disabled()  # the latched fault, until acknowledged
    assert page.locator("#alarm").is_visible() and "FAULT LATCHED" in text(page, "#alarm")
    assert "E-stop" in text(page, "#alarm-cause") and "latched" in page.get_attribute("#estop", "class")
    page.screenshot(path=str(ARTIFACTS / "web_live_faulted.png"))
    page.click("#ack")
    page.wait_for_function("() => document.getElementById('fault-cause').textContent === 'none'",
                           timeout=TIMEOUT_MS)
    assert text(page, "#safety-state") == "normal"
    assert not page.locator("#alarm").is_visible() and "latched" not in page.get_attribute("#estop", "class")
    assert "success" in page.get_attribute("#message", "class")

    # the run that ended keeps its last values, marked as such; the next run shows none of them under its id
    assert "ended" in text(page, "#beat-note") and "stale" in page.get_attribute("#lastbeat", "class")
    ended = text(page, "#run-id").split(" ")[0]
    page.click("#start")
    page.wait_for_function("r => !document.getElementById('run-id').textContent.startsWith(r)", arg=ended,
                           timeout=TIMEOUT_MS)
    assert all(text(page, f"#{field}") == "—" for field in ("m-beat", "m-pao", "m-plv", "m-qp", "m-erms"))
    assert ended not in text(page, "#beat-note")
    page.wait_for_function("() => document.getElementById('run-state').textContent === 'running'",
                           timeout=TIMEOUT_MS)
    page.click("#stop")
    page.wait_for_function("() => ['stopping', 'stopped'].includes(document.getElementById('run-state').textContent)",
                           timeout=TIMEOUT_MS)
    page.close()


def test_viewer_sees_only_the_estop(browser, server):
    _, tokens = server
    page = signed_in(browser, server, tokens["viewer"])
    page.wait_for_function("() => document.getElementById('who').textContent.includes('(viewer)')",
                           timeout=TIMEOUT_MS)
    assert page.locator("#estop").is_visible()
    for control in ("#start", "#stop", "#ack", "#start-form"):
        assert not page.locator(control).is_visible(), control
    view_src = page.locator("#view").get_attribute("src")
    assert view_src.startswith("/view/?ticket=") and tokens["viewer"] not in view_src
    page.wait_for_function("() => document.getElementById('run-state').textContent === 'stopped'",
                           timeout=TIMEOUT_MS)  # a page opened between runs shows the latest run
    page.click("#estop")  # between runs: latches a fault that only an operator can acknowledge
    page.wait_for_function("() => document.getElementById('fault-cause').textContent.includes('while no run was active')",
                           timeout=TIMEOUT_MS)
    assert not page.locator("#ack").is_visible()
    page.screenshot(path=str(ARTIFACTS / "web_viewer.png"))
    page.close()


PAGE_WIDTH = "() => document.documentElement.scrollWidth - window.innerWidth"
"""How far a page reaches beyond the window's width, px (0: it does not scroll sideways)."""


@pytest.mark.parametrize("width, height", [(390, 844), (1280, 800)])
def test_no_page_scrolls_sideways_and_the_estop_is_always_on_screen(browser, server, width, height):
    page = signed_in_at(browser, server[0].url, server[1]["operator"], "operator")
    page.set_viewport_size({"width": width, "height": height})
    for name in ("live", "protocols", "runs"):
        page.evaluate(f"window.hmcl.showPage({name!r})")
        page.wait_for_timeout(300)  # the page's first load
        page.screenshot(path=str(ARTIFACTS / f"web_{name}_{width}.png"))
        assert page.evaluate(PAGE_WIDTH) <= 0, f"the {name} page scrolls sideways at {width} px"
        box = page.locator("#estop").bounding_box()
        assert box["x"] >= 0 and box["x"] + box["width"] <= width and box["y"] + box["height"] <= height, name
    page.close()


def test_api_docs_render_with_the_network_blocked(browser, server):
    """/api/v1/docs is Swagger UI from the server itself (web/vendor/swagger-ui): with every request that is not to
    the server aborted, it renders the operations of the OpenAPI document."""
    live, _ = server
    page = browser.new_page()
    page.route("**/*", lambda route: route.continue_() if route.request.url.startswith(live.url)
               else route.abort())
    page.goto(live.url + "/api/v1/docs")
    page.wait_for_selector(".opblock", timeout=TIMEOUT_MS)
    assert page.locator(".opblock").count() >= 20
    assert "hmcl API" in page.title()
    assert any("/api/v1/estop" in summary for summary in page.locator(".opblock-summary").all_inner_texts())
    page.screenshot(path=str(ARTIFACTS / "api_docs_offline.png"))
    page.close()


def test_an_estop_pressed_on_a_phone_scrolled_down_shows_its_alarm_in_sight(browser, server):
    """390 px wide, scrolled to the bottom of the Live page: E-STOP is on screen, and once pressed the alarm
    banner with its cause and Acknowledge is in sight too (it sits in the sticky header), in red."""
    page = signed_in_at(browser, server[0].url, server[1]["operator"], "operator")
    page.set_viewport_size({"width": 390, "height": 844})
    page.wait_for_function("() => document.getElementById('safety-state').textContent !== '—'", timeout=TIMEOUT_MS)
    if page.locator("#alarm").is_visible():  # a fault latched by an earlier test
        page.click("#alarm-ack")
        page.wait_for_selector("#alarm", state="hidden", timeout=TIMEOUT_MS)
    page.wait_for_selector("#protocol option[value=partial-91]", state="attached", timeout=TIMEOUT_MS)
    assert page.input_value("#protocol") == "partial-91"  # the start form's default: no engineering test
    page.evaluate("() => window.scrollTo(0, document.body.scrollHeight)")
    page.click("#estop")
    page.wait_for_selector("#alarm", state="visible", timeout=TIMEOUT_MS)
    assert "operator" in text(page, "#alarm-cause")  # this E-stop's, pressed by the operator's token
    box = page.locator("#alarm").bounding_box()
    assert box["y"] >= 0 and box["y"] + box["height"] <= 844
    assert page.evaluate("() => getComputedStyle(document.getElementById('alarm')).backgroundColor") == "rgb(187, 0, 0)"
    assert page.locator("#alarm-ack").is_visible()
    page.screenshot(path=str(ARTIFACTS / "web_estop_390_scrolled.png"))
    page.click("#alarm-ack")
    page.wait_for_selector("#alarm", state="hidden", timeout=TIMEOUT_MS)
    page.close()
