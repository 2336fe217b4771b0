// hmcl dashboard, the Live page's waveforms and trend strip (window.hmcl.live), fed by app.js: `feed(message)` with
// each `data` message of the telemetry WebSocket (/api/v1/stream, STREAM_SIGNALS at STREAM_SAMPLE_HZ, clinical
// units), `showRun(detail)` with each poll of the run (its beats are read from GET /runs/{id}/beats as they end),
// `setSegments(segments)` with the protocol's segments (markers on the time axes). Labels are clinical; the
// engineering names (w, y, e*) show with the Details toggle (a body class, kept in localStorage).
"use strict";
(() => {
const { api, $ } = window.hmcl;
const { liveChart, replaceCharts } = window.hmcl.draw;

const STREAM_SIGNALS = ["sensor_p_lv_Pa", "w_lv_Pa", "sensor_p_ao_Pa", "w_ao_Pa", "sensor_q_pump_m3_s", "sensor_h_lv_m",
                        "sensor_h_ao_m", "w_h_ao_m", "hr_bpm", "command_pump_speed_Hz"];
const STREAM_RATE_HZ = 10, STREAM_SAMPLE_HZ = 100;  // 15 kB/s of JSON (benchmarks/live_stream_load.py)
const KEEP_S = 30;  // samples kept: the longest window shown, and beats are averaged up to ~1 s after they end
const DETAILS_KEY = "hmcl_details";
const TARGET = "#111", RIG_LV = "#e57373", RIG_AO = "#64b5f6";

// Waveform charts: columns of the stream (clinical names), label words and engineering names. The target comes
// last so it is drawn over the measurement (black, dashed, thicker than the measured line is visible around it).
const WAVES = [
  { title: "LV pressure", unit: "mmHg", series: [
    { column: "sensor_p_lv_mmHg", label: "rig (measured)", eng: "y_LV", colour: RIG_LV, width: 3 },
    { column: "w_lv_mmHg", label: "Target — patient", eng: "w_LV", colour: TARGET, width: 1.6, dash: [6, 3] }] },
  { title: "Aortic pressure", unit: "mmHg", series: [
    { column: "sensor_p_ao_mmHg", label: "rig (measured)", eng: "y_AO", colour: RIG_AO, width: 3 },
    { column: "w_ao_mmHg", label: "Target — patient", eng: "w_AO", colour: TARGET, width: 1.6, dash: [6, 3] }] },
  { title: "Pump flow", unit: "L/min", digits: 2, series: [
    { column: "sensor_q_pump_L_min", label: "HeartMate 3 flow", eng: "Q_p", colour: "#2e7d32", width: 2 }] },
  { title: "Reservoir levels", unit: "mm", series: [
    { column: "sensor_h_lv_mm", label: "LV reservoir", eng: "h_LV", colour: RIG_LV, width: 2 },
    { column: "sensor_h_ao_mm", label: "AO reservoir", eng: "h_AO", colour: RIG_AO, width: 2 },
    { column: "w_h_ao_mm", label: "Target — AO level", eng: "w_h,AO", colour: TARGET, width: 1.4, dash: [6, 3] }] },
];
// The trend strip: one value per complete beat (key of trendRow), on the beat's start time.
const TRENDS = [
  { title: "Mean aortic pressure", unit: "mmHg", minSpan: 10, series: [{ key: "pao", label: "mean", eng: "mean y_AO" }] },
  { title: "LV pressure max / min", unit: "mmHg", minSpan: 20, series: [
    { key: "plvMax", label: "max", eng: "max y_LV", colour: "#c62828" },
    { key: "plvMin", label: "min", eng: "min y_LV", colour: "#ef9a9a" }] },
  { title: "Pump flow", unit: "L/min", digits: 2, minSpan: 1, series: [{ key: "qp", label: "mean", eng: "mean Q_p",
                                                                          colour: "#2e7d32" }] },
  { title: "Heart rate", unit: "bpm", digits: 0, minSpan: 10, series: [{ key: "hr", label: "beat",
                                                                          eng: "60 / beat length", colour: "#6a1b9a" }] },
  { title: "Tracking error", unit: "mmHg", digits: 2, minSpan: 0.5, series: [
    { key: "eLv", label: "LV", eng: "e*_LV RMSE", colour: "#c62828" },
    { key: "eAo", label: "aortic", eng: "e*_AO RMSE", colour: "#1565c0" }] },
  { title: "AO reservoir level", unit: "mm", digits: 1, minSpan: 2, series: [{ key: "hao", label: "mean",
                                                                             eng: "mean h_AO", colour: "#1565c0" }] },
];

let samples = empty(), beats = [], runId = null, lastBeat = 0, reading = false, markers = [];
let waveCharts = [], trendCharts = [], paused = false;

function empty() {
  return Object.fromEntries(["t_s", ...WAVES.flatMap((w) => w.series.map((s) => s.column))].map((c) => [c, []]));
}

const details = () => document.body.classList.contains("details");
const labelOf = (s) => (details() ? `${s.label} (${s.eng})` : s.label);

function build() {
  waveCharts = WAVES.map((w) => liveChart({ title: w.title, unit: w.unit, digits: w.digits, height: 170,
    series: w.series.map((s) => ({ label: labelOf(s), colour: s.colour, width: s.width, dash: s.dash })) }));
  trendCharts = TRENDS.map((w) => liveChart({ title: w.title, unit: w.unit, digits: w.digits, height: 120,
    minSpan: w.minSpan,
    xLabel: "beat start (s)", series: w.series.map((s) => ({ label: labelOf(s), colour: s.colour, width: 1.6 })) }));
  replaceCharts($("waves-plots"), ...waveCharts);
  replaceCharts($("trend-plots"), ...trendCharts);
  draw();
  drawTrend();
}

// The waveforms: the newest `#wave-seconds` s of the samples, unless paused (the samples still arrive).
function draw() {
  if (paused) return;
  const t = samples.t_s, n = t.length;
  const from = n ? t[n - 1] - Number($("wave-seconds").value) : 0;
  let i0 = 0;
  while (i0 < n && t[i0] < from) i0++;
  waveCharts.forEach((chart, i) => chart.update(t.slice(i0),
    WAVES[i].series.map((s) => samples[s.column].slice(i0)), markers));
}

function drawTrend() {
  const t = beats.map((b) => b.start_s);
  trendCharts.forEach((chart, i) => chart.update(t, TRENDS[i].series.map((s) => beats.map((b) => b[s.key])), markers));
  $("trend-note").textContent = !beats.length ? "no complete beat yet" : `${beats.length} beats of run ${runId}`
    + (beats[0].pao === null ? " (the pressures of the beats since this page opened)" : "");
}

function reset(id) {
  runId = id;
  paused = false;
  $("wave-pause").textContent = "Pause";
  $("wave-pause").setAttribute("aria-pressed", "false");
  samples = empty();
  beats = [];
  lastBeat = 0;
  draw();
  drawTrend();
}

// A `data` message of the stream (its run's samples only, in order).
function feed(message) {
  if (message.run_id !== runId) reset(message.run_id);
  samples.t_s.push(...message.t_s);
  for (const column in samples) if (column !== "t_s") samples[column].push(...message.signals[column]);
  const t = samples.t_s, old = t.findIndex((v) => v >= t[t.length - 1] - KEEP_S);
  if (old > 0) for (const column in samples) samples[column].splice(0, old);
  draw();
}

// Mean, max and min of a stream column over [t0, t1) s, or nulls when the stream does not cover it.
function over(column, t0, t1) {
  const t = samples.t_s, values = samples[column];
  if (!t.length || t[0] > t0 || t[t.length - 1] < t1 - 0.05) return { mean: null, max: null, min: null };
  let sum = 0, n = 0, max = -Infinity, min = Infinity;
  for (let i = 0; i < t.length; i++) {
    if (t[i] < t0 || t[i] >= t1 || values[i] === null) continue;
    sum += values[i]; n++;
    max = Math.max(max, values[i]); min = Math.min(min, values[i]);
  }
  return n ? { mean: sum / n, max, min } : { mean: null, max: null, min: null };
}

// One trend row of a beat of GET /runs/{id}/beats: the server's per-beat metrics (MODEL.md §9), the pressures from
// the stream's samples inside the beat (null before the page was open); its heart rate, 60 s over the time to the
// next beat's start, comes with that beat.
function trendRow(beat) {
  const m = beat.metrics || {}, end = beat.start_s + (m.duration_s || 0);
  const pao = over("sensor_p_ao_mmHg", beat.start_s, end), plv = over("sensor_p_lv_mmHg", beat.start_s, end);
  const get = (group, field) => (m[group] && Number.isFinite(m[group][field]) ? m[group][field] : null);
  return { beat: beat.beat, start_s: beat.start_s, pao: pao.mean, plvMax: plv.max, plvMin: plv.min,
           qp: get("q_pump", "mean_L_min"), hao: get("h_ao", "mean_mm"), hr: null,
           eLv: get("p_lv", "e_star_rmse_mmHg"), eAo: get("p_ao", "e_star_rmse_mmHg") };
}

// Each poll of the run: a new run starts an empty strip; beats that ended since the last read are read and added.
async function showRun(detail) {
  if (!detail) return;
  if (detail.id !== runId) reset(detail.id);
  const newest = detail.latest_beat ? detail.latest_beat.beat : 0;
  if (newest <= lastBeat || reading) return;
  reading = true;
  try {
    // `last` counts back from the server's newest beat, which may be newer than the poll's: a margin of 3 beats
    // keeps the one after lastBeat in the answer (the ones already shown are skipped below)
    const ask = Math.min(600, newest - lastBeat + 3);
    const fresh = await api("GET", `/runs/${encodeURIComponent(detail.id)}/beats?last=${ask}`);
    if (detail.id !== runId) return;
    for (const beat of fresh) {
      if (beat.beat <= lastBeat) continue;
      const before = beats[beats.length - 1];
      if (before && before.beat === beat.beat - 1) before.hr = 60 / (beat.start_s - before.start_s);
      beats.push(trendRow(beat));
    }
    beats.splice(0, Math.max(0, beats.length - 600));
    lastBeat = Math.max(lastBeat, ...fresh.map((b) => b.beat));
    drawTrend();
  } catch (error) {
    $("trend-note").textContent = `could not read the beats: ${error.message}`;
  } finally {
    reading = false;
  }
}

// The protocol's segments ([{name, duration_s}]): a marker at each one's start after the first on every time axis
// (the first starts with the run, at the axis).
function setSegments(segments) {
  const next = [];
  let start = 0;
  for (const s of segments || []) {
    if (start > 0) next.push({ t: start, kind: "segment", label: s.name });
    start += s.duration_s;
  }
  if (JSON.stringify(next) === JSON.stringify(markers)) return;
  markers = next;
  draw();
  drawTrend();
}

// The newest complete beat's row (the Last-beat panel), or null.
const latest = () => (beats.length ? beats[beats.length - 1] : null);

// The AO level's target now (w_h,AO of the newest sample), mm, or null before the first.
const levelTarget = () => (samples.w_h_ao_mm.length ? samples.w_h_ao_mm[samples.w_h_ao_mm.length - 1] : null);

// The Details toggle: engineering names beside the clinical words, on every page, kept over reloads.
function setDetails(on) {
  document.body.classList.toggle("details", on);
  localStorage.setItem(DETAILS_KEY, on ? "1" : "0");
  $("details").checked = on;
  build();
}

$("details").addEventListener("change", () => setDetails($("details").checked));
$("wave-seconds").addEventListener("change", draw);
$("wave-pause").addEventListener("click", () => {
  paused = !paused;
  $("wave-pause").textContent = paused ? "Resume" : "Pause";
  $("wave-pause").setAttribute("aria-pressed", String(paused));
  draw();
});
document.body.classList.toggle("details", localStorage.getItem(DETAILS_KEY) === "1");
$("details").checked = details();
build();

window.hmcl.live = { STREAM_SIGNALS, STREAM_RATE_HZ, STREAM_SAMPLE_HZ, feed, showRun, setSegments, latest,
                     levelTarget };
})();
