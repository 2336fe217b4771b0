// hmcl dashboard, shared drawing helpers (window.hmcl.draw): a DOM element builder and plots on the vendored uPlot
// (web/vendor/uplot, loaded before this file; nothing from the network). timeChart: signals against time, with event
// markers and shaded time windows, a live legend, zoom by dragging (double-click resets) and a cursor shared by
// the charts of one `group`; liveChart: one fed as data arrive (live.js); xyChart: loops of one quantity against
// another (the PV loop); figure: the resizing frame of a page's own uPlot (studies.js). Used by protocols.js,
// runs.js, live.js and studies.js. Each figure holds its uPlot as `figure.plot` once it is laid out (uPlot needs a
// width in pixels).
"use strict";
(() => {
const COLOURS = ["#2e86c1", "#c0392b", "#1e8449", "#8e44ad", "#d68910", "#17202a"];
const MARKS = {  // event kind -> colour and legend words of its marker line
  fault: ["#c0392b", "fault"], warning: ["#d68910", "warning"], parameter: ["#1a5490", "parameter change"],
  estop: ["#8e44ad", "E-stop"], rejected: ["#8e44ad", "change refused"], state: ["#7f8c8d", "state change"],
  segment: ["#1d2a3a", "segment start"],
};
const BAND_FILL = "rgba(39, 174, 96, 0.12)";
const HEIGHT = 230;  // plot height in CSS pixels, axes included
const plain = (value) => String(Number(value.toPrecision(6)));  // as Python's :g, for numbers in words

function el(tag, attrs, ...children) {
  const node = document.createElement(tag);
  for (const [name, value] of Object.entries(attrs || {})) node.setAttribute(name, value);
  node.append(...children.filter((child) => child !== null && child !== undefined));
  return node;
}

const reading = (unit, digits = 2) => (u, v) => (v === null || v === undefined ? "—" : `${v.toFixed(digits)} ${unit}`);
const finiteOrNull = (values) => Array.from(values, (v) => (v === undefined || Number.isFinite(v) ? v : null));

// A <figure class="chart"> whose uPlot `make(width, height, holder)` builds once the figure has a width, resized
// with it; heightOf(width): the plot's height in CSS pixels.
function figure({ title, unit, dataTitle }, make, after = [], heightOf = () => HEIGHT) {
  const holder = el("div", { class: "chart-plot" });
  const node = el("figure", { class: "chart", "data-title": dataTitle || title },
                  el("figcaption", {}, unit ? `${title} (${unit})` : title), holder, ...after);
  node.observer = new ResizeObserver(() => {
    const width = Math.floor(holder.clientWidth);
    if (!width) return;  // not laid out (a hidden page)
    if (!node.plot) node.plot = make(width, heightOf(width), holder);
    else if (node.plot.width !== width) node.plot.setSize({ width, height: heightOf(width) });
  });
  node.observer.observe(holder);
  return node;
}

// container.replaceChildren(...nodes), the charts it held destroyed first (a uPlot listens on the window until then).
function replaceCharts(container, ...nodes) {
  for (const chart of container.querySelectorAll(".chart")) {
    if (chart.observer) chart.observer.disconnect();
    if (chart.plot) chart.plot.destroy();
  }
  container.replaceChildren(...nodes);
}

// Shaded time windows (bands [{from, to, label}], s) behind the lines, labelled at the top of the plot area.
function drawBands(u, bands) {
  const { ctx, bbox } = u;
  ctx.save();
  ctx.font = `${11 * devicePixelRatio}px system-ui, sans-serif`;
  ctx.textBaseline = "top";
  for (const { from, to, label } of bands) {
    const x0 = Math.max(bbox.left, u.valToPos(from, "x", true)), x1 = Math.min(bbox.left + bbox.width,
                                                                               u.valToPos(to, "x", true));
    if (x1 <= x0) continue;
    ctx.fillStyle = BAND_FILL;
    ctx.fillRect(x0, bbox.top, x1 - x0, bbox.height);
    ctx.fillStyle = "#1e6b3a";
    if (label) ctx.fillText(label, x0 + 3 * devicePixelRatio, bbox.top + 2 * devicePixelRatio, x1 - x0);
  }
  ctx.restore();
}

// A vertical line across the plot area at canvas x, in `colour`, with `dash` (canvas pixels; [] solid); the fill
// colour is set too, for a label beside it.
function verticalLine(u, x, colour, dash) {
  const { ctx, bbox } = u;
  ctx.strokeStyle = ctx.fillStyle = colour;
  ctx.setLineDash(dash);
  ctx.beginPath();
  ctx.moveTo(x, bbox.top);
  ctx.lineTo(x, bbox.top + bbox.height);
  ctx.stroke();
}

// Event markers ([{t, kind, label}], s): a vertical line each, dashed but for faults, in the colour of its kind,
// with its label (if any) at the top of the plot area.
function drawMarkers(u, markers) {
  const { ctx, bbox } = u;
  ctx.save();
  ctx.lineWidth = 1.5 * devicePixelRatio;
  ctx.font = `${11 * devicePixelRatio}px system-ui, sans-serif`;
  ctx.textBaseline = "top";
  for (const { t, kind, label } of markers) {
    const x = Math.round(u.valToPos(t, "x", true));
    if (x < bbox.left || x > bbox.left + bbox.width) continue;
    verticalLine(u, x, (MARKS[kind] || MARKS.state)[0],
                 kind === "fault" ? [] : [5 * devicePixelRatio, 4 * devicePixelRatio]);
    if (label) ctx.fillText(label, x + 3 * devicePixelRatio, bbox.top + 2 * devicePixelRatio);
  }
  ctx.restore();
}

// What the shading and the marker lines of a chart mean, in words: the <p> below it, filled again by `update()`
// when the windows became known after the chart was made (they may come later than its data).
function key(markers, bands) {
  const node = el("p", { class: "chart-key" });
  let shown = -1;
  const update = () => {
    if (shown === bands.length) return;
    shown = bands.length;
    const kinds = [...new Set(markers.map((m) => m.kind))].filter((kind) => MARKS[kind]);
    node.replaceChildren(...kinds.map((kind) => el("span", {}, el("span", { class: "chart-mark", style:
      `border-color:${MARKS[kind][0]};${kind === "fault" ? "" : "border-left-style:dashed"}` }), MARKS[kind][1])));
    if (bands.length) node.prepend(el("span", {}, el("span", { class: "chart-band" }), "analysis window"));
    node.hidden = !node.childElementCount;
  };
  update();
  return { node, update };
}

// Charts of one group share their cursor and their time zoom (a drag on one zooms all, a double-click resets).
const groups = new Map();
function linkZoom(group, u) {
  if (!groups.has(group)) groups.set(group, new Set());
  const members = groups.get(group);
  members.add(u);
  return () => {
    if (u.hmclFollowing) return;
    const { min, max } = u.scales.x;
    for (const other of members) {
      if (other === u || !other.root.isConnected) { if (!other.root.isConnected) members.delete(other); continue; }
      other.hmclFollowing = true;
      other.setScale("x", { min, max });
      other.hmclFollowing = false;
    }
  };
}

// A time chart of `series` ([{label, values}], values aligned with t in s; null/NaN is a gap) with event markers
// ([{t, kind}]) and shaded windows ([{from, to, label}]). unit: the y axis's unit; group: charts that zoom together.
function timeChart({ title, unit, t, series, xLabel = "run time (s)", dataTitle = title, markers = [], bands = [],
                     group = null, digits = 2 }) {
  const shown = series.filter((s) => Array.prototype.some.call(s.values, Number.isFinite));
  if (!shown.length || t.length < 2) {
    return el("figure", { class: "chart", "data-title": dataTitle }, el("figcaption", {}, `${title} (${unit})`),
              el("p", { class: "hint" }, "not recorded"));
  }
  const data = [Array.from(t), ...shown.map((s) => finiteOrNull(s.values))];
  const legend = key(markers, bands);
  return figure({ title, unit, dataTitle }, (width, height, holder) => {
    const opts = {
      width, height, scales: { x: { time: false } }, legend: { live: true },
      cursor: group ? { sync: { key: group } } : {},
      axes: [{ label: xLabel, labelSize: 20, size: 34 }, { label: unit, labelSize: 20, size: 52 }],
      series: [{ label: "t", value: reading("s", 3) },
               ...shown.map((s, i) => ({ label: s.label, stroke: s.colour || COLOURS[i % COLOURS.length],
                                         width: Math.max(1, 2.2 - 0.6 * i), value: reading(unit, digits) }))],
      hooks: { drawAxes: [(u) => drawBands(u, bands)], draw: [(u) => drawMarkers(u, markers), legend.update] },
    };
    const u = new uPlot(opts, data, holder);
    if (group) u.hooks.setScale = [linkZoom(group, u)];
    return u;
  }, [legend.node]);
}

// A time chart fed as data arrive (the Live page): `node.update(t, columns, markers)` draws the columns (one per
// series, aligned with t in s; null is a gap) with the markers ([{t, kind, label}]) and keeps the x range on the
// data. series: [{label, colour, dash, width}], drawn in order (the last on top); height in CSS pixels; minSpan:
// the least y range shown, in the unit (a steady value stays a flat line, not its noise magnified).
function liveChart({ title, unit, series, digits = 1, height = HEIGHT, xLabel = "run time (s)", minSpan = 0 }) {
  let data = [[], ...series.map(() => [])], markers = [];
  const yRange = (u, low, high) => (!Number.isFinite(low) || !Number.isFinite(high) ? [0, minSpan || 1]
    : high - low >= minSpan ? uPlot.rangeNum(low, high, 0.1, true)
      : [(low + high - minSpan) / 2, (low + high + minSpan) / 2]);
  const node = figure({ title, unit }, (width, h, holder) => new uPlot({
    width, height: h, scales: { x: { time: false }, y: { range: yRange } }, legend: { live: false },
    axes: [{ label: xLabel, labelSize: 18, size: 30 }, { label: unit, labelSize: 18, size: 48 }],
    series: [{ label: "t", value: reading("s", 2) },
             ...series.map((s, i) => ({ label: s.label, stroke: s.colour || COLOURS[i % COLOURS.length],
                                        width: s.width || 1.5, dash: s.dash, value: reading(unit, digits),
                                        points: { show: false } }))],
    hooks: { draw: [(u) => drawMarkers(u, markers)] },
  }, data, holder), [], () => height);
  node.update = (t, columns, marks = []) => {
    data = [t, ...columns];
    markers = marks;
    if (node.plot) node.plot.setData(data);
  };
  return node;
}

// Path through the points of a mode-2 (x–y) series in their order: a loop, however x goes back and forth.
function loopPath(u, seriesIndex) {
  const [xs, ys] = u.data[seriesIndex];
  const path = new Path2D();
  let drawing = false;
  for (let i = 0; i < xs.length; i++) {
    if (xs[i] === null || ys[i] === null) { drawing = false; continue; }
    const x = u.valToPos(xs[i], "x", true), y = u.valToPos(ys[i], "y", true);
    if (drawing) path.lineTo(x, y); else path.moveTo(x, y);
    drawing = true;
  }
  return { stroke: path };
}

// An x–y chart of `series` ([{label, x, y}], in the order of their samples). xLabel, yLabel carry their units.
function xyChart({ title, xLabel, yLabel, series, dataTitle = title }) {
  const shown = series.filter((s) => s.x.some(Number.isFinite) && s.y.some(Number.isFinite));
  if (!shown.length) {
    return el("figure", { class: "chart", "data-title": dataTitle }, el("figcaption", {}, title),
              el("p", { class: "hint" }, "not recorded"));
  }
  const data = [null, ...shown.map((s) => [finiteOrNull(s.x), finiteOrNull(s.y)])];
  return figure({ title, dataTitle }, (width, height, holder) => new uPlot({
    mode: 2, width, height,
    scales: { x: { time: false, auto: true }, y: { auto: true } }, legend: { live: false },
    cursor: { drag: { x: false, y: false }, points: { show: false } },
    axes: [{ label: xLabel, labelSize: 20, size: 34 }, { label: yLabel, labelSize: 20, size: 52 }],
    series: [{}, ...shown.map((s, i) => ({ label: s.label, stroke: s.colour || COLOURS[i % COLOURS.length],
                                           width: Math.max(1, 2.2 - 0.6 * i), paths: loopPath,
                                           points: { show: false },
                                           facets: [{ scale: "x", auto: true }, { scale: "y", auto: true }] }))],
  }, data, holder), [], (width) => Math.max(HEIGHT, Math.min(420, Math.round(0.75 * width))));
}

// Series of their own times ([{label, t, values}]) on one time axis (uPlot.join): the t of all their samples, and
// each series' values there (undefined where it has no sample: its line goes on; null/NaN stays a gap).
function aligned(list) {
  const [t, ...columns] = uPlot.join(list.map((s) => [Array.from(s.t), finiteOrNull(s.values)]));
  return { t, series: list.map((s, i) => ({ label: s.label, values: columns[i] })) };
}

window.hmcl.draw = { el, plain, timeChart, liveChart, xyChart, aligned, replaceCharts, figure, verticalLine, COLOURS };
})();
