"""The dashboard's live changes (web/app.js) and Runs page (web/runs.js) in headless Chromium against a real uvicorn.

One server with the engine and a 15 s two-segment protocol; the tests run in file order in one browser:
an operator starts a paced run, raises the heart rate by a large step and confirms it in the in-page
dialog, makes a small step without a dialog, cancels another large one and sees 500 bpm refused with the
allowed range; once the run has stopped, the Runs page filters the history by state and date, opens the
run and shows its Table 3.4-shaped metrics, its event log with the changes, plots of its recorded signals
and downloads in every format (each read back with its own library); a viewer sees no live-change
controls. Screenshots go to test-artifacts/web_runs_*.png.
"""

import datetime
import json
import re
import time

import h5py
import httpx
import pyarrow.parquet as pq
import pytest
import scipy.io

from web_support import ARTIFACTS, TIMEOUT_MS, engine_server, signed_in, text

PROTOCOL = """
name: web-runs
description: partial then full support, 91 bpm, for the Runs page test
rig: atraumatic
controller: {kind: mimo}
realism: {profile: default, seed: 5}
segments:
  - name: partial
    duration_s: 8
    condition: partial
    hr_bpm: 91
    analysis: {start_s: 2, end_s: 8}
  - name: full
    duration_s: 7
    condition: full
    hr_bpm: 91
    analysis: {start_s: 2, end_s: 7}
"""
RUN_TIMEOUT_MS = 60_000
CLINICAL_COLUMNS = ("t_s", "sensor_p_lv_mmHg", "sensor_p_ao_mmHg", "sensor_h_ao_mm", "sensor_q_pump_L_min",
                    "w_lv_mmHg", "command_pump_speed_rpm", "hr_bpm")
SI_SUFFIXES = ("_Pa", "_m", "_m3_s", "_m3", "_Hz")
PLOT_TITLES = ("LV pressure — patient / rig", "Aortic pressure — patient / rig", "Reservoir levels", "Flows")


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with engine_server(tmp_path_factory.mktemp("web-runs"), PROTOCOL) as served:
        yield served


def page_of(browser, server, role):
    live, tokens = server
    return signed_in(browser, live.url, tokens[role], role)


def wait_text(page, selector, contains, timeout=TIMEOUT_MS):
    page.wait_for_function("([s, c]) => document.querySelector(s).textContent.includes(c)", arg=[selector, contains],
                           timeout=timeout)
    return text(page, selector)


def apply_heart_rate(page, bpm):
    page.fill("#change-hr", str(bpm))
    page.click("#change-hr-form button[type=submit]")


def test_operator_changes_the_heart_rate_of_the_running_run(browser, server):
    page = page_of(browser, server, "operator")
    assert page.locator("#changes").is_visible()
    assert wait_text(page, "#change-hr-range", "allowed") == "allowed 30–220 bpm"
    assert text(page, "#change-speed-range") == "allowed 0–9000 rpm"
    assert page.locator("#change-hr-form button").is_disabled()  # no run yet
    page.wait_for_selector("#protocol option[value=web-runs]", state="attached", timeout=TIMEOUT_MS)
    page.select_option("#protocol", "web-runs")
    page.click("#start")
    page.wait_for_function("() => document.getElementById('run-state').textContent === 'running'",
                           timeout=RUN_TIMEOUT_MS)
    wait_text(page, "#change-hr-now", "now 91 bpm")
    wait_text(page, "#change-condition-now", "now partial")
    assert re.fullmatch(r"now \d+ rpm", text(page, "#change-speed-now"))
    assert page.evaluate("() => document.documentElement.scrollWidth - window.innerWidth") <= 0  # fits while running

    apply_heart_rate(page, 130)  # +39 bpm: asks first, in the page
    page.wait_for_selector("#change-confirm[open]", timeout=TIMEOUT_MS)
    question = text(page, "#change-confirm-text")
    assert "from 91 bpm to 130 bpm" in question and "a step of 39 bpm" in question and "ramps" in question
    assert page.locator("#estop").is_enabled() and page.locator("#change-hr-form button").is_disabled()
    page.screenshot(path=str(ARTIFACTS / "web_runs_confirm.png"))
    page.click("#change-apply")
    assert "applied at" in wait_text(page, "#message", "Heart rate 91 bpm → 130 bpm")

    wait_text(page, "#change-hr-now", "now 130 bpm")  # after the ramp (20 bpm/s)
    apply_heart_rate(page, 140)  # +10 bpm: sent without a question
    wait_text(page, "#message", "Heart rate 130 bpm → 140 bpm applied")
    assert not page.locator("#change-confirm").is_visible()

    apply_heart_rate(page, 60)  # a large step, cancelled
    page.wait_for_selector("#change-confirm[open]", timeout=TIMEOUT_MS)
    page.click("#change-cancel")
    wait_text(page, "#message", "change cancelled")

    apply_heart_rate(page, 500)  # out of range: no question, the server's reason in words
    message = wait_text(page, "#message", "not changed")
    assert message == "Heart rate not changed: 500 bpm is outside the allowed range 30 to 220 bpm."
    assert not page.locator("#change-confirm").is_visible()
    page.screenshot(path=str(ARTIFACTS / "web_runs_live_change.png"))

    now = text(page, "#change-condition-now").removeprefix("now ")  # partial until 8 s, then full
    other = {"partial": "full", "full": "partial"}[now]
    page.select_option("#change-condition", other)  # a condition change always asks first
    page.click("#change-condition-form button[type=submit]")
    page.wait_for_selector("#change-confirm[open]", timeout=TIMEOUT_MS)
    question = text(page, "#change-confirm-text")
    assert f"to {other}" in question and "blends the patient's parameters over 5 s" in question
    page.click("#change-cancel")
    wait_text(page, "#message", "Condition change cancelled: still")

    page.click("#change-condition-form button[type=submit]")  # asked again, and left open until the run ends
    page.wait_for_selector("#change-confirm[open]", timeout=TIMEOUT_MS)
    page.wait_for_function("() => document.getElementById('run-state').textContent === 'stopped'",
                           timeout=RUN_TIMEOUT_MS)
    page.wait_for_selector("#change-confirm", state="hidden", timeout=TIMEOUT_MS)  # no Apply on an ended run
    page.wait_for_function("() => document.querySelector('#change-hr-form button').disabled", timeout=TIMEOUT_MS)
    page.close()


def test_runs_page_filters_opens_the_run_and_downloads_every_format(browser, server, tmp_path):
    page = page_of(browser, server, "operator")
    page.click("#pages button[data-page=runs]")
    page.wait_for_selector("#rn-list button.rn-open", timeout=TIMEOUT_MS)
    page.select_option("#rn-state", "faulted")  # each filter goes to the API's query
    wait_text(page, "#rn-count", "No run matches")
    page.select_option("#rn-state", "stopped")
    wait_text(page, "#rn-count", "1 matching run")
    tomorrow = datetime.date.today() + datetime.timedelta(days=1)
    page.fill("#rn-from", tomorrow.isoformat())
    wait_text(page, "#rn-count", "No run matches")
    page.fill("#rn-to", datetime.date.today().isoformat())  # before 'from': said in words, nothing asked
    wait_text(page, "#rn-count", "The 'to' date")
    assert "is before the 'from' date" in text(page, "#rn-count")
    page.fill("#rn-to", "")
    page.fill("#rn-from", datetime.date.today().isoformat())
    wait_text(page, "#rn-count", "1 matching run")
    page.fill("#rn-protocol", "web")  # a part of a name matches nothing, and the page says why
    page.click("#rn-filters button[type=submit]")
    assert "takes a whole name, such as" in wait_text(page, "#rn-count", "No run matches")
    page.fill("#rn-protocol", "web-runs")
    page.click("#rn-filters button[type=submit]")
    wait_text(page, "#rn-count", "1 matching run")
    row = page.locator("#rn-list tbody tr")
    assert row.count() == 1 and "web-runs rev 1" in row.inner_text() and "stopped" in row.inner_text()
    page.click("#rn-list button.rn-open")

    # metrics: one row per analysis window, the columns of Table 3.4 plus level and pinch valve
    page.wait_for_selector("table.rn-metrics tbody tr", timeout=TIMEOUT_MS)
    heads = page.locator("table.rn-metrics th").all_inner_texts()
    assert heads[1:5] == ["e LV RMSE / max (mmHg)", "e AO RMSE / max (mmHg)", "e* LV RMSE / max (mmHg)",
                          "e* AO RMSE / max (mmHg)"]
    assert heads[5:] == ["AO level mean ± std (mm)", "AO level max deviation (%)", "Pinch valve mean ± std (steps)"]
    rows = page.locator("table.rn-metrics tbody tr")
    assert rows.count() == 2
    for i, window in enumerate(("partial", "full")):
        cells = rows.nth(i).locator("td").all_inner_texts()
        assert cells[0].startswith(window) and cells[0].endswith(" s")
        errors = [tuple(map(float, cell.split(" / "))) for cell in cells[1:5]]
        assert all(0 < rmse <= peak < 100 for rmse, peak in errors), errors
        mean_mm, std_mm = map(float, cells[5].split(" ± "))
        assert 20 < mean_mm < 50 and 0 <= std_mm < 10 and 0 <= float(cells[6]) < 100
        assert 0 < float(cells[7].split(" ± ")[0]) <= 1300
    summary = text(page, "#rn-summary")
    for shown in ("web-runs rev 1", "atraumatic (pinch valve)", "mimo", "sim", "stopped", "Fault cause\nnone"):
        assert shown in summary, shown

    # the event log holds the two changes with old → new, and the rejected 500 bpm never reached it
    events = page.locator("#rn-events tbody tr.rn-parameter").all_inner_texts()
    assert len(events) == 2 and "Heart rate changed" in events[0]
    assert "91 bpm → 130 bpm" in events[0] and "130 bpm → 140 bpm" in events[1]
    assert re.match(r"\d+\.\d{3} s\tparameter\ttoken:\d+:web operator", events[0])
    assert page.locator("#rn-events tbody tr.rn-rejected").count() == 0  # no rejection either

    # plots of the recorded signals with data (uPlot: the series' data of each chart)
    assert "the minimum and maximum of every" in wait_text(page, "#rn-plot-status", "per signal")
    assert page.locator("#rn-plots .chart").count() == 4
    for title in PLOT_TITLES:
        page.wait_for_function("t => document.querySelector(`#rn-plots .chart[data-title='${t}']`).plot", arg=title,
                               timeout=TIMEOUT_MS)
        lengths = page.evaluate("t => document.querySelector(`#rn-plots .chart[data-title='${t}']`).plot.data"
                                ".map((column) => column.filter(Number.isFinite).length)", title)
        assert len(lengths) == 3 and min(lengths) > 500, (title, lengths)
    page.screenshot(path=str(ARTIFACTS / "web_runs_run.png"), full_page=True)

    # downloads: links the browser follows itself (no token in them), with the download cookie set first
    saved = {}
    for fmt in ("csv", "parquet", "mat", "h5"):
        link = page.locator(f"#rn-downloads a[data-format={fmt}]")
        assert link.get_attribute("href").endswith(f"/data?format={fmt}") and "token" not in link.get_attribute("href")
        with page.expect_download(timeout=TIMEOUT_MS) as download:
            link.click()
        assert download.value.suggested_filename.endswith(f".{fmt}") and download.value.failure() is None
        saved[fmt] = tmp_path / download.value.suggested_filename
        download.value.save_as(saved[fmt])
        wait_text(page, "#rn-download-status", f"Downloading {download.value.suggested_filename}")
    assert page.evaluate("() => document.cookie") == ""  # HttpOnly: the page's scripts never see the cookie

    lines = saved["csv"].read_text().splitlines()
    units = json.loads(next(line for line in lines if line.startswith("# units "))[len("# units "):])
    header = next(line for line in lines if not line.startswith("#")).replace('"', "").split(",")
    assert header[0] == "t_s" and set(CLINICAL_COLUMNS) <= set(header) and set(header) == set(units)
    assert not [name for name in header if name.endswith(SI_SUFFIXES)]
    assert sum('"kind": "parameter"' in line for line in lines if line.startswith("# event ")) == 2
    rows = len(lines) - lines.index(next(line for line in lines if not line.startswith("#"))) - 1
    assert pq.read_table(saved["parquet"]).num_rows == rows
    with h5py.File(saved["h5"]) as h5:
        assert h5["signals/sensor_p_lv_mmHg"].shape == (rows,)
    assert scipy.io.loadmat(saved["mat"])["sensor_p_lv_mmHg"].shape == (rows, 1)
    page.close()


COLOUR_SHARE = """([title, t, rgba, tolerance]) => {  // share of the plot area's height at run time t in colour rgba
    // (tolerance: [r, g, b, alpha] or one for all; the canvas is transparent where nothing is drawn)
    const u = document.querySelector(`#rn-plots .chart[data-title='${title}']`).plot;
    const x = Math.round(u.valToPos(t, "x", true)), { top, height } = u.bbox;
    const pixels = u.ctx.getImageData(x - 1, top, 3, height).data;
    let hits = 0;
    for (let row = 0; row < height; row++) {
      const near = [0, 1, 2].some((dx) => [0, 1, 2, 3].every((c) => Math.abs(pixels[(row * 3 + dx) * 4 + c] - rgba[c])
                                                                       <= ([].concat(tolerance)[c] ?? tolerance)));
      if (near) hits++;
    }
    return hits / height;
}"""
PARAMETER_BLUE = (0x1A, 0x54, 0x90, 255)
BAND = (39, 174, 96, 31)  # rgba(39, 174, 96, 0.12) on the transparent canvas (read back rounded: ±6)
CLEAR = (0, 0, 0, 0)


def plotted(page, selector):
    page.wait_for_function("s => document.querySelector(s) && document.querySelector(s).plot", arg=selector,
                           timeout=TIMEOUT_MS)
    return page.evaluate("s => document.querySelector(s).plot.data", selector)


@pytest.fixture(scope="module")
def second_run(server):
    """An unpaced run of the same protocol, to overlay on the first."""
    live, tokens = server
    headers = {"Authorization": f"Bearer {tokens['operator']}"}
    run_id = httpx.post(f"{live.url}/api/v1/runs", json={"protocol": "web-runs", "paced": False, "seed": 9},
                        headers=headers).json()["run_id"]
    deadline = time.monotonic() + RUN_TIMEOUT_MS / 1000
    while httpx.get(f"{live.url}/api/v1/runs/{run_id}", headers=headers).json()["state"] != "stopped":
        assert time.monotonic() < deadline
        time.sleep(0.3)
    return run_id


@pytest.mark.parametrize("width", [1280, 390])
def test_runs_page_marks_events_shades_windows_and_shows_loop_trend_overlay_and_window_export(
        browser, server, second_run, width, tmp_path):
    page = page_of(browser, server, "operator")
    page.set_viewport_size({"width": width, "height": 900})
    page.click("#pages button[data-page=runs]")
    page.wait_for_selector(f"#rn-list button.rn-open[data-id='{second_run}']", timeout=TIMEOUT_MS)
    first_run = page.locator("#rn-list button.rn-open").nth(1).get_attribute("data-id")  # newest first

    # overlay: both runs' measured LV pressure on one time axis from each run's start
    for run_id in (first_run, second_run):
        page.check(f"#rn-list input.rn-pick[data-id='{run_id}']")
    page.select_option("#rn-ov-signal", "sensor_p_lv_mmHg")
    page.click("#rn-overlay-form button[type=submit]")
    assert wait_text(page, "#rn-ov-status", "overlaid") == "2 of 2 runs overlaid on run time."
    t, *runs = plotted(page, "#rn-ov-plot .chart")
    assert len(runs) == 2 and all(sum(v is not None for v in values) > 500 for values in runs)
    assert t[0] < 0.1 and 14.5 < t[-1] <= 15.0  # run time of the 15 s protocol, not wall-clock time
    legend = page.locator("#rn-ov-plot .u-legend").inner_text()
    assert first_run in legend and second_run in legend
    page.locator("#rn-overlay").screenshot(path=str(ARTIFACTS / f"web_runs_overlay_{width}.png"))

    # the paced run: markers at its two heart-rate changes, its analysis windows shaded
    page.click(f"#rn-list button.rn-open[data-id='{first_run}']")
    page.wait_for_selector("table.rn-metrics tbody tr", timeout=TIMEOUT_MS)
    title = PLOT_TITLES[0]
    plotted(page, f"#rn-plots .chart[data-title='{title}']")
    changes = [float(cell.split()[0]) for cell in page.locator("#rn-events tr.rn-parameter td:first-child")
               .all_inner_texts()]
    assert len(changes) == 2
    for t_change in changes:
        assert page.evaluate(COLOUR_SHARE, [title, t_change, PARAMETER_BLUE, [40, 40, 40, 160]]) > 0.3, t_change  # a dashed line
    quiet = max((1 + 0.25 * k for k in range(52)), key=lambda t: min(abs(t - c) for c in changes))
    assert page.evaluate(COLOUR_SHARE, [title, quiet, PARAMETER_BLUE, [40, 40, 40, 160]]) < 0.05  # none elsewhere
    # shading inside the protocol's analysis windows (2-8 s, 10-15 s of run time), none between them
    page.wait_for_function("() => document.querySelectorAll('.chart-band').length >= 4", timeout=TIMEOUT_MS)
    # (at 390 px the beats' lines cover much of a pixel column: the band shows between them)
    assert page.evaluate(COLOUR_SHARE, [title, 5.25, BAND, [6, 6, 6, 2]]) > 0.2
    assert page.evaluate(COLOUR_SHARE, [title, 9.25, BAND, [6, 6, 6, 2]]) < 0.02
    assert page.evaluate(COLOUR_SHARE, [title, 9.25, CLEAR, 0]) > 0.2
    key = page.locator(f"#rn-plots .chart[data-title='{title}'] .chart-key").inner_text()
    assert "analysis window" in key and "parameter change" in key
    page.locator("#rn-plots .chart").first.screenshot(path=str(ARTIFACTS / f"web_runs_markers_{width}.png"))

    # beat trend: the heart rate of each beat (60 / its length) follows the change 91 -> 130 -> 140 bpm, ramped
    hr = plotted(page, "#rn-trend .chart[data-title='Heart rate per beat']")
    beat_t, rate = hr[0], hr[1]
    assert 90 < rate[0] < 100  # the first beat began at 91 bpm; the ramp (20 bpm/s) began inside it
    ramp = [r for t_b, r in zip(beat_t, rate) if t_b < changes[1] + 1]
    assert all(b >= a - 0.5 for a, b in zip(ramp, ramp[1:]))  # rising through the ramp
    late = [r for t_b, r in zip(beat_t, rate) if t_b > changes[1] + 1]
    assert len(late) > 10 and all(abs(r - 140) < 0.5 for r in late)  # 0.4285 s beats, to a step of 0.5 ms
    assert page.locator("#rn-trend .chart").count() == 4

    # PV loop of the last beat: a closed loop of plausible LV volumes and pressures, patient and rig
    loop = plotted(page, "#rn-pv .chart")
    (volume, patient), (_, rig) = loop[1], loop[2]
    assert len(volume) > 400  # a 0.43 s beat at 2 kHz
    assert 10 < max(volume) - min(volume) < 100  # the beat's stroke volume, mL
    assert 30 < max(patient) < 60 and min(patient) < 15  # full support at the end (ESPVR peak 40 mmHg), mmHg
    assert abs(volume[0] - volume[-1]) < 0.1 * (max(volume) - min(volume))  # the loop closes
    assert max(abs(p - q) for p, q in zip(patient, rig)) < 30  # the rig follows the patient
    assert "beat" in text(page, "#rn-pv-status")
    page.locator("#rn-pv").screenshot(path=str(ARTIFACTS / f"web_runs_pv_{width}.png"))
    page.locator("#rn-trend").screenshot(path=str(ARTIFACTS / f"web_runs_trend_{width}.png"))

    # an event's time in the log plots the 4 s around it
    page.locator("#rn-events tr.rn-parameter button.rn-at").first.click()
    page.wait_for_function("([title, end]) => { const f = document.querySelector(`#rn-plots .chart[data-title="
                           "'${title}']`); return f && f.plot && f.plot.data[0].at(-1) <= end; }",
                           arg=[title, changes[0] + 2], timeout=TIMEOUT_MS)
    shown = plotted(page, f"#rn-plots .chart[data-title='{title}']")[0]
    assert abs(shown[0] - max(0.0, changes[0] - 2)) < 2e-3 and abs(shown[-1] - (changes[0] + 2)) < 2e-3
    assert page.input_value("#rn-t1") == f"{changes[0] + 2:g}"
    assert page.evaluate(COLOUR_SHARE, [title, changes[0], PARAMETER_BLUE, [40, 40, 40, 160]]) > 0.3

    # export of a chosen window: 2-4 s as CSV through a link
    page.fill("#rn-t0", "2")
    page.fill("#rn-t1", "4")
    page.click("#rn-window button[type=submit]")
    wait_text(page, "#rn-plot-status", "per signal")
    with page.expect_download(timeout=TIMEOUT_MS) as download:
        page.click("#rn-window-csv")
    saved = tmp_path / download.value.suggested_filename
    download.value.save_as(saved)
    assert download.value.suggested_filename == f"{first_run}_2-4s.csv"
    rows = [line for line in saved.read_text().splitlines() if not line.startswith("#")][1:]
    times = [float(row.split(",")[0]) for row in rows]
    assert len(rows) == 4000 and abs(times[0] - 2.0) < 1e-3 and times[-1] < 4.0

    assert page.evaluate("() => document.documentElement.scrollWidth - window.innerWidth") <= 0
    page.screenshot(path=str(ARTIFACTS / f"web_runs_page_{width}.png"), full_page=True)
    page.close()


def test_viewer_sees_no_live_change_controls(browser, server):
    page = page_of(browser, server, "viewer")
    for control in ("#changes", "#change-hr", "#change-speed-form", "#change-condition", "#change-confirm"):
        assert not page.locator(control).is_visible(), control
    page.click("#pages button[data-page=runs]")
    page.click("#rn-list button.rn-open", timeout=TIMEOUT_MS)  # a viewer reads the history and may download
    page.wait_for_selector("#rn-downloads a[data-format=csv]", timeout=TIMEOUT_MS)
    page.screenshot(path=str(ARTIFACTS / "web_runs_viewer.png"))
    page.close()


def test_operator_changes_the_patients_contractility_resistance_and_blood_volume(browser, server):
    page = page_of(browser, server, "operator")
    assert wait_text(page, "#change-contractility-range", "allowed") == "allowed 0.2–2.5 × condition"
    assert text(page, "#change-resistance-range") == "allowed 0.3–3 × condition"
    assert text(page, "#change-volume-range") == "allowed -1000–1000 mL"
    page.select_option("#protocol", "web-runs")
    page.click("#start")
    page.wait_for_function("() => document.getElementById('run-state').textContent === 'running'",
                           timeout=RUN_TIMEOUT_MS)
    wait_text(page, "#change-contractility-now", "now 1.00 × condition")  # the protocol's own (no factor set)
    wait_text(page, "#change-volume-now", "now 0 mL")

    page.fill("#change-contractility", "1.3")  # a step of 0.3 > 0.2: asks first
    page.click("#change-contractility-form button[type=submit]")
    page.wait_for_selector("#change-confirm[open]", timeout=TIMEOUT_MS)
    question = text(page, "#change-confirm-text")
    assert "from 1.00 × condition to 1.30 × condition" in question and "0.10 × condition/s" in question
    page.click("#change-apply")
    wait_text(page, "#message", "Contractility 1.00 × condition → 1.30 × condition applied")
    wait_text(page, "#change-contractility-now", "now 1.30 × condition")

    page.fill("#change-resistance", "1.1")  # a small step: no question
    page.click("#change-resistance-form button[type=submit]")
    wait_text(page, "#message", "Systemic resistance 1.00 × condition → 1.10 × condition applied")
    assert not page.locator("#change-confirm").is_visible()

    page.fill("#change-volume", "300")  # 300 mL > 200: asks
    page.click("#change-volume-form button[type=submit]")
    page.wait_for_selector("#change-confirm[open]", timeout=TIMEOUT_MS)
    page.click("#change-apply")
    wait_text(page, "#message", "Blood volume change 0 mL → 300 mL applied")
    wait_text(page, "#change-volume-now", "now 300 mL")
    page.screenshot(path=str(ARTIFACTS / "web_runs_patient_inputs.png"))
    page.click("#stop")
    page.wait_for_function("() => document.getElementById('run-state').textContent === 'stopped'",
                           timeout=RUN_TIMEOUT_MS)
    page.close()
