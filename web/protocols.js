// hmcl dashboard, Protocols page (registers hmcl.pages.protocols): the library; an editor whose form is
// generated from the protocol JSON Schema (GET /schemas/protocol), validated as it changes in the browser
// (the schema's ranges, required fields) and on the server (POST /protocols/validate); saving a new revision
// (admins); pre-flight (operators and admins) with its verdict, limit warnings, saturations, metrics and
// plots of the predicted run (hmcl.draw, on uPlot). Units come from field-name suffixes (hr_bpm → bpm).
"use strict";
(() => {
const { api, $ } = window.hmcl;
const { el, plain, timeChart, replaceCharts } = window.hmcl.draw;
const VALIDATE_DELAY_MS = 300;
const EPISODES_LISTED = 10;
const UNIT_SUFFIXES = [["_rad_s", "rad/s"], ["_L_min", "L/min"], ["_mmHg", "mmHg"], ["_bpm", "bpm"], ["_rpm", "rpm"],
  ["_steps", "steps"], ["_pct", "%"], ["_mm", "mm"], ["_Pa", "Pa"], ["_V", "V"], ["_s", "s"], ["_m", "m"]];
const PLOT_TITLES = { mmHg: "Pressures", mm: "Levels", "L/min": "Flows", steps: "Pinch-valve position",
  "1": "Valve slides", V: "Voltages" };

let schema = null;                  // the protocol JSON Schema
let library = [];                   // protocol summaries, GET /protocols
let opened = null;                  // the stored revision being edited ({name, revision, text}), null for a new one
const state = { doc: null };        // the document being edited: plain JSON, every field present
let problemSpans = new Map();       // field path (as the server names it: segments[0].hr_bpm) → its message element
let checks = [];                    // browser-side checks: {path, run() → message or ""}
let serverProblems = [];            // [{field, message}] of the latest server answer about the current document
let validation = 0;                 // sequence number of the latest server validation (older answers are dropped)
let validateTimer = null;

// ---- small DOM helpers

function number(value) {
  if (value === null || value === undefined || !Number.isFinite(value)) return "—";
  const size = Math.abs(value);
  return value.toFixed(size >= 100 || Number.isInteger(value) ? 0 : size >= 10 ? 1 : size >= 1 ? 2 : 3);
}

const withUnit = (value, unit) => (unit ? `${number(value)} ${unit}` : number(value));
const role = () => window.hmcl.role();
const status = (text) => { $("pl-action-status").textContent = text; };

// ---- names, units and paths

function unitSuffix(key) {
  return UNIT_SUFFIXES.find(([suffix]) => key.endsWith(suffix) && key.length > suffix.length);
}

const unitOf = (key) => (unitSuffix(key) || ["", ""])[1];
const stem = (key) => (unitSuffix(key) ? key.slice(0, -unitSuffix(key)[0].length) : key);
const words = (key) => stem(key).replace(/_/g, " ");
const titleWords = (title) => title.replace(/([a-z])([A-Z])/g, "$1 $2").toLowerCase();
const singular = (label) => label.replace(/s$/, "");
const join = (path, key) => (typeof key === "number" ? `${path}[${key}]` : path ? `${path}.${key}` : key);
const parent = (path) => path.replace(/(\[\d+\]|\.?[^.[\]]+)$/, "");

// ---- the JSON Schema: references, variants, blank values, pruning defaults

function lookup(ref) {
  return ref.replace(/^#\//, "").split("/")
    .reduce((node, key) => node[key.replace(/~1/g, "/").replace(/~0/g, "~")], schema);
}

function resolve(node) {
  let out = node || {};
  while (out.$ref || out.allOf) {
    const { $ref, allOf, ...rest } = out;
    out = Object.assign({}, ...($ref ? [lookup($ref)] : []), ...(allOf || []).map(resolve), rest);
  }
  return out;
}

function variantsOf(node) {
  if (Array.isArray(node.type)) return node.type.map((type) => ({ ...node, type }));
  const list = node.anyOf || node.oneOf;
  return list ? list.map(resolve) : null;
}

function typeOf(node) {
  return node.type || (node.properties || node.additionalProperties ? "object" : node.prefixItems || node.items
    ? "array" : undefined);
}

function matches(node, value) {
  if (node.enum) return node.enum.includes(value);
  if ("const" in node) return node.const === value;
  switch (typeOf(node)) {
    case "null": return value === null;
    case "object": return value !== null && typeof value === "object" && !Array.isArray(value);
    case "array": return Array.isArray(value);
    case "integer": return Number.isInteger(value);
    case "number": return typeof value === "number";
    case "string": return typeof value === "string";
    case "boolean": return typeof value === "boolean";
    default: return true;
  }
}

// A new value for a schema node: its default, else the empty form of its type (undefined: the user must fill it).
function blank(node) {
  node = resolve(node);
  if ("default" in node) return structuredClone(node.default);
  if ("const" in node) return node.const;
  const variants = variantsOf(node);
  if (variants) return blank(variants.find((variant) => variant.type === "null") || variants[0]);
  if (node.enum) return undefined;
  switch (typeOf(node)) {
    case "null": return null;
    case "object":
      return Object.fromEntries(Object.entries(node.properties || {}).map(([key, sub]) => [key, blank(sub)]));
    case "array":
      return node.prefixItems ? node.prefixItems.map(blank)
                              : Array.from({ length: node.minItems || 0 }, () => blank(node.items));
    case "string": return "";
    case "boolean": return false;
    default: return undefined;
  }
}

function canonical(value) {
  return JSON.stringify(value, (_, v) => (v && typeof v === "object" && !Array.isArray(v)
    ? Object.fromEntries(Object.entries(v).sort(([a], [b]) => (a < b ? -1 : a > b ? 1 : 0))) : v));
}

// The document without the optional fields that equal their defaults (what a person would write).
function prune(node, value) {
  node = resolve(node);
  const variants = variantsOf(node);
  if (variants) {
    const variant = variants.find((v) => matches(v, value));
    return variant ? prune(variant, value) : value;
  }
  if (Array.isArray(value)) {
    return value.map((item, i) => prune(node.prefixItems ? node.prefixItems[i] : node.items, item));
  }
  if (value === null || typeof value !== "object") return value;
  const required = new Set(node.required || []);
  const out = {};
  for (const [key, item] of Object.entries(value)) {
    const sub = resolve((node.properties || {})[key] || (typeof node.additionalProperties === "object"
      ? node.additionalProperties : {}));
    if (item === undefined || (!required.has(key) && "default" in sub && canonical(item) === canonical(sub.default))) {
      continue;
    }
    out[key] = prune(sub, item);
  }
  return out;
}

// ---- YAML text of a document (block style; strings quoted unless plainly safe)

const YAML_WORDS = /^(true|false|yes|no|on|off|null|y|n|~)$/i;

function yamlScalar(value) {
  if (value === null || value === undefined) return "null";
  if (Array.isArray(value)) return "[]";
  if (typeof value === "object") return "{}";
  if (typeof value === "number") {
    const text = String(value);
    return /e/.test(text) && !/\./.test(text) ? text.replace("e", ".0e") : text;  // YAML 1.1 floats need a dot
  }
  if (typeof value === "boolean") return String(value);
  return /^[A-Za-z_][\w ,.()+\-/%]*$/.test(value) && !/\s$/.test(value) && !YAML_WORDS.test(value)
    ? value : JSON.stringify(value);
}

const yamlKey = (key) => (/^[A-Za-z_][\w-]*$/.test(key) ? key : JSON.stringify(key));

function yamlLines(value, indent) {
  const entries = Array.isArray(value) ? value.map((item) => [null, item])
    : value !== null && typeof value === "object" ? Object.entries(value).filter(([, v]) => v !== undefined) : [];
  if (!entries.length) return null;
  return entries.flatMap(([key, item]) => {
    const inner = yamlLines(item, indent + "  ");
    if (key === null) return inner ? [`${indent}- ${inner[0].trimStart()}`, ...inner.slice(1)]
                                   : [`${indent}- ${yamlScalar(item)}`];
    return inner ? [`${indent}${yamlKey(key)}:`, ...inner] : [`${indent}${yamlKey(key)}: ${yamlScalar(item)}`];
  });
}

const documentText = () => `${(yamlLines(prune(schema, state.doc), "") || ["{}"]).join("\n")}\n`;

// ---- the generated form

// One form element for holder[key] described by `node`; path names it as the server's problems do.
function field(node, holder, key, path, label, unit, required, extra) {
  node = resolve(node);
  const variants = variantsOf(node);
  if (variants) return choice(node, variants, holder, key, path, label, unit, required, extra);
  if (node.enum) return scalar(node, holder, key, path, label, unit, required, false, extra);
  const type = typeOf(node);
  if (type === "object") return objectGroup(node, holder, key, path, label, extra);
  if (type === "array") return arrayGroup(node, holder, key, path, label, unit, extra);
  return scalar(node, holder, key, path, label, unit, required, false, extra);
}

function group(path, label, description, extra) {
  const box = el("fieldset", { class: "pl-group", "data-path": path });
  if (label || extra) box.append(el("legend", {}, label, extra ? " " : null, ...[extra || []].flat()));
  if (description) box.append(el("p", { class: "hint" }, description));
  const problem = el("p", { class: "pl-problem", role: "alert" });
  problemSpans.set(path, problem);
  box.append(problem);
  return box;
}

function objectGroup(node, holder, key, path, label, extra) {
  if (!matches({ type: "object" }, holder[key])) holder[key] = blank(node);
  const value = holder[key];
  const box = group(path, label, node.description, extra);
  const required = new Set(node.required || []);
  const properties = node.properties || {};
  for (const [name, sub] of Object.entries(properties)) {
    box.append(field(sub, value, name, join(path, name), words(name), unitOf(name), required.has(name)));
  }
  if (typeof node.additionalProperties === "object") {
    box.append(mapEntries(node.additionalProperties, value, path, label, Object.keys(properties)));
  }
  return box;
}

// Free-form keys (additionalProperties with a schema, e.g. condition overrides): one field per key, add/remove.
function mapEntries(sub, value, path, label, fixed) {
  const box = el("div", { class: "pl-entries" });
  for (const name of Object.keys(value).filter((k) => !fixed.includes(k))) {
    const remove = el("button", { type: "button", class: "pl-remove" }, "Remove");
    remove.addEventListener("click", () => { delete value[name]; edited(true); });
    box.append(field(sub, value, name, join(path, name), name, unitOf(name), true, remove));
  }
  const input = el("input", { type: "text", placeholder: "field name", "aria-label": `new ${singular(label)} field` });
  const add = el("button", { type: "button" }, `Add ${singular(label)}`);
  add.addEventListener("click", () => {
    const name = input.value.trim();
    if (!name || name in value) return;
    value[name] = blank(sub);
    edited(true);
  });
  box.append(el("span", { class: "pl-add" }, input, add));
  return box;
}

function arrayGroup(node, holder, key, path, label, unit, extra) {
  if (!Array.isArray(holder[key])) holder[key] = blank(node);
  const items = holder[key];
  const box = group(path, label, node.description, extra);
  if (node.prefixItems) {
    node.prefixItems.forEach((sub, i) => box.append(field(sub, items, i, join(path, i), `${label} ${i + 1}`, unit, true)));
    return box;
  }
  const min = node.minItems || 0, max = node.maxItems === undefined ? Infinity : node.maxItems;
  items.forEach((_, i) => {
    const remove = el("button", { type: "button", class: "pl-remove" }, "Remove");
    remove.disabled = items.length <= min;
    remove.addEventListener("click", () => { items.splice(i, 1); edited(true); });
    box.append(field(node.items, items, i, join(path, i), `${singular(label)} ${i + 1}`, unit, true, remove));
  });
  const add = el("button", { type: "button", class: "pl-add" }, `Add ${singular(label)}`);
  add.disabled = items.length >= max;
  add.addEventListener("click", () => {  // a copy of the last item is the quickest start; otherwise the schema's blank
    items.push(items.length ? structuredClone(items[items.length - 1]) : blank(node.items));
    edited(true);
  });
  box.append(add);
  return box;
}

// anyOf/oneOf: one scalar type or null is a field that may be left blank; otherwise a select of the variants.
function choice(node, variants, holder, key, path, label, unit, required, extra) {
  const nullable = variants.some((v) => v.type === "null");
  const others = variants.filter((v) => v.type !== "null");
  const { anyOf, oneOf, default: _, ...own } = node;
  if (others.length === 1 && (others[0].enum || ["number", "integer", "string", "boolean"].includes(others[0].type))) {
    return scalar({ ...own, ...others[0] }, holder, key, path, label, unit, required, nullable, extra);
  }
  const current = Math.max(0, variants.findIndex((v) => matches(v, holder[key])));
  const select = el("select", { "aria-label": `${label}: kind`, "data-path": path });
  variants.forEach((v, i) => select.append(el("option", { value: i }, v.type === "null" ? "none"
                                                                       : titleWords(v.title || v.type))));
  select.value = String(current);
  select.addEventListener("change", () => { holder[key] = blank(variants[Number(select.value)]); edited(true); });
  const chosen = { ...own, ...variants[current] };
  const header = [select, ...[extra || []].flat()];
  return chosen.type === "null" ? group(path, label, null, header)
                                : field(chosen, holder, key, path, label, unit, required, header);
}

function scalar(node, holder, key, path, label, unit, required, nullable, extra) {
  const id = `pl-f-${path.replace(/[^\w]/g, "-")}`;
  const value = holder[key];
  let input, read;
  if (node.enum) {
    input = el("select", {});
    if (nullable || !node.enum.includes(value)) input.append(el("option", { value: "" }, nullable ? "none" : "— choose —"));
    node.enum.forEach((option, i) => input.append(el("option", { value: i }, String(option))));
    input.value = node.enum.includes(value) ? String(node.enum.indexOf(value)) : "";
    read = () => (input.value === "" ? (nullable ? null : undefined) : node.enum[Number(input.value)]);
  } else if (node.type === "boolean") {
    input = el("input", { type: "checkbox" });
    input.checked = !!value;
    read = () => input.checked;
  } else if (node.type === "number" || node.type === "integer") {
    input = el("input", { type: "number", step: node.type === "integer" ? "1" : "any" });
    if (node.minimum !== undefined) input.min = node.minimum;
    if (node.maximum !== undefined) input.max = node.maximum;
    input.value = value === null || value === undefined ? "" : String(value);
    read = () => (input.value === "" ? (nullable ? null : undefined) : Number(input.value));
  } else {
    input = el("input", { type: "text" });
    if (node.maxLength !== undefined) input.maxLength = node.maxLength;
    input.value = value === null || value === undefined ? "" : String(value);
    input.size = Math.min(90, Math.max(16, input.value.length + 2));
    read = () => (input.value === "" && nullable ? null : input.value);
  }
  input.id = id;
  input.dataset.path = path;
  if (nullable) input.title = "leave blank for none";
  const problem = el("span", { class: "pl-problem", role: "alert" });
  problemSpans.set(path, problem);
  checks.push({ path, run: () => clientProblem(node, read(), required && !nullable, unit, input) });
  input.addEventListener(input.tagName === "SELECT" || input.type === "checkbox" ? "change" : "input", () => {
    holder[key] = read();
    edited(false);
  });
  const labelText = el("label", { for: id, title: node.description || path }, label);
  return el("div", { class: "pl-field", "data-path": path }, labelText,
            el("span", { class: "pl-input" }, input, unit ? el("span", { class: "pl-unit" }, unit) : null,
               ...[extra || []].flat()),
            problem);
}

function bound(node, which) {
  const inclusive = node[which === "low" ? "minimum" : "maximum"];
  const exclusive = node[which === "low" ? "exclusiveMinimum" : "exclusiveMaximum"];
  return inclusive !== undefined ? { value: inclusive, text: plain(inclusive) }
    : exclusive !== undefined ? { value: exclusive, text: `${plain(exclusive)} (exclusive)`, exclusive: true } : null;
}

// The browser's word on a number field whose text does not parse: it stands even where the server, seeing no
// value there, says the value is missing.
const NOT_A_NUMBER = "not a number";

// What is wrong with one value by the schema alone, in words with the allowed range ("" when nothing is).
function clientProblem(node, value, required, unit, input) {
  if (input.validity && input.validity.badInput) return NOT_A_NUMBER;
  if (value === undefined || value === null) return required ? "a value is required" : "";
  const u = unit ? ` ${unit}` : "";
  if (typeof value === "number") {
    if (node.type === "integer" && !Number.isInteger(value)) return `${plain(value)}${u} is not a whole number`;
    const low = bound(node, "low"), high = bound(node, "high");
    const tooLow = low && (low.exclusive ? value <= low.value : value < low.value);
    const tooHigh = high && (high.exclusive ? value >= high.value : value > high.value);
    if (tooLow || tooHigh) {
      const range = low && high ? `${low.text}-${high.text}${u}` : low ? `from ${low.text}${u}` : `up to ${high.text}${u}`;
      return `${plain(value)}${u} is outside the allowed range ${range}`;
    }
  }
  if (typeof value === "string") {
    if (node.minLength && value.length < node.minLength) {
      return node.minLength === 1 ? "must not be empty" : `needs at least ${node.minLength} characters`;
    }
    if (node.pattern && !new RegExp(node.pattern, "u").test(value)) return `must match the pattern ${node.pattern}`;
  }
  return "";
}

function renderForm() {
  problemSpans = new Map();
  checks = [];
  $("pl-fields").replaceChildren(objectGroup(resolve(schema), state, "doc", "", "", null));
  $("pl-fields").disabled = role() === "viewer";
}

// ---- validation: the browser's checks at once, the server's shortly after; each message next to its field

function showProblems() {
  const messages = new Map();
  for (const { path, run } of checks) {
    const message = run();
    if (message) messages.set(path, [message]);
  }
  const fromServer = new Set();
  for (const { field: name, message } of serverProblems) {
    let target = name;  // the field, else its nearest ancestor in the form (the prefix then says where below)
    while (target && !problemSpans.has(target)) target = parent(target);
    const text = target === name ? message : `${name.slice(target.length).replace(/^\./, "") || name}: ${message}`;
    if ((messages.get(target) || [])[0] === NOT_A_NUMBER) continue;  // the server saw no value there, not a wrong one
    if (!fromServer.has(target)) messages.set(target, []);  // the server's word on a field replaces the browser's
    fromServer.add(target);
    messages.get(target).push(text);
  }
  for (const [path, span] of problemSpans) {
    const text = [...new Set(messages.get(path) || [])].join("; ");
    span.textContent = text;
    span.closest("[data-path]").classList.toggle("pl-invalid", !!text);
  }
  updateActions(messages.size);
}

function updateActions(problems) {
  const text = documentText();
  $("pl-yaml").textContent = text;
  const dirty = !opened || text !== opened.text;
  const name = state.doc.name;
  const exists = library.some((p) => p.name === name);
  $("pl-save").textContent = !exists ? `Create protocol ${name || "(no name yet)"}`
    : `Save as new revision of ${name}`;
  $("pl-save").disabled = !!problems || !dirty;
  $("pl-preflight").disabled = !!problems;
  $("pl-count").textContent = problems ? `${problems} problem${problems === 1 ? "" : "s"} marked in the form` : "";
}

function edited(structural) {
  if (structural) renderForm();
  clearTimeout(validateTimer);
  const mine = ++validation;
  serverProblems = [];
  showProblems();
  if (role() === "viewer") return;  // validating is an operator's request
  validateTimer = setTimeout(async () => {
    let problems = [];
    try {
      await api("POST", "/protocols/validate", { yaml: documentText() });
    } catch (error) {
      problems = (error.errors || []).length ? error.errors : [{ field: "", message: error.message }];
    }
    if (mine !== validation) return;
    serverProblems = problems;
    showProblems();
  }, VALIDATE_DELAY_MS);
}

// ---- library, opening, saving

async function loadLibrary() {
  try {
    library = await api("GET", "/protocols?include_archived=true");
  } catch (error) {
    window.hmcl.say(`Could not load the protocol library: ${error.message}`);
    return;
  }
  library.sort((a, b) => (!!a.archived_utc - !!b.archived_utc) || a.name.localeCompare(b.name));
  $("pl-library").tBodies[0].replaceChildren(...library.map((p) => {
    const open = el("button", { type: "button", class: "pl-open", "data-name": p.name }, p.name);
    open.addEventListener("click", () => openProtocol(p.name));
    const row = el("tr", { "data-name": p.name }, el("td", {}, open), el("td", {}, `rev ${p.revision}`),
                   el("td", {}, p.duration_s === null ? "does not validate" : withUnit(p.duration_s, "s")),
                   el("td", {}, p.rig || "—"), el("td", {}, p.description || ""),
                   el("td", {}, p.archived_utc ? `archived ${p.archived_utc.slice(0, 10)}` : "in use"));
    row.classList.toggle("current", !!opened && opened.name === p.name);
    return row;
  }));
}

function edit(documentValue, revision) {
  state.doc = structuredClone(documentValue);
  renderForm();
  opened = revision && { name: revision.name, revision: revision.revision, text: documentText() };
  $("pl-title").textContent = revision ? `${revision.name}, revision ${revision.revision}` : "New protocol";
  const who = { viewer: "Read-only: a viewer cannot change or pre-flight protocols.",
                operator: "You may edit and pre-flight; saving needs the admin role.",
                admin: "Saving makes a new revision; earlier revisions stay as they are." }[role()];
  $("pl-status").textContent = (revision ? `Stored ${revision.created_utc.slice(0, 19).replace("T", " ")} UTC by `
    + `${revision.author} (from ${revision.source})${revision.archived_utc ? "; archived" : ""}. ` : "Not saved yet. ") + who;
  $("pl-editor").hidden = false;
  $("pl-result").hidden = true;
  status("");
  for (const row of $("pl-library").tBodies[0].rows) row.classList.toggle("current", !!opened && row.dataset.name === opened.name);
  edited(false);
}

async function openProtocol(name) {
  try {
    const revision = await api("GET", `/protocols/${encodeURIComponent(name)}`);
    if (!revision.protocol) {
      window.hmcl.say(`Revision ${revision.revision} of ${name} no longer validates with this version of hmcl; `
                      + "an admin must revise it.");
      return;
    }
    edit(revision.protocol, revision);
  } catch (error) {
    window.hmcl.say(`Could not open ${name}: ${error.message}`);
  }
}

async function save() {
  const name = state.doc.name;
  const before = library.find((p) => p.name === name);
  $("pl-save").disabled = true;
  try {
    const saved = before ? await api("PUT", `/protocols/${encodeURIComponent(name)}`, { yaml: documentText() })
                         : await api("POST", "/protocols", { yaml: documentText() });
    await loadLibrary();
    edit(saved.protocol, saved);
    status(before && saved.revision === before.revision ? `Unchanged: revision ${saved.revision} stays the latest.`
                                                        : `Saved ${saved.name} revision ${saved.revision}.`);
  } catch (error) {
    serverProblems = error.errors || [];
    showProblems();
    status(`Saving failed: ${error.message}`);
  }
}

// ---- pre-flight

// While a pre-flight runs: its phase and the seconds so far, once a second, with the bar beside the button: the
// simulation kernels still loading (the first start of a version compiles them, GET /system says for how long
// so far; pre-flights wait for them), then the simulation itself. Returns the function that stops it.
function showPreflightProgress(duration) {
  const started = Date.now();
  const bar = $("pl-progress");
  bar.hidden = false;
  bar.removeAttribute("value");  // indeterminate: the server does not say how far it is
  const tick = async () => {
    const since = `${Math.round((Date.now() - started) / 1000)} s so far`;
    const system = await api("GET", "/system").catch(() => null);
    if (!timer) return;
    const kernels = system && system.kernels;
    status(kernels && kernels.state === "compiling"
      ? `Waiting for the simulation kernels (${since}): ${kernels.message}. The simulation of `
        + `${withUnit(duration, "s")} of protocol follows.`
      : `Simulating ${withUnit(duration, "s")} of protocol on the simulated rig (${since})…`);
  };
  let timer = setInterval(tick, 1000);
  tick();
  return () => { clearInterval(timer); timer = null; bar.hidden = true; };
}

async function preflight() {
  const duration = state.doc.segments.reduce((sum, s) => sum + (Number(s.duration_s) || 0), 0);
  $("pl-preflight").disabled = true;
  const done = showPreflightProgress(duration);
  try {
    const report = await api("POST", "/preflight", { yaml: documentText() }).finally(done);
    showReport(report);
    status(`Pre-flight done: ${withUnit(report.duration_s, "s")} simulated in ${withUnit(report.compute_s, "s")}.`);
  } catch (error) {
    serverProblems = error.errors || [];
    showProblems();
    status(`Pre-flight failed: ${error.message}`);
  } finally {
    showProblems();  // re-enables the button unless the form has problems
  }
}

function listOrNone(id, items, none) {
  $(id).replaceChildren(...(items.length ? items : [none]).map((text) => el("li", {}, text)));
}

function showReport(report) {
  const pass = report.verdict === "pass";
  $("pl-verdict").className = pass ? "ok pl-verdict" : "faulted pl-verdict";
  $("pl-verdict").textContent = `${pass ? "PASS: the run is predicted to stay within the safety limits"
    : "FAIL: the run is predicted to fault"} (${report.protocol}${report.revision ? ` rev ${report.revision}`
    : ", as in the editor"}; ${report.design} design, ${report.controller} controller, seed ${report.seed}).`;
  listOrNone("pl-reasons", report.reasons, "no reasons given");
  listOrNone("pl-warnings", report.warnings.map((w) => `${w.signal}: ${w.level === "trip" ? "crosses the trip band"
    : "leaves the warning band"} ${number(w.band_low)} to ${number(w.band_high)} ${w.unit} in segment '${w.segment}' from `
    + `${withUnit(w.first_s, "s")} (range ${number(w.min)} to ${number(w.max)} ${w.unit}, `
    + `${number(100 * w.fraction)} % of the segment)`), "None: every checked signal stays inside its bands.");
  const fractions = report.segments.map((s) => `Segment '${s.name}' (${number(s.start_s)}-${withUnit(s.end_s, "s")}): `
    + Object.entries(s.saturated_fraction).map(([a, f]) => `${a} ${number(100 * f)} %`).join(", ") + " of the time saturated");
  const episodes = report.saturations.slice(0, EPISODES_LISTED).map((e) => `${e.actuator} held at its limit in `
    + `segment '${e.segment}' from ${withUnit(e.start_s, "s")} to ${withUnit(e.end_s, "s")}`);
  const more = report.saturation_episodes > episodes.length
    ? [`${report.saturation_episodes} saturation episodes in all; the first ${episodes.length} are listed`] : [];
  listOrNone("pl-saturations", [...fractions, ...episodes, ...more], "No actuator saturates.");
  $("pl-metrics").replaceChildren(...report.segments.map(metricsTable));
  showPlots(report.waveforms);
  $("pl-result").hidden = false;
}

function metricsTable(segment) {
  const rows = [];
  for (const [quantity, values] of Object.entries(segment.metrics || {})) {
    const entries = values !== null && typeof values === "object" ? Object.entries(values) : [["", values]];
    for (const [metric, value] of entries) {
      rows.push(el("tr", {}, el("td", {}, words(quantity)), el("td", {}, words(metric) || "value"),
                   el("td", { class: "pl-value" }, withUnit(value, unitOf(metric) || unitOf(quantity)))));
    }
  }
  return el("table", { class: "pl-metrics" },
            el("caption", {}, `Segment '${segment.name}'${segment.metrics ? "" : ": no analysis window"}`),
            el("thead", {}, el("tr", {}, el("th", {}, "Quantity"), el("th", {}, "Metric"), el("th", {}, "Value"))),
            el("tbody", {}, ...rows));
}

// ---- plots: one chart per unit of the predicted waveforms, against t_s

function showPlots(waveforms) {
  const { columns, units } = waveforms;
  const t = columns.t_s;
  const groups = new Map(), unused = [];
  for (const [name, values] of Object.entries(columns)) {
    if (name === "t_s") continue;
    if (values.every((v) => v === null || v === 0)) { unused.push(name); continue; }
    const unit = units[name] || "";
    if (!groups.has(unit)) groups.set(unit, []);
    groups.get(unit).push({ label: stem(name), values });
  }
  const figures = t && t.length > 1 ? [...groups].map(([unit, series]) => plot(unit, t, series))
    : [el("p", {}, "The report carries no time series.")];
  if (unused.length) figures.push(el("p", { class: "hint" }, `Not plotted (zero throughout): ${unused.join(", ")}.`));
  replaceCharts($("pl-plots"), ...figures);
}

function plot(unit, t, series) {
  return timeChart({ title: PLOT_TITLES[unit] || "Signals", unit: unit === "1" ? "normalised" : unit, t, series,
                     xLabel: "time (s)" });
}

// ---- the page

async function show() {
  if (!schema) {
    try {
      schema = await api("GET", "/schemas/protocol");
    } catch (error) {
      window.hmcl.say(`Could not load the protocol schema: ${error.message}`);
      return;
    }
  }
  const signedRole = role();
  $("pl-new").hidden = signedRole !== "admin";
  $("pl-save").hidden = signedRole !== "admin";
  $("pl-preflight").hidden = signedRole === "viewer";
  await loadLibrary();
}

$("pl-new").addEventListener("click", () => edit(blank(schema), null));
$("pl-save").addEventListener("click", save);
$("pl-preflight").addEventListener("click", preflight);
$("pl-form").addEventListener("submit", (event) => event.preventDefault());
window.hmcl.pages.protocols = { show };
})();
