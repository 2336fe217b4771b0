// hmcl dashboard: sign-in with a token, page switching, and the Live page (run and safety state, E-stop,
// start/stop, last-beat numbers). Other pages (protocols.js, runs.js) register in `hmcl.pages` and use the
// helpers exported on `window.hmcl`.
"use strict";

const API = "/api/v1";
const TOKEN_KEY = "hmcl_token";
const POLL_MS = 500;
const $ = (id) => document.getElementById(id);
let role = null, runId = null, pollTimer = null, socket = null;
let samples = { t: [], plv: [], pao: [], hr: [] };

function say(text, ok) {
  $("message").textContent = text || "";
  $("message").style.color = ok ? "#070" : "";
}

function fmt(value, digits, unit) {
  return value === null || value === undefined || !Number.isFinite(value) ? "—" : `${value.toFixed(digits)} ${unit}`;
}

async function api(method, path, body) {
  const headers = { Authorization: `Bearer ${sessionStorage.getItem(TOKEN_KEY)}` };
  if (body !== undefined) headers["Content-Type"] = "application/json";
  let response;
  try {
    response = await fetch(API + path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  } catch (error) {
    throw new Error(`The server did not answer (${error.message}).`);
  }
  const data = await response.json().catch(() => null);
  if (!response.ok) {
    const fields = (data && data.errors || []).map((e) => `${e.field}: ${e.message}`).join("; ");
    const error = new Error(data ? `${data.title}: ${data.detail || fields}` : `HTTP ${response.status}`);
    error.status = response.status;
    throw error;
  }
  return data;
}

async function signIn(token) {
  sessionStorage.setItem(TOKEN_KEY, token);
  let who;
  try {
    who = await api("GET", "/auth/whoami");
  } catch (error) {
    sessionStorage.removeItem(TOKEN_KEY);
    say(error.status === 401 ? `Sign-in failed: that token was not accepted (${error.message}).`
                             : `Sign-in failed: ${error.message}`);
    return;
  }
  role = who.role;
  document.body.classList.toggle("viewer", role === "viewer");
  $("who").textContent = `Signed in as ${who.label || "token " + who.token_id} (${role})`;
  $("signin").hidden = true;
  $("pages").hidden = false;
  $("signout").hidden = false;
  showPage("live");
  say("");
  $("view").src = `/view/?token=${encodeURIComponent(token)}`;
  if (role !== "viewer") loadProtocols();
  openStream(token);
  poll();
  pollTimer = setInterval(poll, POLL_MS);
}

// Pages: each is a <main class="page" id=NAME>; a page script registers {show()} in hmcl.pages[NAME],
// called each time its page is opened.
const pages = {};

function showPage(name) {
  for (const main of document.querySelectorAll("main.page")) main.hidden = main.id !== name;
  for (const button of document.querySelectorAll("#pages button")) {
    button.classList.toggle("current", button.dataset.page === name);
  }
  if (pages[name]) pages[name].show();
}

function signOut() {
  sessionStorage.removeItem(TOKEN_KEY);
  location.reload();
}

async function loadProtocols() {
  try {
    const protocols = await api("GET", "/protocols");
    $("protocol").replaceChildren(...protocols.map((p) => {
      const option = document.createElement("option");
      option.value = p.name;
      option.textContent = `${p.name} (rev ${p.revision}, ${p.duration_s} s) — ${p.description || ""}`;
      return option;
    }));
  } catch (error) {
    say(`Could not load the protocol library: ${error.message}`);
  }
}

function showSafety(system, detail) {
  const fault = (detail && detail.safety.latched_fault) || system.details.latched_fault;
  const tripped = detail && detail.safety.tripped;
  const state = fault ? "FAULT LATCHED — rig in its safe state" : system.details.estop ? "E-stop pressed"
              : tripped ? "tripped" : "normal";
  $("safety-state").textContent = state;
  $("safety-state").className = fault || tripped || system.details.estop ? "faulted" : "ok";
  $("fault-cause").textContent = !fault ? "none" : fault.run_id
    ? `${fault.cause} (at ${fmt(fault.t_s, 2, "s")} of run ${fault.run_id})` : fault.cause;
  $("ack").disabled = !fault && !system.details.estop;
  $("start").disabled = !!fault || !!(detail && detail.active);
}

function showRun(detail) {
  $("run-state").textContent = detail ? detail.state : "no run";
  $("run-state").className = detail && detail.state === "faulted" ? "faulted" : "";
  $("run-id").textContent = detail ? `${detail.id} (${detail.protocol_name} rev ${detail.protocol_revision}, `
                                     + `${detail.rig_design})` : "—";
  $("run-segment").textContent = detail && detail.segment ? detail.segment : "—";
  $("run-elapsed").textContent = detail ? fmt(detail.elapsed_s, 1, "s") : "—";
  const active = !!(detail && detail.active);
  $("stop").disabled = !active;
  const beat = detail && detail.latest_beat;
  const m = beat && beat.metrics;
  if (!m) return;
  $("m-beat").textContent = `#${beat.beat}, started at ${fmt(beat.start_s, 2, "s")}`;
  $("m-qp").textContent = fmt(m.q_pump && m.q_pump.mean_L_min, 2, "L/min");
  $("m-hao").textContent = fmt(m.h_ao && m.h_ao.mean_mm, 1, "mm");
  $("m-xhv").textContent = m.x_hv ? fmt(m.x_hv.mean_steps, 0, "steps") : "no pinch valve (gear-pump design)";
  $("m-erms").textContent = `${fmt(m.p_lv && m.p_lv.e_star_rmse_mmHg, 2, "mmHg")} / `
                            + fmt(m.p_ao && m.p_ao.e_star_rmse_mmHg, 2, "mmHg");
}

async function poll() {
  try {
    const system = await api("GET", "/system");
    runId = system.details.run_id || runId;
    if (!runId) {  // a page opened between runs shows the latest run
      const latest = await api("GET", "/runs?limit=1");
      runId = latest.length ? latest[0].id : null;
    }
    const detail = runId ? await api("GET", `/runs/${runId}`) : null;
    showRun(detail);
    showSafety(system, detail);
  } catch (error) {
    say(`Lost contact with the server: ${error.message}`);
  }
}

// Pressures of the last beat, from the telemetry stream: mean p_AO and p_LV max/min over the last 60/HR seconds.
function openStream(token) {
  const url = `${location.protocol === "https:" ? "wss" : "ws"}://${location.host}${API}/stream?token=`
              + `${encodeURIComponent(token)}&signals=sensor_p_lv_Pa,sensor_p_ao_Pa,hr_bpm&rate_hz=5&sample_hz=200`;
  socket = new WebSocket(url);
  socket.onmessage = (event) => {
    const message = JSON.parse(event.data);
    if (message.type === "meta") samples = { t: [], plv: [], pao: [], hr: [] };
    if (message.type !== "data") return;
    const s = message.signals;
    samples.t.push(...message.t_s);
    samples.plv.push(...s.sensor_p_lv_mmHg);
    samples.pao.push(...s.sensor_p_ao_mmHg);
    samples.hr.push(...s.hr_bpm);
    const keep = samples.t.length - 600;
    if (keep > 0) for (const key in samples) samples[key].splice(0, keep);
    showPressures();
  };
  socket.onclose = () => { if (sessionStorage.getItem(TOKEN_KEY)) setTimeout(() => openStream(token), 2000); };
}

function showPressures() {
  const n = samples.t.length;
  const hr = samples.hr[n - 1];
  if (!n || !(hr > 0) || samples.t[n - 1] - samples.t[0] < 60 / hr) return;
  const since = samples.t[n - 1] - 60 / hr;
  const plv = [], pao = [];
  for (let i = 0; i < n; i++) {
    if (samples.t[i] <= since) continue;
    if (samples.plv[i] !== null) plv.push(samples.plv[i]);
    if (samples.pao[i] !== null) pao.push(samples.pao[i]);
  }
  if (!pao.length || !plv.length) return;
  $("m-pao").textContent = fmt(pao.reduce((a, b) => a + b, 0) / pao.length, 1, "mmHg");
  $("m-plv").textContent = `${fmt(Math.max(...plv), 1, "mmHg")} / ${fmt(Math.min(...plv), 1, "mmHg")}`;
  $("m-hr").textContent = fmt(hr, 0, "bpm");
}

async function action(what, done, method, path, body) {
  try {
    const answer = await api(method, path, body);
    say(done, true);
    poll();
    return answer;
  } catch (error) {
    say(`${what} failed: ${error.message}`);
    return null;
  }
}

$("signin-form").addEventListener("submit", (event) => {
  event.preventDefault();
  signIn($("token").value.trim());
});
$("signout").addEventListener("click", signOut);
$("estop").addEventListener("click", () => action("E-stop", "E-stop sent: the rig goes to its safe state.", "POST", "/estop"));
$("ack").addEventListener("click", () => action("Acknowledge", "Fault acknowledged: runs may start again.", "POST", "/faults/acknowledge"));
$("stop").addEventListener("click", () => runId && action("Stop", "Stop requested: the run ends at the next step.", "POST", `/runs/${runId}/stop`));
$("start-form").addEventListener("submit", async (event) => {
  event.preventDefault();
  const body = { protocol: $("protocol").value, paced: $("paced").checked };
  if ($("design").value) body.design = $("design").value;
  if ($("controller").value) body.controller = $("controller").value;
  const answer = await action("Start", `Run of ${body.protocol} started.`, "POST", "/runs", body);
  if (answer) runId = answer.run_id;
});

for (const button of document.querySelectorAll("#pages button")) {
  button.addEventListener("click", () => showPage(button.dataset.page));
}
window.hmcl = { api, say, fmt, $, pages, showPage, role: () => role, token: () => sessionStorage.getItem(TOKEN_KEY) };

if (sessionStorage.getItem(TOKEN_KEY)) signIn(sessionStorage.getItem(TOKEN_KEY));
