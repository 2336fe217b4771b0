// hmcl dashboard, shared drawing helpers (window.hmcl.draw): DOM and SVG element builders and a time chart
// drawn as inline SVG (no plotting library, nothing from the network). Used by protocols.js and runs.js.
"use strict";
(() => {
const SVG = "http://www.w3.org/2000/svg";
const COLOURS = ["#5dade2", "#c0392b", "#1e8449", "#8e44ad", "#d68910", "#17202a"];
const plain = (value) => String(Number(value.toPrecision(6)));  // as Python's :g, for axis ticks

function el(tag, attrs, ...children) {
  const node = document.createElement(tag);
  for (const [name, value] of Object.entries(attrs || {})) node.setAttribute(name, value);
  node.append(...children.filter((child) => child !== null && child !== undefined));
  return node;
}

function svgEl(tag, attrs, text) {
  const node = document.createElementNS(SVG, tag);
  for (const [name, value] of Object.entries(attrs)) node.setAttribute(name, value);
  if (text !== undefined) node.textContent = text;
  return node;
}

// Round tick values (1, 2, 5 × 10^n apart) covering [low, high] with about `count` intervals.
function ticks(low, high, count) {
  const rough = (high - low) / count;
  const magnitude = 10 ** Math.floor(Math.log10(rough));
  const step = [1, 2, 5, 10].map((f) => f * magnitude).find((s) => s >= rough);
  const out = [];
  for (let v = Math.ceil(low / step) * step; v <= high + step * 1e-9; v += step) out.push(Number(v.toFixed(10)));
  return out;
}

// A <figure class="chart"> of `series` ([{label, values}], values aligned with t in s; null/NaN is a gap)
// against time. title: caption; unit: the y axis's unit; dataTitle: the figure's data-title attribute.
function timeChart({ title, unit, t, series, xLabel = "run time (s)", dataTitle = title }) {
  const W = 960, H = 220, L = 62, R = 12, T = 10, B = 34;
  const figure = el("figure", { class: "chart", "data-title": dataTitle }, el("figcaption", {}, `${title} (${unit})`));
  const finite = series.flatMap((s) => s.values.filter(Number.isFinite));
  if (!finite.length || t.length < 2) {
    figure.append(el("p", { class: "hint" }, "not recorded"));
    return figure;
  }
  let low = Math.min(...finite), high = Math.max(...finite);
  const pad = high > low ? 0.05 * (high - low) : 1;
  low -= pad; high += pad;
  const t0 = t[0], t1 = t[t.length - 1];
  const x = (v) => (L + (v - t0) / (t1 - t0) * (W - L - R)).toFixed(1);
  const y = (v) => (H - B - (v - low) / (high - low) * (H - T - B)).toFixed(1);
  const svg = svgEl("svg", { viewBox: `0 0 ${W} ${H}`, role: "img", "aria-label": `${title} versus time` });
  for (const v of ticks(low, high, 5)) {
    svg.append(svgEl("line", { x1: L, x2: W - R, y1: y(v), y2: y(v), class: "chart-grid" }),
               svgEl("text", { x: L - 6, y: y(v), class: "chart-tick", "text-anchor": "end",
                               "dominant-baseline": "middle" }, plain(v)));
  }
  for (const v of ticks(t0, t1, 10)) {
    svg.append(svgEl("line", { x1: x(v), x2: x(v), y1: T, y2: H - B, class: "chart-grid" }),
               svgEl("text", { x: x(v), y: H - B + 14, class: "chart-tick", "text-anchor": "middle" }, plain(v)));
  }
  svg.append(svgEl("text", { x: (L + W - R) / 2, y: H - 3, class: "chart-axis", "text-anchor": "middle" }, xLabel),
             svgEl("text", { x: 12, y: (T + H - B) / 2, class: "chart-axis", "text-anchor": "middle",
                             transform: `rotate(-90 12 ${(T + H - B) / 2})` }, unit));
  const legend = el("p", { class: "chart-legend" });
  series.forEach(({ label, values }, i) => {
    const colour = COLOURS[i % COLOURS.length];
    const width = Math.max(1, 2.8 - 0.8 * i).toFixed(1);  // earlier lines wider, so that lines drawn over them show
    let run = [];
    const flush = () => {
      if (run.length > 1) svg.append(svgEl("polyline", { points: run.join(" "), stroke: colour, class: "chart-line",
                                                        "stroke-width": width }));
      run = [];
    };
    values.forEach((v, k) => (Number.isFinite(v) ? run.push(`${x(t[k])},${y(v)}`) : flush()));
    flush();
    legend.append(el("span", {}, el("span", { class: "chart-swatch", style: `background:${colour}` }), label));
  });
  figure.append(svg, legend);
  return figure;
}

window.hmcl.draw = { el, svgEl, ticks, timeChart, plain };
})();
