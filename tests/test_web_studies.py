"""The dashboard's Studies page (web/studies.js) in headless Chromium against a real uvicorn, at 1280x800 and at
390x844: an operator pastes a speed sweep across two conditions, follows its progress to 100 % on the study's event
stream, and sees pump flow, mean aortic pressure and LAP against speed with a line per condition and the suction and
valve-closing speeds marked (where the rows say they are, drawn on the canvas); a small Sobol study shows its
indices as bars, pump speed's total index on pump flow the longest; a two-parameter grid is a heat map; the members'
table turns pages and sorts by a clicked column, each page fetched from the server. Screenshots go to
test-artifacts/web_studies_*.png."""

import textwrap

import pytest

from test_study_sensitivity import SOBOL as SENSITIVITY
from web_support import ARTIFACTS, TIMEOUT_MS, chromium, engine_server, signed_in, text

PROTOCOL = """
name: web-studies
rig: atraumatic
segments:
  - {name: steady, duration_s: 5, condition: partial, hr_bpm: 91}
"""
SWEEP = """name: web-sweep
kind: patient
condition: hf-partial
duration_s: 10
parameters:
  condition: {values: [hf-partial, hypovolemia]}
  pump_speed_rpm: {low: 3000, high: 9000, steps: 7}
"""
SOBOL = textwrap.dedent(SENSITIVITY).lstrip().replace("name: sensitivity", "name: web-sobol")
GRID = """name: web-grid
kind: patient
condition: hf-partial
duration_s: 10
parameters:
  pump_speed_rpm: {low: 4000, high: 6000, steps: 5}
  contractility: {values: [0.8, 1.0, 1.2]}
"""
STUDY_TIMEOUT_MS = 120_000
VIEWPORTS = {"desktop": {"width": 1280, "height": 800}, "phone": {"width": 390, "height": 844}}

# Share of the pixels of the plot area's column at a speed that have a line's colour: a marker line's column is
# mostly its colour (solid: all, dashed: 60 %); elsewhere a data line crosses it in a few pixels only.
MARKED = """([title, speed, colour]) => {
  const figure = [...document.querySelectorAll('#st-sweep .chart')].find((f) => f.dataset.title === title);
  const u = figure.plot, ctx = u.ctx, x = Math.round(u.valToPos(speed, 'x', true));
  const rgb = [1, 3, 5].map((i) => parseInt(colour.slice(i, i + 2), 16));
  const top = Math.round(u.bbox.top + 0.25 * u.bbox.height), height = Math.round(0.7 * u.bbox.height);
  const pixels = ctx.getImageData(x - 1, top, 3, height).data;
  let hits = 0;
  for (let row = 0; row < height; row++) {
    const found = [0, 1, 2].some((k) => { const i = 4 * (row * 3 + k);
      return rgb.every((c, j) => Math.abs(pixels[i + j] - c) < 40) && pixels[i + 3] > 128; });
    hits += found;
  }
  return hits / height;
}"""


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with engine_server(tmp_path_factory.mktemp("web-studies"), PROTOCOL) as served:
        yield served


def _start(page, yaml):
    """Start the study of yaml on the page; return once its progress reached 100 % and it opened, done."""
    name = yaml.split("\n", 1)[0].removeprefix("name: ")
    page.click("#pages button[data-page=studies]")
    page.fill("#st-yaml", yaml)
    page.click("#st-form button[type=submit]")
    page.wait_for_function("n => document.getElementById('st-progress-title').textContent.startsWith(`Study ${n} `)"
                           " && document.getElementById('st-progress-text').textContent.startsWith('100 %')"
                           " && document.getElementById('st-progress-text').textContent.endsWith('done')",
                           arg=name, timeout=STUDY_TIMEOUT_MS)
    page.wait_for_function("n => document.getElementById('st-title').textContent === `${n} — patient, "
                           "${n === 'web-sobol' ? 'sobol' : 'grid'} design, done`", arg=name, timeout=TIMEOUT_MS)


def _speed_dominates_the_bars(page):
    """The total-index bars of pump flow: pump speed's (the HeartMate 3's flow follows it) far longer than the
    systemic resistance's, and wide enough to read."""
    widths = page.evaluate("""() => Object.fromEntries([...document.querySelectorAll('#st-bars .st-bar-row')].map(
        (r) => [r.dataset.parameter, [...r.querySelectorAll('.st-bar')].map((b) => b.getBoundingClientRect().width)]))""")
    assert set(widths) == {"pump_speed_rpm", "systemic_resistance"}
    assert widths["pump_speed_rpm"][1] > 100 and widths["pump_speed_rpm"][1] > 5 * widths["systemic_resistance"][1]


def _column(page, name):
    """The shown values of a column of the members' table, as numbers."""
    return page.evaluate("""(name) => { const t = document.getElementById('st-members');
        const i = [...t.tHead.rows[0].cells].findIndex((c) => c.querySelector('button').dataset.column === name);
        return [...t.tBodies[0].rows].map((r) => Number(r.cells[i].textContent)); }""", name)


def _sorted_by_the_server(page):
    """A click on a header asks the server for the first page sorted by that column, a second click the other way;
    the next page goes on in that order (each page fetched: limit=25 and the offset in the request)."""
    flow = "mean_q_pump_L_min"
    with page.expect_request(lambda r: f"sort={flow}" in r.url and "order=asc" in r.url and "limit=25" in r.url):
        page.click(f"#st-members th button[data-column={flow}]")
    page.wait_for_function("() => document.getElementById('st-page').textContent.endsWith("
                           "'by mean_q_pump_L_min rising') && document.querySelectorAll('#st-members tbody tr').length === 25", timeout=TIMEOUT_MS)
    rising = _column(page, flow)
    assert rising == sorted(rising) and "members 1–25 of 32 (page 1 of 2)" in text(page, "#st-page")
    minimum = float(page.evaluate("() => [...document.querySelectorAll('#st-outputs tbody tr')].find("
                                  "(r) => r.cells[0].textContent === 'mean_q_pump_L_min').cells[1].textContent"))
    assert rising[0] == minimum  # the summary's min heads the rising table
    with page.expect_request(lambda r: "offset=25" in r.url and f"sort={flow}" in r.url):
        page.click("#st-next")
    page.wait_for_function("() => document.querySelectorAll('#st-members tbody tr').length === 7", timeout=TIMEOUT_MS)
    assert min(_column(page, flow)) >= rising[-1]
    page.click(f"#st-members th button[data-column={flow}]")
    page.wait_for_function("() => document.getElementById('st-page').textContent.endsWith('falling')"
                           " && document.querySelectorAll('#st-members tbody tr').length === 25", timeout=TIMEOUT_MS)
    falling = _column(page, flow)
    assert falling == sorted(falling, reverse=True) and falling[0] >= rising[-1]
    assert page.get_attribute(f"#st-members th:has(button[data-column={flow}])", "aria-sort") == "descending"


def _no_sideways_scroll(page):
    assert page.evaluate("() => document.documentElement.scrollWidth <= window.innerWidth + 1")


@pytest.mark.parametrize("viewport", VIEWPORTS)
def test_a_speed_sweep_runs_to_100_percent_and_shows_lines_with_the_marked_speeds(server, viewport):
    live, tokens = server
    with chromium(VIEWPORTS[viewport]) as browser:
        page = signed_in(browser, live.url, tokens["operator"], "operator")
        _start(page, SWEEP)
        assert "14 of 14 members (0 failed)" in text(page, "#st-progress-text")
        page.wait_for_function("() => document.querySelectorAll('#st-sweep .chart canvas').length === 3",
                               timeout=TIMEOUT_MS)
        titles = page.eval_on_selector_all("#st-sweep .chart", "fs => fs.map((f) => f.dataset.title)")
        assert titles == ["Pump flow", "Mean aortic pressure", "Left atrial pressure"]
        key = text(page, "#st-sweep .st-key")
        # the rows of this sweep (hmcl study, 10 s members): hypovolemia sucks from 7000 rpm and its aortic valve
        # stays shut from 4000 rpm; at hf-partial the valve closes from 6000 rpm and the LV sucks at 9000 rpm only
        assert "hypovolemia: suction from 7000 rpm; aortic valve closed from 4000 rpm" in key, key
        assert "hf-partial: suction from 9000 rpm; aortic valve closed from 6000 rpm" in key, key
        colours = page.evaluate("() => window.hmcl.draw.COLOURS")
        for title in titles:
            assert page.evaluate(MARKED, [title, 7000, colours[1]]) > 0.9  # hypovolemia's suction: solid
            assert page.evaluate(MARKED, [title, 4000, colours[1]]) > 0.4  # its valve closing: dashed
            assert page.evaluate(MARKED, [title, 6000, colours[0]]) > 0.4  # hf-partial's valve closing
            assert page.evaluate(MARKED, [title, 5000, colours[1]]) < 0.2  # nothing marked there
        assert page.locator("#st-members tbody tr").count() == 14 and "of 14 (page 1 of 1)" in text(page, "#st-page")
        _no_sideways_scroll(page)
        page.screenshot(path=str(ARTIFACTS / f"web_studies_sweep_{viewport}.png"), full_page=True)


def test_a_sobol_study_shows_its_indices_as_bars_and_a_grid_as_a_heat_map(server):
    live, tokens = server
    with chromium(VIEWPORTS["desktop"]) as browser:
        page = signed_in(browser, live.url, tokens["operator"], "operator")
        _start(page, SOBOL)
        page.wait_for_function("() => !document.getElementById('st-sens-panel').hidden", timeout=TIMEOUT_MS)
        assert page.input_value("#st-sens-output") == "mean_q_pump_L_min"
        _speed_dominates_the_bars(page)
        assert "ST " in text(page, "#st-bars") and "±" in text(page, "#st-bars")
        page.screenshot(path=str(ARTIFACTS / "web_studies_sobol_desktop.png"), full_page=True)
        _start(page, GRID)
        page.wait_for_function("() => !document.getElementById('st-heat-panel').hidden", timeout=TIMEOUT_MS)
        assert "mean_q_pump_L_min over pump_speed_rpm × contractility" in text(page, "#st-heat-caption")
        corners = page.evaluate("""() => { const c = document.getElementById('st-heat'), ctx = c.getContext('2d');
            const at = (x, y) => [...ctx.getImageData(x * devicePixelRatio, y * devicePixelRatio, 1, 1).data];
            return [at(80, 20), at(c.clientWidth - 70, c.clientHeight - 50)]; }""")
        assert corners[0] != corners[1]  # slow and weak against fast and strong: other colours
        page.screenshot(path=str(ARTIFACTS / "web_studies_grid_desktop.png"), full_page=True)


def test_a_phone_opens_the_sobol_study_from_the_list(server):
    live, tokens = server
    with chromium(VIEWPORTS["phone"]) as browser:
        page = signed_in(browser, live.url, tokens["viewer"], "viewer")
        page.click("#pages button[data-page=studies]")
        page.click("#st-list button:text('web-sobol')")
        page.wait_for_function("() => document.querySelectorAll('#st-bars .st-bar-row').length === 2",
                               timeout=TIMEOUT_MS)
        assert page.locator("#st-form").is_hidden()  # a viewer starts nothing
        _speed_dominates_the_bars(page)
        assert page.locator("#st-members tbody tr").count() == 25 and "of 32 (page 1 of 2)" in text(page, "#st-page")
        page.click("#st-next")
        page.wait_for_function("() => document.querySelectorAll('#st-members tbody tr').length === 7",
                               timeout=TIMEOUT_MS)
        _sorted_by_the_server(page)
        _no_sideways_scroll(page)
        page.screenshot(path=str(ARTIFACTS / "web_studies_sobol_phone.png"), full_page=True)
