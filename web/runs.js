// hmcl dashboard, Runs page (registers hmcl.pages.runs): the run history filtered by state, protocol and
// creation date (GET /runs), and an overlay of a signal of the runs ticked in it on run time; for the run opened
// from it, its summary, the metrics of its analysis windows in the shape of the thesis's Table 3.4
// (GET /runs/{id}/metrics), its event log (GET /runs/{id}/events), plots of its recorded signals (a CSV export
// decimated with `every=`) with its events as markers and its analysis windows shaded, the PV loop of a beat or
// of the plotted window, the per-beat trend (GET /runs/{id}/beats), and downloads: links the browser saves
// itself (the whole recording in each format, or the plotted window as CSV), authorised by the short-lived
// download cookie (POST /downloads/session just before each), streamed by the server.
"use strict";
(() => {
const { API, api, $, fmt } = window.hmcl;
const { el, timeChart, xyChart, aligned, replaceCharts } = window.hmcl.draw;
const FORMATS = [["csv", "CSV"], ["parquet", "Parquet"], ["mat", "MATLAB .mat"], ["h5", "HDF5"]];
const DESIGNS = { atraumatic: "atraumatic (pinch valve)", sota: "state of the art (gear pump)" };
const LISTED = 200;
const PLOT_POINTS = 2000;  // points per plotted signal at most (min/max pairs of blocks of engine steps)
const AROUND_S = 2;        // half the window plotted around an event clicked in the log, s
const LOOP_POINTS = 4000;  // points of a PV loop at most (every n-th sample: a min/max envelope is no loop)
const PLOTS = [            // recorded signals by their clinical column names (app/store/clinical.py)
  { title: "LV pressure — patient / rig", unit: "mmHg", series: [["w_lv_mmHg", "patient (demanded, w)"],
                                                                 ["sensor_p_lv_mmHg", "rig (measured, y)"]] },
  { title: "Aortic pressure — patient / rig", unit: "mmHg", series: [["w_ao_mmHg", "patient (demanded, w)"],
                                                                     ["sensor_p_ao_mmHg", "rig (measured, y)"]] },
  { title: "Reservoir levels", unit: "mm", series: [["sensor_h_lv_mm", "LV reservoir"],
                                                    ["sensor_h_ao_mm", "AO reservoir"]] },
  { title: "Flows", unit: "L/min", series: [["sensor_q_pump_L_min", "pump flow Q_p"],
                                            ["sensor_q_back_L_min", "backflow"]] },
];
const MARKED = new Set(["fault", "warning", "parameter", "rejected", "estop", "state"]);  // event kinds drawn on the plots
const LOOP = { volume: "v_lv_mL", patient: "w_lv_mmHg", rig: "sensor_p_lv_mmHg" };
const TREND = [  // per-beat metrics (app/engine/execution/metrics.py finish), each [label, value of a beat]
  { title: "Tracking error e* RMSE per beat", unit: "mmHg", series: [
    ["LV", (b) => b.metrics.p_lv.e_star_rmse_mmHg], ["AO", (b) => b.metrics.p_ao.e_star_rmse_mmHg]] },
  { title: "Pump flow per beat", unit: "L/min", series: [["mean", (b) => b.metrics.q_pump.mean_L_min],
                                                         ["minimum", (b) => b.metrics.q_pump.min_L_min]] },
  { title: "AO level per beat", unit: "mm", digits: 1, series: [["mean", (b) => b.metrics.h_ao.mean_mm]] },
  { title: "Heart rate per beat", unit: "bpm", digits: 1, series: [["60 / beat length",
                                                                    (b) => 60 / b.metrics.duration_s]] },
];
const OVERLAY = PLOTS.flatMap((p) => p.series.map(([name, label]) => ({ name, unit: p.unit,
  label: `${p.title.split(" — ")[0]}: ${label.split(" (")[0]}` })));
let opened = null;  // {detail, events, duration_s, bands, beats} of the run shown below the history
const picked = new Map();  // run id -> its summary (GET /runs), of the runs ticked for the overlay
let listed = new Map();    // run id -> its summary, of the runs listed now
let listings = 0;          // GET /runs asked so far (only the answer to the last one is shown)

const when = (utc) => (utc ? new Date(utc).toLocaleString(undefined, { timeZoneName: "short" }) : "—");
const num = (value, digits) => (Number.isFinite(value) ? value.toFixed(digits) : "—");
const pair = (a, b, digits) => `${num(a, digits)} / ${num(b, digits)}`;
const spread = (mean, std, digits) => `${num(mean, digits)} ± ${num(std, digits)}`;

// ---- history

function filterQuery() {
  const query = new URLSearchParams({ limit: String(LISTED) });
  if ($("rn-state").value) query.set("state", $("rn-state").value);
  if ($("rn-protocol").value.trim()) query.set("protocol", $("rn-protocol").value.trim());
  if ($("rn-from").value) query.set("created_from", new Date(`${$("rn-from").value}T00:00`).toISOString());
  if ($("rn-to").value) {  // to the end of that day, local time
    const end = new Date(`${$("rn-to").value}T00:00`);
    end.setDate(end.getDate() + 1);
    query.set("created_to", new Date(end.getTime() - 1).toISOString());
  }
  return query;
}

async function listRuns() {
  if ($("rn-from").value && $("rn-to").value && $("rn-to").value < $("rn-from").value) {
    $("rn-count").textContent = `The 'to' date ${$("rn-to").value} is before the 'from' date ${$("rn-from").value}.`;
    $("rn-list").tBodies[0].replaceChildren();
    return;
  }
  let runs;
  const asked = ++listings;
  try {
    runs = await api("GET", `/runs?${filterQuery()}`);
  } catch (error) {
    if (asked === listings) $("rn-count").textContent = `Could not list the runs: ${error.message}`;
    return;
  }
  if (asked !== listings) return;  // the filters changed while this answer was on its way
  const named = $("rn-protocol").value.trim(), known = [...$("rn-protocols").options].map((o) => o.value);
  const noMatch = named && !known.includes(named)
    ? `No run matches these filters: the protocol filter takes a whole name, such as ${known[0] || "partial-91"}.`
    : "No run matches these filters.";
  $("rn-count").textContent = !runs.length ? noMatch
    : runs.length === LISTED ? `The newest ${LISTED} matching runs.` : `${runs.length} matching run(s), newest first.`;
  listed = new Map(runs.map((run) => [run.id, run]));
  $("rn-list").tBodies[0].replaceChildren(...runs.map((run) => el("tr", { "data-id": run.id,
    class: opened && opened.detail.id === run.id ? "current" : "" },
    el("td", {}, el("button", { class: "rn-open", "data-id": run.id, type: "button" }, run.id)),
    el("td", {}, when(run.created_utc)), el("td", {}, `${run.protocol_name} rev ${run.protocol_revision}`),
    el("td", {}, DESIGNS[run.rig_design] || run.rig_design), el("td", {}, run.settings.controller || "—"),
    el("td", { class: run.state === "faulted" ? "faulted" : "" }, run.state), el("td", {}, run.fault_cause || ""),
    el("td", {}, el("input", { type: "checkbox", class: "rn-pick", "data-id": run.id,
                               "aria-label": `overlay run ${run.id}`, ...(picked.has(run.id) ? { checked: "" } : {}) })))));
}

async function loadProtocolNames() {
  try {
    const protocols = await api("GET", "/protocols");
    $("rn-protocols").replaceChildren(...protocols.map((p) => el("option", { value: p.name })));
  } catch (error) {
    window.hmcl.say(`Could not load the protocol names: ${error.message}`);
  }
}

// ---- one run

async function openRun(id) {
  let detail, events;
  try {
    [detail, events] = await Promise.all([api("GET", `/runs/${id}`), api("GET", `/runs/${id}/events`)]);
  } catch (error) {
    window.hmcl.say(`Could not open run ${id}: ${error.message}`);
    return;
  }
  const times = events.map((e) => e.t_s).filter(Number.isFinite);
  opened = { detail, events, duration_s: times.length ? Math.max(...times) : detail.elapsed_s, bands: [], beats: [] };
  for (const row of $("rn-list").tBodies[0].rows) row.classList.toggle("current", row.dataset.id === id);
  $("rn-title").textContent = `Run ${id}`;
  showSummary(detail);
  showDownloads();
  showEvents(events);
  $("rn-t0").value = "";
  $("rn-t1").value = "";
  $("rn-beat").value = "";
  $("rn-pv-status").textContent = "";
  for (const id of ["rn-plots", "rn-pv", "rn-trend"]) replaceCharts($(id));  // nothing of the run shown before
  $("rn-run").hidden = false;
  await Promise.all([showMetrics(id), plotSignals(), showBeats(id)]);
}

const stillOpen = (id) => opened && opened.detail.id === id;  // answers for a run no longer open are dropped

async function showMetrics(id) {
  $("rn-metrics").replaceChildren(el("p", { class: "hint" }, "Computing the metrics from the recording…"));
  let content, windows = [];
  try {
    windows = await api("GET", `/runs/${id}/metrics`);
    content = metricsTable(windows);
  } catch (error) {
    content = el("p", {}, `No metrics: ${error.message}`);
  }
  if (!stillOpen(id)) return;
  $("rn-metrics").replaceChildren(content);
  // the analysis windows, shaded on the plots (drawn again now that they are known)
  opened.bands.push(...windows.map((w) => ({ from: w.start_s, to: w.end_s, label: w.name })));
  for (const figure of $("rn-plots").querySelectorAll(".chart")) if (figure.plot) figure.plot.redraw(false);
}

function showSummary(d) {
  const entries = [
    ["Protocol", `${d.protocol_name} rev ${d.protocol_revision}`], ["Design", DESIGNS[d.rig_design] || d.rig_design],
    ["Controller", d.settings.controller || "—"], ["Driver", d.driver], ["State", d.state],
    ["Fault cause", d.fault_cause || "none"], ["Started", when(d.started_utc)], ["Ended", when(d.ended_utc)],
    ["Run time", fmt(opened.duration_s, 1, "s")], ["Operator", d.operator], ["Notes", d.settings.notes || "—"]];
  $("rn-summary").replaceChildren(...entries.flatMap(([name, value]) => [
    el("dt", {}, name), el("dd", { class: name === "State" && value === "faulted" ? "faulted" : "" }, value)]));
}

// Rows: analysis windows; columns as in Table 3.4 (errors RMSE / max, mmHg), then the AO level and the pinch valve.
function metricsTable(windows) {
  if (!windows.length) return el("p", {}, "No analysis window has finished in this run.");
  const valve = windows.some((w) => w.metrics && w.metrics.x_hv);
  const heads = ["Window", "e LV RMSE / max (mmHg)", "e AO RMSE / max (mmHg)", "e* LV RMSE / max (mmHg)",
                 "e* AO RMSE / max (mmHg)", "AO level mean ± std (mm)", "AO level max deviation (%)"];
  if (valve) heads.push("Pinch valve mean ± std (steps)");
  const rows = windows.map((w) => {
    const name = el("td", {}, w.name, el("br"), el("span", { class: "hint" },
                                                    `${num(w.start_s, 1)}–${fmt(w.end_s, 1, "s")}`));
    const m = w.metrics;
    if (!m) return el("tr", {}, name, el("td", { colspan: String(heads.length - 1) }, "no samples in the window"));
    const cells = [pair(m.p_lv.e_rmse_mmHg, m.p_lv.e_max_mmHg, 2), pair(m.p_ao.e_rmse_mmHg, m.p_ao.e_max_mmHg, 2),
                   pair(m.p_lv.e_star_rmse_mmHg, m.p_lv.e_star_max_mmHg, 2),
                   pair(m.p_ao.e_star_rmse_mmHg, m.p_ao.e_star_max_mmHg, 2),
                   spread(m.h_ao.mean_mm, m.h_ao.std_mm, 1), num(m.h_ao.max_dev_pct, 1)];
    if (valve) cells.push(m.x_hv ? spread(m.x_hv.mean_steps, m.x_hv.std_steps, 0) : "—");
    return el("tr", {}, name, ...cells.map((text) => el("td", { class: "rn-number" }, text)));
  });
  return el("table", { class: "rn-metrics" }, el("thead", {}, el("tr", {}, ...heads.map((h) => el("th", {}, h)))),
            el("tbody", {}, ...rows));
}

function eventText(e) {
  const parameter = window.hmcl.LIVE_PARAMETERS[e.message];
  if (e.kind === "parameter") {
    return [`${parameter ? parameter.label : e.message} changed`,
            `${window.hmcl.showParameter(e.message, e.old)} → ${window.hmcl.showParameter(e.message, e.new)}`];
  }
  return [e.message, e.kind === "state" ? `${e.old} → ${e.new}` : ""];
}

function showEvents(events) {
  $("rn-events").tBodies[0].replaceChildren(...events.map((e) => {
    const [text, change] = eventText(e);
    const at = Number.isFinite(e.t_s) ? el("button", { type: "button", class: "rn-at", "data-t": String(e.t_s),
                                                       title: `plot the ${2 * AROUND_S} s around it` }, fmt(e.t_s, 3, "s"))
      : "—";
    return el("tr", { class: `rn-${e.kind}` }, el("td", { title: when(e.wall_utc) }, at),
              el("td", {}, e.kind), el("td", {}, e.source), el("td", {}, text), el("td", {}, change));
  }));
}

// ---- downloads: links the browser saves itself, with the download cookie set just before each

const dataUrl = (id, query) => `${API}/runs/${encodeURIComponent(id)}/data?${query}`;

function showDownloads() {
  const id = opened.detail.id;
  $("rn-download-status").textContent = "";
  $("rn-downloads").replaceChildren(...FORMATS.map(([format, label]) => el("a", {
    class: "rn-download", "data-format": format, href: dataUrl(id, new URLSearchParams({ format })),
    download: `${id}.${format}` }, `Download ${label}`)));
}

// A click on a download link: first the cookie (POST /downloads/session, with the token), then the link's own
// download, which the browser streams to disk (no Blob, no copy in the page).
async function authorisedDownload(event) {
  const link = event.target.closest("a.rn-download");
  if (!link || !link.href) return;
  if (link.dataset.authorised) {
    delete link.dataset.authorised;
    return;  // the browser's download goes ahead
  }
  event.preventDefault();
  const status = link.id === "rn-window-csv" ? $("rn-plot-status") : $("rn-download-status");
  try {
    await api("POST", "/downloads/session", undefined, true);
  } catch (error) {
    status.textContent = `The download was not started: ${error.message}`;
    return;
  }
  status.textContent = `Downloading ${link.getAttribute("download")}: the browser saves it as it arrives.`;
  link.dataset.authorised = "1";
  link.click();
}

// ---- plots of the recorded signals

function parseCsv(text) {
  const lines = text.split("\n").map((line) => line.trim()).filter((line) => line && !line.startsWith("#"));
  const names = lines[0].split(",").map((name) => name.replace(/^"|"$/g, ""));
  const columns = Object.fromEntries(names.map((name) => [name, []]));
  for (const line of lines.slice(1)) line.split(",").forEach((v, i) => columns[names[i]].push(parseFloat(v)));
  return columns;
}

// The from/to fields as a run-time window [t0, t1] in s within 0–duration, or an Error in words.
function windowOf(fromId, toId, duration_s) {
  const t0 = $(fromId).value === "" ? 0 : Number($(fromId).value);
  const t1 = $(toId).value === "" ? duration_s : Number($(toId).value);
  if (!(t0 >= 0) || !(t1 > t0)) {
    return new Error(`'to' must be later than 'from' (run time 0–${fmt(duration_s, 1, "s")})`);
  }
  return [t0, t1];
}

// Columns of a run's recording in [t0, t1]: a min/max envelope of `points` points (minmax) or every n-th sample.
async function columnsOf(id, signals, [t0, t1], dt_s, points, minmax) {
  const every = Math.max(1, Math.ceil((t1 - t0) / (dt_s || 5e-4) / (minmax ? points / 2 : points)) || 1);
  const reduce = minmax && every > 1 ? "minmax" : "every";
  const query = new URLSearchParams({ format: "csv", every: String(every), reduce, t0: String(t0), t1: String(t1),
                                      signals: signals.join(",") });
  const response = await api("GET", `/runs/${id}/data?${query}`, undefined, true);
  return { columns: parseCsv(await response.text()), every, reduce };
}

function windowLink(id, [t0, t1]) {
  const link = $("rn-window-csv");
  link.href = dataUrl(id, new URLSearchParams({ format: "csv", t0: String(t0), t1: String(t1) }));
  link.setAttribute("download", `${id}_${t0}-${t1}s.csv`);
}

async function plotSignals() {
  const { detail, duration_s } = opened;
  const window = windowOf("rn-t0", "rn-t1", duration_s);
  if (window instanceof Error) {
    $("rn-plot-status").textContent = `Plot window: ${window.message}.`;
    return;
  }
  windowLink(detail.id, window);
  $("rn-plot-status").textContent = "Loading the recording…";
  let got;
  try {
    got = await columnsOf(detail.id, PLOTS.flatMap((p) => p.series.map(([name]) => name)), window,
                          detail.settings.dt_s, PLOT_POINTS, true);
  } catch (error) {
    got = error;
  }
  if (!stillOpen(detail.id)) return;
  if (got instanceof Error) {
    $("rn-plot-status").textContent = `No plot: ${got.message}`;
    replaceCharts($("rn-plots"));
    return;
  }
  const { columns, every, reduce } = got, t = columns.t_s || [];
  $("rn-plot-status").textContent = t.length < 2 ? "The recording holds no samples in this window."
    : reduce === "minmax" ? `${t.length} points per signal: the minimum and maximum of every ${every} engine steps.`
    : `${t.length} samples per signal, every engine step.`;
  const markers = opened.events.filter((e) => MARKED.has(e.kind) && Number.isFinite(e.t_s))
    .map((e) => ({ t: e.t_s, kind: e.kind }));
  replaceCharts($("rn-plots"), ...(t.length < 2 ? [] : PLOTS.map((p) => timeChart({
    title: p.title, unit: p.unit, t, markers, bands: opened.bands, group: "run",
    series: p.series.map(([name, label]) => ({ label, values: columns[name] || [] })) }))));
}

// ---- the PV loop of one beat or of the plotted window

async function showLoop(scope) {
  const { detail, beats, duration_s } = opened;
  let window, what;
  if (scope === "beat") {
    const k = beats.findIndex((b) => b.beat === Number($("rn-beat").value));
    if (k < 0) {
      $("rn-pv-status").textContent = beats.length ? `Beat: choose one of ${beats[0].beat}–${beats.at(-1).beat}.`
        : "No complete beat is recorded.";
      return;
    }
    const b = beats[k];
    window = [b.start_s, k + 1 < beats.length ? beats[k + 1].start_s : b.start_s + b.metrics.duration_s];
    what = `beat ${b.beat}`;
  } else {
    window = windowOf("rn-t0", "rn-t1", duration_s);
    if (window instanceof Error) {
      $("rn-pv-status").textContent = `Plot window: ${window.message}.`;
      return;
    }
    what = "the plotted window";
  }
  $("rn-pv-status").textContent = "Loading the recording…";
  let got;
  try {
    got = await columnsOf(detail.id, Object.values(LOOP), window, detail.settings.dt_s, LOOP_POINTS, false);
  } catch (error) {
    got = error;
  }
  if (!stillOpen(detail.id)) return;
  if (got instanceof Error) {
    $("rn-pv-status").textContent = `No PV loop: ${got.message}`;
    replaceCharts($("rn-pv"));
    return;
  }
  const c = got.columns, volume = c[LOOP.volume] || [];
  $("rn-pv-status").textContent = `${what}: ${fmt(window[0], 3, "s")} to ${fmt(window[1], 3, "s")}, `
    + `${volume.length} samples${got.every > 1 ? ` (every ${got.every}th engine step)` : ""}. The volume is the `
    + "virtual patient's; the rig's measured LV pressure is drawn against it.";
  replaceCharts($("rn-pv"), xyChart({
    title: `PV loop, ${what}`, dataTitle: "PV loop", xLabel: "LV volume (mL)", yLabel: "LV pressure (mmHg)",
    series: [{ label: "patient (demanded, w)", x: volume, y: c[LOOP.patient] || [] },
             { label: "rig (measured, y)", x: volume, y: c[LOOP.rig] || [] }] }));
}

// ---- the per-beat trend

async function showBeats(id) {
  $("rn-trend-status").textContent = "Computing the beats from the recording…";
  let beats;
  try {
    beats = (await api("GET", `/runs/${id}/beats?last=1000000`)).filter((b) => b.metrics);
  } catch (error) {
    beats = error;
  }
  if (!stillOpen(id)) return;
  if (beats instanceof Error) {
    $("rn-trend-status").textContent = `No beat trend: ${beats.message}`;
    return;
  }
  opened.beats = beats;
  $("rn-beat").min = beats.length ? String(beats[0].beat) : "1";
  $("rn-beat").max = beats.length ? String(beats.at(-1).beat) : "1";
  $("rn-trend-status").textContent = beats.length < 2 ? "Fewer than two complete beats are recorded."
    : `${beats.length} complete beats; beats in which the LV sucked are marked.`;
  const t = beats.map((b) => b.start_s);
  const markers = beats.filter((b) => b.suction).map((b) => ({ t: b.start_s, kind: "warning" }));
  replaceCharts($("rn-trend"), ...(beats.length < 2 ? [] : TREND.map((p) => timeChart({
    title: p.title, unit: p.unit, t, markers, group: "run", digits: p.digits, xLabel: "beat start, run time (s)",
    series: p.series.map(([label, value]) => ({ label, values: beats.map(value) })) }))));
  if (beats.length && $("rn-beat").value === "") {
    $("rn-beat").value = String(beats.at(-1).beat);
    await showLoop("beat");
  }
}

// ---- overlay of a signal of two or more runs on run time

async function overlay() {
  const signal = OVERLAY.find((s) => s.name === $("rn-ov-signal").value);
  const runs = [...picked.values()];
  if (runs.length < 2) {
    $("rn-ov-status").textContent = "Tick two or more runs in the history to overlay them.";
    return;
  }
  $("rn-ov-status").textContent = `Loading ${runs.length} recordings…`;
  let longest;
  try {  // each run's length: the time of its last state change (its end)
    const logs = await Promise.all(runs.map((r) => api("GET", `/runs/${r.id}/events?kind=state`)));
    longest = Math.max(...logs.flat().map((e) => e.t_s).filter(Number.isFinite));
  } catch (error) {
    $("rn-ov-status").textContent = `No overlay: ${error.message}`;
    return;
  }
  const window = windowOf("rn-ov-t0", "rn-ov-t1", longest);
  if (window instanceof Error) {
    $("rn-ov-status").textContent = `Overlay window: ${window.message}.`;
    return;
  }
  const got = await Promise.all(runs.map((r) => columnsOf(r.id, [signal.name], window, r.settings.dt_s,
                                                          PLOT_POINTS, true).catch((error) => error)));
  const failed = runs.filter((r, i) => got[i] instanceof Error).map((r, i) => `${r.id}: ${got[i].message}`);
  const shown = runs.map((r, i) => ({ run: r, got: got[i] })).filter(({ got }) => !(got instanceof Error)
                                                                     && (got.columns.t_s || []).length > 1);
  $("rn-ov-status").textContent = `${shown.length} of ${runs.length} runs overlaid on run time`
    + (failed.length ? `; not shown: ${failed.join("; ")}` : ".");
  const { t, series } = aligned(shown.map(({ run, got }) => ({
    label: `${run.id} (${run.protocol_name})`, t: got.columns.t_s, values: got.columns[signal.name] || [] })));
  replaceCharts($("rn-ov-plot"), timeChart({ title: signal.label, unit: signal.unit, t, series,
                                              dataTitle: "overlay" }));
}

// ---- the page

$("rn-filters").addEventListener("submit", (event) => {
  event.preventDefault();
  listRuns();
});
for (const id of ["rn-state", "rn-from", "rn-to"]) $(id).addEventListener("change", listRuns);
$("rn-list").addEventListener("click", (event) => {
  const button = event.target.closest("button.rn-open");
  if (button) openRun(button.dataset.id);
});
$("rn-list").addEventListener("change", (event) => {
  const box = event.target.closest("input.rn-pick");
  if (!box) return;
  if (box.checked) picked.set(box.dataset.id, listed.get(box.dataset.id)); else picked.delete(box.dataset.id);
});
$("runs").addEventListener("click", authorisedDownload);
$("rn-window").addEventListener("submit", (event) => {
  event.preventDefault();
  plotSignals();
});
$("rn-events").addEventListener("click", (event) => {  // an event's time: its surroundings on the plots
  const button = event.target.closest("button.rn-at");
  if (!button) return;
  const t = Number(button.dataset.t);
  $("rn-t0").value = String(Math.max(0, t - AROUND_S).toFixed(3) * 1);
  $("rn-t1").value = String(Math.min(opened.duration_s, t + AROUND_S).toFixed(3) * 1);
  $("rn-window").scrollIntoView({ block: "start" });
  plotSignals();
});
$("rn-whole").addEventListener("click", () => {
  $("rn-t0").value = "";
  $("rn-t1").value = "";
  plotSignals();
});
$("rn-pv-form").addEventListener("submit", (event) => {
  event.preventDefault();
  showLoop("beat");
});
$("rn-pv-window").addEventListener("click", () => showLoop("window"));
$("rn-overlay-form").addEventListener("submit", (event) => {
  event.preventDefault();
  overlay();
});
$("rn-ov-signal").replaceChildren(...OVERLAY.map((s) => el("option", { value: s.name }, `${s.label} (${s.unit})`)));
$("rn-ov-signal").value = "sensor_p_lv_mmHg";

window.hmcl.pages.runs = {
  async show() {
    if (!$("rn-protocols").options.length) loadProtocolNames();
    await listRuns();
  },
};
})();
