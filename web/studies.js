// hmcl dashboard, Studies page: start a study from a shipped file or pasted YAML (operator; POST /studies), follow
// its progress on its event stream (GET /studies/{id}/events, read with fetch so the token stays in a header), the
// list of studies, and an opened study's results: a speed sweep as lines (pump flow, mean aortic pressure, left
// atrial pressure against speed, a line per condition, its suction and aortic-valve-closing speeds marked), a
// two-parameter grid as a heat map, sensitivity indices as bars, the min / median / max of every output, and the
// members' table a page at a time from the server (GET /studies/{id}/members?limit&offset&sort&order), sorted by
// the column whose header is clicked (again: the other way).
"use strict";
(() => {
const { api, $, say, pages, API } = window.hmcl;
const { el, plain, replaceCharts, figure, verticalLine, COLOURS } = window.hmcl.draw;

const PAGE_ROWS = 25;  // members per page of the table
const CHART_PAGE_ROWS = 1000;  // rows per request when a grid's charts read every row (the API's most)
const SWEEP = [  // outputs of a speed sweep, each a chart against pump speed
  ["mean_q_pump_L_min", "Pump flow", "L/min"], ["mean_p_ao_mmHg", "Mean aortic pressure", "mmHg"],
  ["mean_p_la_mmHg", "Left atrial pressure", "mmHg"]];
const DEFAULT_OUTPUT = "mean_q_pump_L_min";
const SPEED = "pump_speed_rpm";
// The marked speeds of a sweep: the lowest with suction beats, and the lowest from which the aortic valve stays shut.
const MARKERS = [["suction", "suction from", (r) => r.suction_beats > 0, []],
                 ["valve", "aortic valve closed from", (r) => r.aortic_valve_open_beats === 0, [6, 4]]];

let examples = [], following = null, opened = null;  // opened: {study, page, sort, order, members (the shown page)}

const number = (v) => (typeof v === "number" && Number.isFinite(v) ? plain(Number(v.toPrecision(4))) : v ?? "—");

async function loadExamples() {
  if (examples.length) return;
  try {
    examples = await api("GET", "/studies/examples");
  } catch (error) {
    say(`Could not load the shipped studies: ${error.message}`);
    return;
  }
  $("st-example").append(...examples.map((e) => el("option", { value: e.file },
    `${e.name} — ${e.kind}, ${e.design}, ${e.members} members`)));
}

async function loadList() {
  let studies;
  try {
    studies = await api("GET", "/studies");
  } catch (error) {
    say(`Could not load the studies: ${error.message}`);
    return [];
  }
  $("st-list").tBodies[0].replaceChildren(...studies.map((s) => {
    const open = el("button", { class: "pl-open", type: "button" }, s.name);
    open.addEventListener("click", () => openStudy(s.id));
    return el("tr", { "data-id": s.id }, el("td", {}, open), el("td", {}, s.started_utc.replace("T", " ").slice(0, 19)),
              el("td", {}, s.kind), el("td", {}, s.design), el("td", {}, `${s.completed} / ${s.members}`),
              el("td", { class: s.state === "failed" ? "faulted" : "" }, s.state));
  }));
  $("st-none").hidden = studies.length > 0;
  return studies;
}

// The study's progress in the bar and in words.
function showProgress(study) {
  const p = study.progress || { done: study.completed, total: study.members, failed: study.summary?.failed ?? 0 };
  const percent = p.total ? Math.round((100 * p.done) / p.total) : 100;
  $("st-progress").hidden = false;
  $("st-progress-title").textContent = `Study ${study.name} (${study.id})`;
  $("st-bar-fill").style.width = `${percent}%`;
  $("st-bar").setAttribute("aria-valuenow", percent);
  const rate = p.members_per_s ? `, ${p.members_per_s.toFixed(1)} members/s` : "";
  const eta = study.state === "running" && p.eta_s !== null && p.eta_s !== undefined ? `, about ${Math.ceil(p.eta_s)} s left` : "";
  $("st-progress-text").textContent = `${percent} % — ${p.done} of ${p.total} members (${p.failed} failed)${rate}${eta}; `
    + `${study.state}${study.error ? `: ${study.error}` : ""}`;
  $("st-cancel").hidden = study.state !== "running";
}

// Follow a study's event stream until it ends (server-sent events read with fetch: the token goes in the header).
async function follow(id) {
  if (following) following.abort();
  const control = new AbortController();
  following = control;
  let response;
  try {
    response = await fetch(`${API}/studies/${id}/events`, { signal: control.signal,
      headers: { Authorization: `Bearer ${window.hmcl.token()}`, Accept: "text/event-stream" } });
  } catch (error) {
    if (!control.signal.aborted) say(`The study's progress stream failed: ${error.message}`);
    return;
  }
  if (!response.ok) { say(`The study's progress stream was refused (HTTP ${response.status}).`); return; }
  const reader = response.body.pipeThrough(new TextDecoderStream()).getReader();
  let buffer = "";
  try {
    for (;;) {
      const { value, done } = await reader.read();
      if (done) break;
      buffer = (buffer + value).replace(/\r\n?/g, "\n");
      let end;
      while ((end = buffer.indexOf("\n\n")) >= 0) {
        const block = buffer.slice(0, end);
        buffer = buffer.slice(end + 2);
        let kind = "message", data = "";
        for (const line of block.split("\n")) {
          if (line.startsWith("event:")) kind = line.slice(6).trim();
          else if (line.startsWith("data:")) data += line.slice(5).trim();
        }
        if (!data) continue;
        const study = JSON.parse(data);
        showProgress(study);
        if (kind !== "progress") {
          say(`Study ${study.name}: ${kind}.`, kind === "finished");
          await loadList();
          await openStudy(id);
        }
      }
    }
  } catch (error) {
    if (!control.signal.aborted) say(`The study's progress stream broke off: ${error.message}`);
  } finally {
    if (following === control) following = null;
  }
}

async function startStudy(event) {
  event.preventDefault();
  $("st-start-status").textContent = "";
  let study;
  try {
    study = await api("POST", "/studies", { yaml: $("st-yaml").value });
  } catch (error) {
    const lines = error.errors.map((e) => `${e.line ? `line ${e.line}: ` : ""}${e.field}: ${e.message}`);
    $("st-start-status").textContent = lines.length ? lines.join("; ") : error.message;
    $("st-start-status").classList.add("faulted");
    return;
  }
  $("st-start-status").classList.remove("faulted");
  $("st-start-status").textContent = `Started ${study.name}: ${study.members} members.`;
  showProgress(study);
  await loadList();
  follow(study.id);
}

// A page of a study's rows from the server; none (total 0) before they can be read (404: none yet, or it runs).
async function membersPage(id, offset, limit, sort, order) {
  const query = new URLSearchParams({ offset, limit, order, ...(sort ? { sort } : {}) });
  return api("GET", `/studies/${id}/members?${query}`).catch((error) => {
    if (error.status === 404) return { total: 0, offset: 0, limit, sort, order, columns: [], rows: [] };
    throw error;
  });
}

// Every row of a grid study, for its charts (a sweep, a heat map), in pages of CHART_PAGE_ROWS.
async function everyRow(id) {
  const rows = [];
  for (let total = Infinity; rows.length < total;) {
    const page = await membersPage(id, rows.length, CHART_PAGE_ROWS, null, "asc");
    if (!page.rows.length) break;
    rows.push(...page.rows);
    total = page.total;
  }
  return rows;
}

async function openStudy(id) {
  let study, rows = [], members;
  try {
    study = await api("GET", `/studies/${id}`);
    members = await membersPage(id, 0, PAGE_ROWS, null, "asc");
    if (study.design === "grid") rows = await everyRow(id);  // only a grid is drawn from its rows
  } catch (error) {
    say(`Could not open the study: ${error.message}`);
    return;
  }
  opened = { study, page: 0, sort: null, order: "asc", members };
  for (const tr of $("st-list").tBodies[0].rows) tr.classList.toggle("current", tr.dataset.id === id);
  $("st-study").hidden = false;
  $("st-title").textContent = `${study.name} — ${study.kind}, ${study.design} design, ${study.state}`;
  const s = study.summary;
  $("st-summary-line").textContent = s ? `${s.completed} of ${s.members} members (${s.failed} failed) in `
    + `${s.seconds.toFixed(1)} s on ${s.scheduler === "local" ? "this machine" : `the Dask cluster ${s.scheduler}`}` : `${study.completed} of ${study.members} members so far`;
  showSweep(study, rows);
  showHeatMap(study, rows);
  showSensitivity(study);
  showOutputs(s);
  showMembers();
}

// Numeric output columns of the rows (not the parameters, not the member index).
function outputsOf(study, rows) {
  const names = new Set();
  for (const row of rows) {
    for (const [k, v] of Object.entries(row)) {
      if (typeof v === "number" && k !== "member" && !study.parameters.includes(k)) names.add(k);
    }
  }
  return [...names];
}

function fillSelect(select, names, onChange) {
  const keep = names.includes(select.value) ? select.value : names.includes(DEFAULT_OUTPUT) ? DEFAULT_OUTPUT : names[0];
  select.replaceChildren(...names.map((n) => el("option", { value: n }, n)));
  select.value = keep;
  select.onchange = onChange;
}

// A speed sweep: a line per combination of the other parameters (a condition by its name), against pump speed.
function showSweep(study, rows) {
  const others = study.parameters.filter((p) => p !== SPEED);
  const good = rows.filter((r) => r.error === null && Number.isFinite(r[SPEED]));
  const show = study.design === "grid" && study.parameters.includes(SPEED) && SWEEP.every(([k]) => good.some((r) => k in r));
  $("st-sweep-panel").hidden = !show;
  if (!show) { replaceCharts($("st-sweep")); return; }
  const groups = new Map();
  for (const row of good) {
    const label = others.map((p) => (p === "condition" ? row[p] : `${p} ${number(row[p])}`)).join(", ") || "speed sweep";
    if (!groups.has(label)) groups.set(label, []);
    groups.get(label).push(row);
  }
  const speeds = [...new Set(good.map((r) => r[SPEED]))].sort((a, b) => a - b);
  const lines = [...groups].map(([label, members], i) => {
    const at = new Map(members.map((r) => [r[SPEED], r]));
    const marks = MARKERS.map(([kind, words, test]) => {
      const first = speeds.find((v) => at.has(v) && test(at.get(v)));
      return { kind, words, speed: first };
    });
    return { label, colour: COLOURS[i % COLOURS.length], at, marks };
  });
  const key = el("ul", { class: "st-key" }, ...lines.map((line) => el("li", {},
    el("span", { class: "st-swatch", style: `background:${line.colour}` }), `${line.label}: `,
    line.marks.map((m) => (m.speed === undefined ? `no ${m.kind === "suction" ? "suction" : "valve closing"} up to `
      + `${plain(speeds[speeds.length - 1])} rpm` : `${m.words} ${plain(m.speed)} rpm`)).join("; "))));
  replaceCharts($("st-sweep"), ...SWEEP.map(([column, title, unit]) => sweepChart(title, unit, column, speeds, lines)), key);
}

function sweepChart(title, unit, column, speeds, lines) {
  const data = [speeds, ...lines.map((line) => speeds.map((v) => (at(line, v, column))))];
  return figure({ title, unit, dataTitle: title }, (width, height, holder) => new uPlot({
    width, height, scales: { x: { time: false } }, legend: { live: true },
    axes: [{ label: "pump speed (rpm)", labelSize: 20, size: 34 }, { label: unit, labelSize: 20, size: 52 }],
    series: [{ label: "speed", value: (u, v) => (v === null ? "—" : `${plain(v)} rpm`) },
             ...lines.map((line) => ({ label: line.label, stroke: line.colour, width: 2, points: { show: true, size: 5 },
                                       value: (u, v) => (v === null || v === undefined ? "—" : `${v.toFixed(2)} ${unit}`) }))],
    hooks: { draw: [(u) => drawSpeedMarks(u, lines)] },
  }, data, holder));
}

function at(line, speed, column) {
  const row = line.at.get(speed);
  return row && Number.isFinite(row[column]) ? row[column] : null;
}

// The marked speeds of every line: a solid line at its first suction speed, a dashed one where the valve stays shut.
function drawSpeedMarks(u, lines) {
  const { ctx, bbox } = u;
  ctx.save();
  ctx.lineWidth = 1.5 * devicePixelRatio;
  ctx.font = `${10 * devicePixelRatio}px system-ui, sans-serif`;
  ctx.textBaseline = "top";
  lines.forEach((line, i) => {
    for (const mark of line.marks) {
      if (mark.speed === undefined) continue;
      const x = Math.round(u.valToPos(mark.speed, "x", true));
      verticalLine(u, x, line.colour, MARKERS.find(([k]) => k === mark.kind)[3].map((d) => d * devicePixelRatio));
      const right = x > bbox.left + 0.85 * bbox.width;  // near the right edge the label goes left of its line
      ctx.textAlign = right ? "right" : "left";
      ctx.fillText(mark.kind, x + (right ? -3 : 3) * devicePixelRatio,
                   bbox.top + (2 + 12 * (2 * i + (mark.kind === "valve"))) * devicePixelRatio);
    }
  });
  ctx.restore();
}

// A grid over two numeric parameters: a heat map of one output (a canvas; the colour bar gives its range).
function showHeatMap(study, rows) {
  const [xName, yName] = study.parameters;
  const numeric = (name) => rows.some((r) => typeof r[name] === "number");
  const show = study.design === "grid" && study.parameters.length === 2 && numeric(xName) && numeric(yName);
  $("st-heat-panel").hidden = !show;
  if (!show) return;
  const outputs = outputsOf(study, rows);
  const draw = () => drawHeatMap(rows, xName, yName, $("st-heat-output").value);
  fillSelect($("st-heat-output"), outputs, draw);
  requestAnimationFrame(draw);
}

function colourOf(f) {  // 0..1 -> a perceptually ordered blue-to-yellow ramp (viridis' end points and middle)
  const stops = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]];
  const x = Math.min(1, Math.max(0, f)) * (stops.length - 1), i = Math.min(stops.length - 2, Math.floor(x)), t = x - i;
  return `rgb(${stops[i].map((c, k) => Math.round(c + t * (stops[i + 1][k] - c))).join(",")})`;
}

function drawHeatMap(rows, xName, yName, output) {
  const canvas = $("st-heat");
  const xs = [...new Set(rows.map((r) => r[xName]))].sort((a, b) => a - b);
  const ys = [...new Set(rows.map((r) => r[yName]))].sort((a, b) => a - b);
  const values = rows.map((r) => r[output]).filter(Number.isFinite);
  const low = Math.min(...values), high = Math.max(...values);
  const width = Math.max(280, Math.min(760, canvas.parentElement.clientWidth - 8));
  const left = 70, bottom = 44, top = 8, bar = 56, height = Math.round(Math.min(420, width * 0.6));
  canvas.style.width = `${width}px`;
  canvas.style.height = `${height}px`;
  canvas.width = width * devicePixelRatio;
  canvas.height = height * devicePixelRatio;
  const ctx = canvas.getContext("2d");
  ctx.scale(devicePixelRatio, devicePixelRatio);
  ctx.font = "11px system-ui, sans-serif";
  const plotW = width - left - bar, plotH = height - top - bottom, cw = plotW / xs.length, ch = plotH / ys.length;
  for (const row of rows) {
    const i = xs.indexOf(row[xName]), j = ys.indexOf(row[yName]);
    ctx.fillStyle = Number.isFinite(row[output]) ? colourOf((row[output] - low) / (high - low || 1)) : "#ccc";
    ctx.fillRect(left + i * cw, top + (ys.length - 1 - j) * ch, Math.ceil(cw), Math.ceil(ch));
  }
  ctx.fillStyle = "#222";
  ctx.textAlign = "center";
  xs.forEach((v, i) => { if (xs.length < 12 || i % Math.ceil(xs.length / 10) === 0) ctx.fillText(plain(v), left + (i + 0.5) * cw, top + plotH + 14); });
  ctx.fillText(xName, left + plotW / 2, height - 8);
  ctx.textAlign = "right";
  ys.forEach((v, j) => { if (ys.length < 12 || j % Math.ceil(ys.length / 10) === 0) ctx.fillText(plain(v), left - 4, top + (ys.length - 0.5 - j) * ch + 4); });
  ctx.save();
  ctx.translate(12, top + plotH / 2);
  ctx.rotate(-Math.PI / 2);
  ctx.textAlign = "center";
  ctx.fillText(yName, 0, 0);
  ctx.restore();
  for (let k = 0; k < plotH; k++) {  // the colour bar, high at the top
    ctx.fillStyle = colourOf(1 - k / plotH);
    ctx.fillRect(width - bar + 8, top + k, 12, 1);
  }
  ctx.fillStyle = "#222";
  ctx.textAlign = "left";
  ctx.fillText(number(high), width - bar + 23, top + 9);
  ctx.fillText(number(low), width - bar + 23, top + plotH);
  $("st-heat-caption").textContent = `${output} over ${xName} × ${yName} (${number(low)} to ${number(high)}; grey: no value)`;
}

// Sensitivity indices of one output as bars: Sobol S1 and ST, or Morris mu*, each with its confidence half-width.
function showSensitivity(study) {
  const indices = study.summary && study.summary.indices;
  $("st-sens-panel").hidden = !indices;
  if (!indices) return;
  const outputs = Object.keys(indices.outputs).filter((k) => !indices.outputs[k].skipped);
  const draw = () => drawBars(indices, $("st-sens-output").value);
  fillSelect($("st-sens-output"), outputs, draw);
  draw();
}

function drawBars(indices, output) {
  const byParameter = indices.outputs[output] || {};
  const sobol = indices.method === "sobol";
  const kinds = sobol ? [["S1", "S1_conf", "first order S1"], ["ST", "ST_conf", "total ST"]]
                      : [["mu_star", "mu_star_conf", "μ* (mean |elementary effect|)"]];
  const high = Math.max(sobol ? 1 : 0, ...Object.values(byParameter).flatMap((v) => kinds.map(([k, c]) => v[k] + v[c])));
  const percent = (v) => `${Math.max(0, Math.min(100, (100 * v) / (high || 1)))}%`;
  const track = (v, [k, c, words], i) => el("span", { class: "st-bar-line" },
    el("span", { class: "st-bar-track", title: words },
       el("span", { class: `st-bar st-bar-${i}`, style: `width:${percent(v[k])}` }),
       el("span", { class: "st-whisker", style: `left:${percent(v[k] - v[c])};`
                                                + `width:calc(${percent(v[k] + v[c])} - ${percent(v[k] - v[c])})` })),
    el("span", { class: "st-bar-value" }, `${k.replace("_star", "*")} ${number(v[k])} ± ${number(v[c])}`));
  const row = ([name, v]) => el("div", { class: "st-bar-row", "data-parameter": name },
    el("span", { class: "st-bar-name" }, name), el("span", { class: "st-bar-set" }, ...kinds.map((kind, i) => track(v, kind, i))));
  const confidence = `whiskers: ${indices.confidence * 100} % confidence`;
  $("st-bars").replaceChildren(
    el("p", { class: "hint" }, sobol ? `Sobol indices of ${output}: the share of its variance each parameter explains `
      + `alone (S1) and with its interactions (ST); ${confidence}.` : `Morris screening of ${output}: μ*, the mean `
      + `absolute change of the output over one level step of the parameter; ${confidence}.`),
    ...Object.entries(byParameter).map(row),
    el("p", { class: "st-key" }, ...kinds.map(([, , words], i) => el("span", {},
      el("span", { class: `st-swatch st-bar-${i}` }), words))));
}

function showOutputs(summary) {
  const outputs = summary ? Object.entries(summary.outputs) : [];
  $("st-outputs").tBodies[0].replaceChildren(...outputs.map(([name, o]) => el("tr", {},
    el("td", {}, name), el("td", {}, number(o.min)), el("td", {}, number(o.median)), el("td", {}, number(o.max)))));
}

// The shown page of the members' table; a header is a button sorting by its column (again: the other way).
function showMembers() {
  const { page, sort, order, members } = opened;
  const { columns, rows, total } = members;
  const pagesCount = Math.max(1, Math.ceil(total / PAGE_ROWS));
  const header = (c) => {
    const button = el("button", { type: "button", class: "st-sort", "data-column": c },
                      c === sort ? `${c} ${order === "asc" ? "▲" : "▼"}` : c);
    button.addEventListener("click", () => sortBy(c));
    return el("th", { "aria-sort": c === sort ? (order === "asc" ? "ascending" : "descending") : "none" }, button);
  };
  $("st-members").tHead.replaceChildren(el("tr", {}, ...columns.map(header)));
  $("st-members").tBodies[0].replaceChildren(...rows.map((row) => el("tr", { class: row.error ? "faulted" : "" },
    ...columns.map((c) => el("td", {}, String(number(row[c])))))));
  const sorted = sort ? `, by ${sort} ${order === "asc" ? "rising" : "falling"}` : "";
  $("st-page").textContent = total ? `members ${page * PAGE_ROWS + 1}–${page * PAGE_ROWS + rows.length} of `
    + `${total} (page ${page + 1} of ${pagesCount})${sorted}` : "no member readable yet";
  $("st-prev").disabled = page === 0;
  $("st-next").disabled = page >= pagesCount - 1;
}

// Fetch and show page `page` of the opened study's table in its sort.
async function showPage(page) {
  const { study, sort, order } = opened;
  try {
    opened.members = await membersPage(study.id, page * PAGE_ROWS, PAGE_ROWS, sort, order);
  } catch (error) {
    say(`Could not load the members: ${error.message}`);
    return;
  }
  opened.page = page;
  showMembers();
}

function turn(step) {
  if (!opened) return;
  showPage(Math.max(0, Math.min(Math.ceil(opened.members.total / PAGE_ROWS) - 1, opened.page + step)));
}

function sortBy(column) {
  opened.order = opened.sort === column && opened.order === "asc" ? "desc" : "asc";
  opened.sort = column;
  showPage(0);
}

async function cancelStudy() {
  const id = $("st-progress-title").textContent.match(/\(([^)]+)\)$/)[1];
  try {
    await api("DELETE", `/studies/${id}`);
  } catch (error) {
    say(`Could not cancel the study: ${error.message}`);
  }
}

$("st-form").addEventListener("submit", startStudy);
$("st-example").addEventListener("change", () => {
  const example = examples.find((e) => e.file === $("st-example").value);
  if (example) $("st-yaml").value = example.yaml;
});
$("st-prev").addEventListener("click", () => turn(-1));
$("st-next").addEventListener("click", () => turn(1));
$("st-cancel").addEventListener("click", cancelStudy);

pages.studies = {
  async show() {
    loadExamples();
    const studies = await loadList();
    const running = studies.find((s) => s.state === "running");
    if (running && !following) { showProgress(running); follow(running.id); }
  },
};
})();
