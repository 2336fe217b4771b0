// hmcl dashboard, Runs page (registers hmcl.pages.runs): the run history filtered by state, protocol and
// creation date (GET /runs); for the run opened from it, its summary, the metrics of its analysis windows in
// the shape of the thesis's Table 3.4 (GET /runs/{id}/metrics), its event log (GET /runs/{id}/events),
// inline-SVG plots of its recorded signals (a CSV export decimated with `every=`) and downloads of the whole
// recording in every export format (fetched with the token in the Authorization header, saved from a Blob).
"use strict";
(() => {
const { api, $, fmt } = window.hmcl;
const { el, timeChart } = window.hmcl.draw;
const FORMATS = [["csv", "CSV"], ["parquet", "Parquet"], ["mat", "MATLAB .mat"], ["h5", "HDF5"]];
const DESIGNS = { atraumatic: "atraumatic (pinch valve)", sota: "state of the art (gear pump)" };
const LISTED = 200;
const PLOT_POINTS = 2000;  // points per plotted signal at most (min/max pairs of blocks of engine steps)
const PLOTS = [            // recorded signals by their clinical column names (app/store/clinical.py)
  { title: "LV pressure", unit: "mmHg", series: [["w_lv_mmHg", "w (demanded by the patient)"],
                                                 ["sensor_p_lv_mmHg", "y (measured)"]] },
  { title: "Aortic pressure", unit: "mmHg", series: [["w_ao_mmHg", "w (demanded by the patient)"],
                                                     ["sensor_p_ao_mmHg", "y (measured)"]] },
  { title: "Reservoir levels", unit: "mm", series: [["sensor_h_lv_mm", "LV reservoir"],
                                                    ["sensor_h_ao_mm", "AO reservoir"]] },
  { title: "Flows", unit: "L/min", series: [["sensor_q_pump_L_min", "pump flow Q_p"],
                                            ["sensor_q_back_L_min", "backflow"]] },
];
let opened = null;  // {detail, events, duration_s} of the run shown below the history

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
  try {
    runs = await api("GET", `/runs?${filterQuery()}`);
  } catch (error) {
    $("rn-count").textContent = `Could not list the runs: ${error.message}`;
    return;
  }
  const named = $("rn-protocol").value.trim(), known = [...$("rn-protocols").options].map((o) => o.value);
  const noMatch = named && !known.includes(named)
    ? `No run matches these filters: the protocol filter takes a whole name, such as ${known[0] || "partial-91"}.`
    : "No run matches these filters.";
  $("rn-count").textContent = !runs.length ? noMatch
    : runs.length === LISTED ? `The newest ${LISTED} matching runs.` : `${runs.length} matching run(s), newest first.`;
  $("rn-list").tBodies[0].replaceChildren(...runs.map((run) => el("tr", { "data-id": run.id,
    class: opened && opened.detail.id === run.id ? "current" : "" },
    el("td", {}, el("button", { class: "rn-open", "data-id": run.id, type: "button" }, run.id)),
    el("td", {}, when(run.created_utc)), el("td", {}, `${run.protocol_name} rev ${run.protocol_revision}`),
    el("td", {}, DESIGNS[run.rig_design] || run.rig_design), el("td", {}, run.settings.controller || "—"),
    el("td", { class: run.state === "faulted" ? "faulted" : "" }, run.state), el("td", {}, run.fault_cause || ""))));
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
  opened = { detail, events, duration_s: times.length ? Math.max(...times) : detail.elapsed_s };
  for (const row of $("rn-list").tBodies[0].rows) row.classList.toggle("current", row.dataset.id === id);
  $("rn-title").textContent = `Run ${id}`;
  showSummary(detail);
  showDownloads();
  showEvents(events);
  $("rn-t0").value = "";
  $("rn-t1").value = "";
  $("rn-run").hidden = false;
  await Promise.all([showMetrics(id), plotSignals()]);
}

const stillOpen = (id) => opened && opened.detail.id === id;  // answers for a run no longer open are dropped

async function showMetrics(id) {
  $("rn-metrics").replaceChildren(el("p", { class: "hint" }, "Computing the metrics from the recording…"));
  let content;
  try {
    content = metricsTable(await api("GET", `/runs/${id}/metrics`));
  } catch (error) {
    content = el("p", {}, `No metrics: ${error.message}`);
  }
  if (stillOpen(id)) $("rn-metrics").replaceChildren(content);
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
    return el("tr", { class: `rn-${e.kind}` }, el("td", { title: when(e.wall_utc) }, fmt(e.t_s, 3, "s")),
              el("td", {}, e.kind), el("td", {}, e.source), el("td", {}, text), el("td", {}, change));
  }));
}

// ---- downloads: the whole recording in each export format

function showDownloads() {
  $("rn-download-status").textContent = "";
  $("rn-downloads").replaceChildren(...FORMATS.map(([format, label]) => el("button", {
    type: "button", class: "rn-download", "data-format": format }, `Download ${label}`)));
}

async function download(format) {
  const id = opened.detail.id, label = FORMATS.find(([f]) => f === format)[1];
  $("rn-download-status").textContent = `Preparing the ${label} export of run ${id}…`;
  let response, blob;
  try {
    response = await api("GET", `/runs/${id}/data?format=${format}`, undefined, true);
    blob = await response.blob();
  } catch (error) {
    $("rn-download-status").textContent = `The ${label} export failed: ${error.message}`;
    return;
  }
  const named = /filename="([^"]+)"/.exec(response.headers.get("Content-Disposition") || "");
  const link = el("a", { href: URL.createObjectURL(blob), download: named ? named[1] : `${id}.${format}` });
  document.body.append(link);
  link.click();
  link.remove();
  setTimeout(() => URL.revokeObjectURL(link.href), 60_000);
  $("rn-download-status").textContent = `Saved ${link.download} (${fmt(blob.size / 1e6, 2, "MB")}).`;
}

// ---- plots of the recorded signals

function parseCsv(text) {
  const lines = text.split("\n").map((line) => line.trim()).filter((line) => line && !line.startsWith("#"));
  const names = lines[0].split(",").map((name) => name.replace(/^"|"$/g, ""));
  const columns = Object.fromEntries(names.map((name) => [name, []]));
  for (const line of lines.slice(1)) line.split(",").forEach((v, i) => columns[names[i]].push(parseFloat(v)));
  return columns;
}

async function plotSignals() {
  const { detail, duration_s } = opened;
  const t0 = $("rn-t0").value === "" ? 0 : Number($("rn-t0").value);
  const t1 = $("rn-t1").value === "" ? duration_s : Number($("rn-t1").value);
  if (!(t0 >= 0) || !(t1 > t0)) {
    $("rn-plot-status").textContent = "Plot window: 'to' must be later than 'from' "
                                      + `(run time 0–${fmt(duration_s, 1, "s")}).`;
    return;
  }
  // Blocks of `every` engine steps, each plotted as its minimum and maximum: no heartbeat's peak is lost to thinning.
  const every = Math.max(1, Math.ceil((t1 - t0) / (detail.settings.dt_s || 5e-4) / (PLOT_POINTS / 2)) || 1);
  const reduce = every > 1 ? "minmax" : "every";
  const query = new URLSearchParams({ format: "csv", every: String(every), reduce, t0: String(t0),
                                      signals: PLOTS.flatMap((p) => p.series.map(([name]) => name)).join(",") });
  if ($("rn-t1").value !== "") query.set("t1", String(t1));
  $("rn-plot-status").textContent = "Loading the recording…";
  let columns;
  try {
    const response = await api("GET", `/runs/${detail.id}/data?${query}`, undefined, true);
    columns = parseCsv(await response.text());
  } catch (error) {
    columns = error;
  }
  if (!stillOpen(detail.id)) return;
  if (columns instanceof Error) {
    $("rn-plot-status").textContent = `No plot: ${columns.message}`;
    $("rn-plots").replaceChildren();
    return;
  }
  const t = columns.t_s || [];
  $("rn-plot-status").textContent = t.length < 2 ? "The recording holds no samples in this window."
    : reduce === "minmax" ? `${t.length} points per signal: the minimum and maximum of every ${every} engine steps.`
    : `${t.length} samples per signal, every engine step.`;
  $("rn-plots").replaceChildren(...(t.length < 2 ? [] : PLOTS.map((p) => chart(p, t, columns))));
}

function chart(plot, t, columns) {
  const series = plot.series.map(([name, label]) => ({ label, values: columns[name] || [] }))
    .filter((s) => s.values.some(Number.isFinite));
  return timeChart({ title: plot.title, unit: plot.unit, t, series });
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
$("rn-downloads").addEventListener("click", (event) => {
  const button = event.target.closest("button.rn-download");
  if (button) download(button.dataset.format);
});
$("rn-window").addEventListener("submit", (event) => {
  event.preventDefault();
  plotSignals();
});

window.hmcl.pages.runs = {
  async show() {
    if (!$("rn-protocols").options.length) loadProtocolNames();
    await listRuns();
  },
};
})();
