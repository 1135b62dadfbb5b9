// iar's web console: one WebSocket to iard (web/PROTOCOL.md), uPlot for the plots.
// No framework, no build step. Everything shown arrives on the socket; every action
// goes out on it as a call of the gRPC API's own handlers, and every reply is shown.
/* global uPlot */

const $ = (id) => document.getElementById(id);
const TOKEN_KEY = "iar.token";
const HIST_MAX_BINS = 20;

// ---- state -------------------------------------------------------------------------
const st = {
  ws: null,
  hello: null,
  enums: {},
  idx: {}, // bin field name -> column
  bins: [], // newest last; trimmed to hello.history_s
  newestT: null,
  binsReceived: 0,
  status: null,
  table: null,
  config: null,
  operator: true,
  dirty: false,
  rafPending: false,
  drawTimes: [],
  frames: 0,
  exp: null, // the set shown: {setId, runsAsked, runs: Map, summary, status, cur: [], last: []}
  sets: new Map(), // stored sets by id: {set, summary}
  calBusy: false,
};

const stats = {
  frames: 0,
  fps: 0,
  bins_received: 0,
  newest_t_s: null,
  latest: null,
  window_s: 10,
  plot_points: 0,
  connected: false,
  operator: null,
  hist: { edges: [], counts: [] },
  exp: null,
  console_errors: 0,
  replies: 0,
  last_reply: null,
};
window.iarStats = stats;

// ---- enums -------------------------------------------------------------------------
function enumName(type, v) {
  if (v === null || v === undefined) return "—";
  if (typeof v === "string") return v;
  const t = st.enums[`iar.v1.${type}`];
  return (t && t[String(v)]) || String(v);
}
function motionStateName(v) {
  return enumName("MotionState", v).replace(/^MOTION_STATE_/, "");
}

// ---- formatting ----------------------------------------------------------------------
function fmt(x, digits = 4) {
  if (x === null || x === undefined) return "—";
  if (typeof x !== "number") return String(x);
  // NaN, and a rate over no time yet (a frozen clock), show as unknown.
  if (!Number.isFinite(x)) return "—";
  // No "-0.0000": what rounds to zero shows as zero.
  return (Math.abs(x) < 0.5 * 10 ** -digits ? 0 : x).toFixed(digits);
}
// Tick labels with the digits their spacing needs (errors of a few ten-thousandths of
// an inch beside positions of inches): uPlot hands the increment it chose.
function tickValues(u, splits, axisIdx, space, incr) {
  let d = Math.max(0, Math.ceil(-Math.log10(incr || 1) - 1e-9));
  if (Math.abs(incr * 10 ** d - Math.round(incr * 10 ** d)) > 1e-6) d++;
  d = Math.min(7, d);
  return splits.map((v) => (v === null ? "" : v.toFixed(d)));
}
function esc(s) {
  return String(s).replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" })[c]);
}

// ---- the log of calls and replies --------------------------------------------------------
function logLine(cls, text) {
  const li = document.createElement("li");
  li.className = cls;
  li.textContent = `${new Date().toLocaleTimeString()}  ${text}`;
  const log = $("log");
  log.prepend(li);
  while (log.children.length > 200) log.lastChild.remove();
  return li;
}
function showReply(rpc, r) {
  const el = $("last-reply");
  if (r.ok) {
    el.className = "reply ok";
    el.textContent = `${rpc}: OK ${JSON.stringify(r.message)}`;
  } else {
    el.className = "reply refused";
    el.textContent = `${rpc}: ${r.code} — ${r.message}`;
  }
  el.dataset.rpc = rpc;
  el.dataset.ok = String(r.ok);
  el.dataset.code = r.ok ? "" : r.code;
  stats.replies++;
  stats.last_reply = { rpc, ok: r.ok, code: r.ok ? "" : r.code, message: r.message, shown: el.textContent };
}

// ---- calls -------------------------------------------------------------------------------
let nextId = 1;
const pending = new Map();

// Calls `rpc` with `request`; resolves to the reply {ok, message, code}. `quiet` calls
// (the page's own background reads) are logged only when they fail.
function call(rpc, request = {}, { onEvent = null, quiet = false } = {}) {
  const id = nextId++;
  if (!quiet) logLine("call", `→ ${rpc} ${JSON.stringify(request)}`);
  if (!st.ws || st.ws.readyState !== WebSocket.OPEN) {
    const r = { ok: false, code: "UNAVAILABLE", message: "not connected to iard" };
    logLine("refused", `✗ ${rpc} ${r.code}: ${r.message}`);
    if (!quiet) showReply(rpc, r);
    return Promise.resolve(r);
  }
  return new Promise((resolve) => {
    pending.set(id, { rpc, onEvent, quiet, resolve });
    st.ws.send(JSON.stringify({ op: "call", id, rpc, request }));
  });
}

function onReply(m) {
  const p = pending.get(m.id);
  if (!p) return;
  pending.delete(m.id);
  if (m.ok) {
    if (!p.quiet) logLine("ok", `← ${p.rpc} OK ${JSON.stringify(m.message)}`);
  } else {
    logLine("refused", `✗ ${p.rpc} ${m.code}: ${m.message}`);
  }
  if (!p.quiet) showReply(p.rpc, m);
  if (m.ok && TABLE_REPLIES.test(p.rpc) && m.message && "encoder_in" in m.message) onTable(m.message);
  p.resolve(m);
}

function onEvent(m) {
  const p = pending.get(m.id);
  if (p && p.onEvent) p.onEvent(m.message);
}

// ---- the socket ----------------------------------------------------------------------------
function connect() {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  const ws = new WebSocket(`${proto}//${location.host}/ws`);
  st.ws = ws;
  ws.onopen = () => {
    setBadge("conn", "connected", "good");
    stats.connected = true;
  };
  ws.onclose = () => {
    stats.connected = false;
    setBadge("conn", "disconnected — retrying", "bad");
    for (const [id, p] of pending) {
      pending.delete(id);
      const r = { ok: false, code: "UNAVAILABLE", message: "the connection to iard closed" };
      logLine("refused", `✗ ${p.rpc} ${r.code}: ${r.message}`);
      p.resolve(r);
    }
    setTimeout(connect, 1000);
  };
  ws.onmessage = (ev) => {
    let m;
    try {
      m = JSON.parse(ev.data);
    } catch (e) {
      logLine("refused", `bad message from iard: ${e}`);
      return;
    }
    switch (m.type) {
      case "hello": onHello(m); break;
      case "plot": onPlot(m.bins); break;
      case "status": onStatus(m.status); break;
      case "table": onTable(m.table); break;
      case "experiment": onExperimentEvent(m.event); break;
      case "auth": onAuth(m); break;
      case "reply": onReply(m); break;
      case "event": onEvent(m); break;
      case "error": logLine("refused", `iard could not take a message: ${m.message}`); break;
      default: break;
    }
  };
}

function setBadge(id, text, cls) {
  const el = $(id);
  el.textContent = text;
  el.className = `badge ${cls || ""}`;
}

async function onHello(h) {
  st.hello = h;
  st.idx = {};
  h.bin_fields.forEach((f, i) => { st.idx[f] = i; });
  st.bins = [];
  st.newestT = null;
  $("daemon").textContent =
    `iard ${h.version} · ${fmt(h.rate_hz, 0)} Hz${h.simulated ? " · simulated lab" : ""} · bins ${fmt(h.bin_s * 1000, 0)} ms`;
  const sel = $("exp-scheme");
  const keep = sel.value;
  sel.innerHTML = "";
  for (const s of h.schemes) {
    const o = document.createElement("option");
    o.value = String(s);
    o.textContent = String(s);
    sel.append(o);
  }
  sel.value = keep && h.schemes.map(String).includes(keep) ? keep : String(h.schemes.includes(2) ? 2 : h.schemes[0]);
  setOperator(h.operator, h.operator_reason);
  const token = sessionStorage.getItem(TOKEN_KEY);
  if (token) st.ws.send(JSON.stringify({ op: "auth", token }));
  const cfg = await call("CalibrationService/GetConfig", {}, { quiet: true });
  if (cfg.ok) st.config = cfg.message;
  const tbl = await call("TableService/GetTableStatus", {}, { quiet: true });
  if (tbl.ok && !st.table) st.table = tbl.message;
  refreshCalibration();
  refreshSets();
  renderTable();
}

function setOperator(op, reason) {
  st.operator = op;
  stats.operator = op;
  setBadge("operator", op ? "operator" : "read-only", op ? "good" : "warn");
  $("operator").title = reason || "";
  $("auth-form").hidden = op && !sessionStorage.getItem(TOKEN_KEY);
  $("auth-reason").textContent = op ? "" : reason || "";
}

function onAuth(m) {
  setOperator(m.operator, m.operator_reason);
  logLine(m.operator ? "ok" : "refused",
    `auth: ${m.operator ? "operator" : "not operator"}${m.operator_reason ? ` — ${m.operator_reason}` : ""}`);
}

// ---- the live plot -------------------------------------------------------------------------
function col(name) { return st.idx[name]; }

function onPlot(bins) {
  if (!st.hello || !bins || bins.length === 0) return;
  const it = col("t_s");
  for (const b of bins) st.bins.push(b);
  st.binsReceived += bins.length;
  st.newestT = st.bins[st.bins.length - 1][it];
  // Keep history_s.
  const oldest = st.newestT - st.hello.history_s;
  let drop = 0;
  while (drop < st.bins.length && st.bins[drop][it] < oldest) drop++;
  if (drop > 0) st.bins.splice(0, drop);
  if (st.exp && st.exp.running) {
    const ip = col("pos_in"), ie = col("enc_in");
    for (const b of bins) st.exp.cur.push([b[it], b[ip], b[ie]]);
  }
  const b = st.bins[st.bins.length - 1];
  stats.bins_received = st.binsReceived;
  stats.newest_t_s = st.newestT;
  stats.latest = {
    t_s: b[it], pos_in: b[col("pos_in")], enc_in: b[col("enc_in")], err_in: b[col("err_in")],
    sigma_in: b[col("sigma_in")], state: b[col("state")], state_name: motionStateName(b[col("state")]),
  };
  st.dirty = true;
  if (!st.rafPending) {
    st.rafPending = true;
    requestAnimationFrame(draw);
  }
}

let plotPos = null;
let plotErr = null;
let plotHist = null;
let plotTrace = null;
let xRange = [0, 1];

function plotWidth(id) {
  return Math.max(300, $(id).clientWidth || 800);
}

function makePlots() {
  const xScale = { time: false, range: () => xRange };
  const axes = (ylabel) => [
    { label: "t (s, sample clock)", stroke: "#ccc", grid: { stroke: "#333" }, ticks: { stroke: "#444" }, values: tickValues },
    { label: ylabel, stroke: "#ccc", grid: { stroke: "#333" }, ticks: { stroke: "#444" }, size: 70, values: tickValues },
  ];
  plotPos = new uPlot({
    width: plotWidth("plot-pos"), height: 300, title: "inertial position and encoder",
    scales: { x: xScale }, axes: axes("in"), legend: { live: false },
    cursor: { drag: { x: false, y: false } },
    series: [
      {},
      { label: "position max", stroke: "rgba(90,170,255,0.35)", width: 1, points: { show: false } },
      { label: "position min", stroke: "rgba(90,170,255,0.35)", width: 1, points: { show: false } },
      { label: "position", stroke: "#5af", width: 1.5, points: { show: false } },
      { label: "encoder", stroke: "#fb3", width: 1.5, dash: [6, 3], points: { show: false } },
    ],
    bands: [{ series: [1, 2], fill: "rgba(90,170,255,0.18)" }],
  }, [[], [], [], [], []], $("plot-pos"));
  plotErr = new uPlot({
    width: plotWidth("plot-err"), height: 260, title: "error = position − encoder, with ±2σ",
    scales: { x: xScale }, axes: axes("in"), legend: { live: false },
    cursor: { drag: { x: false, y: false } },
    series: [
      {},
      { label: "+2σ", stroke: "rgba(120,220,120,0.6)", width: 1, points: { show: false } },
      { label: "−2σ", stroke: "rgba(120,220,120,0.6)", width: 1, points: { show: false } },
      { label: "error max", stroke: "rgba(255,110,110,0.3)", width: 1, points: { show: false } },
      { label: "error min", stroke: "rgba(255,110,110,0.3)", width: 1, points: { show: false } },
      { label: "error", stroke: "#f66", width: 1.5, points: { show: false } },
      { label: "lost samples", stroke: "#f0f", width: 0, paths: () => null, points: { show: true, size: 4, fill: "#f0f" } },
    ],
    bands: [
      { series: [1, 2], fill: "rgba(120,220,120,0.10)" },
      { series: [3, 4], fill: "rgba(255,110,110,0.18)" },
    ],
  }, [[], [], [], [], [], [], []], $("plot-err"));
  const small = (id, title, xlabel, ylabel, series, zeroY) => new uPlot({
    width: plotWidth(id), height: 200, title, legend: { live: false },
    cursor: { drag: { x: false, y: false } },
    // Empty (no run yet): unit ranges, so the axes show.
    scales: {
      x: { time: false, range: (u, lo, hi) => (lo === null || hi === null ? [0, 1] : uPlot.rangeNum(lo, hi, 0.1, true)) },
      y: { range: (u, lo, hi) => (lo === null || hi === null ? [0, 1] : uPlot.rangeNum(zeroY ? Math.min(0, lo) : lo, hi, 0.1, true)) },
    },
    axes: [
      { label: xlabel, stroke: "#ccc", grid: { stroke: "#333" }, values: tickValues },
      { label: ylabel, stroke: "#ccc", grid: { stroke: "#333" }, size: 60, values: tickValues },
    ],
    series,
  }, series.map(() => []), $(id));
  plotHist = small("plot-hist", "run errors", "err (in)", "runs", [
    {},
    { label: "runs", stroke: "#f66", fill: "rgba(255,110,110,0.4)", paths: uPlot.paths.bars({ size: [0.9, 80] }), points: { show: false } },
  ], true);
  plotTrace = small("plot-trace", "run trace (from the live plot)", "t in run (s)", "in", [
    {},
    { label: "position", stroke: "#5af", points: { show: false } },
    { label: "encoder", stroke: "#fb3", dash: [6, 3], points: { show: false } },
  ], false);
  new ResizeObserver(() => {
    plotPos.setSize({ width: plotWidth("plot-pos"), height: 300 });
    plotErr.setSize({ width: plotWidth("plot-err"), height: 260 });
    plotHist.setSize({ width: plotWidth("plot-hist"), height: 200 });
    plotTrace.setSize({ width: plotWidth("plot-trace"), height: 200 });
    st.dirty = true;
    if (!st.rafPending) { st.rafPending = true; requestAnimationFrame(draw); }
  }).observe($("live"));
}

// Min/max envelopes of the window's bins at no more than one point per column.
function windowData() {
  const W = Number($("window-s").value);
  stats.window_s = W;
  const it = col("t_s");
  const hi = st.newestT;
  const lo = hi - W;
  xRange = [lo, hi];
  let first = st.bins.length;
  while (first > 0 && st.bins[first - 1][it] >= lo) first--;
  const n = st.bins.length - first;
  const cols = Math.max(100, plotWidth("plot-pos"));
  const stride = Math.max(1, Math.ceil(n / cols));
  const I = {
    n: col("n"), pmin: col("pos_min_in"), pmax: col("pos_max_in"), p: col("pos_in"), e: col("enc_in"),
    emin: col("err_min_in"), emax: col("err_max_in"), err: col("err_in"), s: col("sigma_in"), gap: col("gap"),
  };
  const t = [], pmax = [], pmin = [], p = [], e = [], sp = [], sm = [], emax = [], emin = [], err = [], gap = [];
  let windowGaps = 0;
  const lo2 = (a, b) => (a === null ? b : b === null ? a : Math.min(a, b));
  const hi2 = (a, b) => (a === null ? b : b === null ? a : Math.max(a, b));
  for (let i = first; i < st.bins.length; i += stride) {
    const end = Math.min(st.bins.length, i + stride);
    let bpmin = null, bpmax = null, bemin = null, bemax = null, g = 0;
    for (let j = i; j < end; j++) {
      const b = st.bins[j];
      bpmin = lo2(bpmin, b[I.pmin]);
      bpmax = hi2(bpmax, b[I.pmax]);
      bemin = lo2(bemin, b[I.emin]);
      bemax = hi2(bemax, b[I.emax]);
      g += b[I.gap] || 0;
    }
    const last = st.bins[end - 1];
    windowGaps += g;
    t.push(last[it]);
    pmax.push(bpmax); pmin.push(bpmin); p.push(last[I.p]); e.push(last[I.e]);
    const s = last[I.s];
    sp.push(s === null ? null : 2 * s); sm.push(s === null ? null : -2 * s);
    emax.push(bemax); emin.push(bemin); err.push(last[I.err]);
    // A bin with lost samples: a mark on the band's lower edge, not over the error.
    gap.push(g > 0 ? (s === null ? 0 : -2 * s) : null);
  }
  stats.plot_points = t.length;
  return { pos: [t, pmax, pmin, p, e], err: [t, sp, sm, emax, emin, err, gap], windowGaps };
}

function draw(now) {
  st.rafPending = false;
  if (!st.dirty || !st.hello || st.newestT === null) return;
  st.dirty = false;
  const d = windowData();
  plotPos.setData(d.pos);
  plotErr.setData(d.err);
  drawTrace();
  renderReadout(d.windowGaps);
  st.frames++;
  stats.frames = st.frames;
  st.drawTimes.push(now);
  while (st.drawTimes.length && st.drawTimes[0] < now - 2000) st.drawTimes.shift();
  stats.fps = st.drawTimes.length > 1
    ? ((st.drawTimes.length - 1) * 1000) / (now - st.drawTimes[0]) : 0;
  $("draw-rate").textContent = `${fmt(stats.fps, 0)} frames/s · ${stats.plot_points} points`;
}

function renderReadout(windowGaps) {
  const l = stats.latest;
  if (!l) return;
  $("ro-t").textContent = fmt(l.t_s, 2);
  $("ro-pos").textContent = fmt(l.pos_in, 4);
  $("ro-enc").textContent = fmt(l.enc_in, 4);
  $("ro-err").textContent = fmt(l.err_in, 4);
  $("ro-sigma").textContent = fmt(l.sigma_in, 4);
  const name = l.state_name;
  const cls = name === "DEGRADED" || name === "FAULT" ? "bad"
    : name === "MOVING" || name === "ZUPT_IN_PROGRESS" ? "warn" : "good";
  setBadge("motion-state", name, cls);
  $("st-window-gaps").textContent = `${windowGaps} samples`;
}

// ---- status and table ------------------------------------------------------------------------
function onStatus(s) {
  st.status = s;
  const health = s.not_serving ? `NOT_SERVING — ${s.not_serving}` : "SERVING";
  const motion = s.motion_not_serving ? `NOT_SERVING — ${s.motion_not_serving}` : "SERVING";
  setBadge("health", s.not_serving ? "NOT SERVING" : s.motion_not_serving ? "motion NOT SERVING" : "SERVING",
    s.not_serving ? "bad" : s.motion_not_serving ? "warn" : "good");
  $("health").title = s.not_serving || s.motion_not_serving || "";
  $("st-health").textContent = health;
  $("st-health").className = s.not_serving ? "bad-text" : "";
  $("st-motion-health").textContent = motion;
  $("st-motion-health").className = s.motion_not_serving ? "bad-text" : "";
  const recs = (s.fault_records || []).map((r) =>
    `${r.kind}${r.latched ? " (latched)" : ""} ×${r.count}: ${r.cause}`);
  $("st-faults").textContent = recs.length ? recs.join("; ") : "none";
  $("st-faults").className = (s.fault_records || []).some((r) => r.latched) ? "bad-text" : "";
  $("st-das").textContent = `${s.das_profile} · ${fmt(s.rate_hz, 1)} Hz${s.das_failure ? ` · FAILED: ${s.das_failure}` : ""}`;
  $("st-period").textContent =
    `${fmt(s.period_error_p50_us, 0)} / ${fmt(s.period_error_p99_us, 0)} / ${fmt(s.period_error_max_us, 0)} µs`;
  $("st-samples").textContent = `${s.samples} / ${s.overruns}`;
  $("st-lost").textContent = `${s.lost_samples} / ${s.bridged_samples}`;
  $("st-gaps").textContent = `${s.gaps_total} (${s.gap_samples_total})`;
}

function onTable(t) {
  st.table = t;
  renderTable();
}

function renderTable() {
  const t = st.table;
  const c = st.config;
  const travel = c ? ` · travel ${fmt(c.travel_min_in, 2)}–${fmt(c.travel_max_in, 2)} in` : "";
  if (!t) {
    $("st-table").textContent = `—${travel}`;
    return;
  }
  const flags = [t.homed ? "homed" : "NOT HOMED", t.moving ? "moving" : "still", t.ready ? "ready" : "not ready"];
  $("st-table").textContent =
    `encoder ${fmt(t.encoder_in, 4)} in · ${t.mode} · ${flags.join(", ")}${(t.faults || []).length ? ` · faults: ${t.faults.join(", ")}` : ""}${travel}`;
  $("st-table").dataset.encoderIn = String(t.encoder_in);
}

async function refreshCalibration() {
  const r = await call("CalibrationService/GetCalibration", {}, { quiet: true });
  if (!r.ok) return;
  const c = r.message;
  $("st-cal").textContent =
    `SF ${fmt(c.scale_factor, 6)} · bias ${fmt(c.bias_g * 1e6, 2)} µG · ${fmt(c.bias_rate_g_per_s * 1e6, 3)} µG/s · ${c.integration_method} · ${fmt(c.rate_hz, 1)} Hz`;
}

// ---- actions ----------------------------------------------------------------------------------
const jogSteps = () => Array.from($("jog-step").options).map((o) => o.value);

function zupt() { return call("PositionService/Zupt", {}).then((r) => { if (r.ok) refreshCalibration(); return r; }); }
function setPosition() {
  const v = Number($("set-pos-in").value);
  if (!Number.isFinite(v)) {
    logLine("refused", `set position: "${$("set-pos-in").value}" is not a number of inches`);
    return Promise.resolve(null);
  }
  return call("PositionService/SetPosition", { position_in: v });
}
function jog(sign) {
  return call("TableService/MoveIncremental", { distance_in: sign * Number($("jog-step").value) });
}
function moveAbsolute() {
  const v = Number($("move-abs-in").value);
  if (!Number.isFinite(v)) {
    logLine("refused", `move absolute: "${$("move-abs-in").value}" is not a number of inches`);
    return Promise.resolve(null);
  }
  return call("TableService/MoveAbsolute", { position_in: v });
}
function standardMove() { return call("TableService/Contour", { frames: st.hello ? st.hello.standard_move : "" }); }
function home() { return call("TableService/Home", {}); }
function abort() { return call("TableService/Abort", {}); }
function estop() { return call("SystemService/EmergencyStop", {}); }
// Every TableService call and EmergencyStop answer with the TableStatus.
const TABLE_REPLIES = /^(TableService\/|SystemService\/EmergencyStop$)/;
function clearFaults() { return call("SystemService/ClearFaults", {}); }
function stepJog(dir) {
  const s = jogSteps();
  const i = s.indexOf($("jog-step").value);
  $("jog-step").value = s[Math.max(0, Math.min(s.length - 1, i + dir))];
}

function bindControls() {
  $("btn-zupt").onclick = zupt;
  $("btn-set-pos").onclick = setPosition;
  $("btn-home").onclick = home;
  $("btn-standard").onclick = standardMove;
  $("btn-jog-minus").onclick = () => jog(-1);
  $("btn-jog-plus").onclick = () => jog(+1);
  $("btn-move-abs").onclick = moveAbsolute;
  $("btn-abort").onclick = abort;
  $("btn-estop").onclick = estop;
  $("btn-clear").onclick = clearFaults;
  $("window-s").onchange = () => { st.dirty = true; requestAnimationFrame(draw); };
  $("exp-form").onsubmit = (e) => { e.preventDefault(); startSet(); };
  $("exp-cancel").onclick = cancelSet;
  $("sets-refresh").onclick = refreshSets;
  $("cal-run").onclick = calibrate;
  $("auth-form").onsubmit = (e) => {
    e.preventDefault();
    const token = $("token").value.trim();
    if (!token) return;
    sessionStorage.setItem(TOKEN_KEY, token);
    $("token").value = "";
    st.ws.send(JSON.stringify({ op: "auth", token }));
  };
  $("token-forget").onclick = () => {
    sessionStorage.removeItem(TOKEN_KEY);
    st.ws.send(JSON.stringify({ op: "auth", token: null }));
  };
  document.addEventListener("keydown", (e) => {
    const tag = (e.target && e.target.tagName) || "";
    if (["INPUT", "SELECT", "TEXTAREA"].includes(tag) || e.ctrlKey || e.metaKey || e.altKey) return;
    const k = e.key;
    const act = {
      z: zupt, Z: zupt, s: setPosition, S: setPosition, h: home, H: home, m: standardMove, M: standardMove,
      a: abort, A: abort, " ": abort, e: estop, E: estop, c: clearFaults, C: clearFaults,
      ArrowLeft: () => jog(-1), ArrowRight: () => jog(+1),
      "+": () => stepJog(+1), "=": () => stepJog(+1), "-": () => stepJog(-1), _: () => stepJog(-1),
    }[k];
    if (act) {
      e.preventDefault();
      act();
    }
  });
}

// ---- experiments --------------------------------------------------------------------------------
function oneofOf(ev) {
  // {"set_id":7,"event":{"run":{…}}}: the oneof, externally tagged.
  // iard's serde names the variants as prost's enum does ("Run"); PROTOCOL.md
  // writes them as the proto's field names ("run"): either is taken.
  const inner = ev.event || {};
  const key = Object.keys(inner)[0];
  return key === undefined ? [undefined, undefined] : [key.toLowerCase(), inner[key]];
}

function showSet(setId, runsAsked, scheme, mode) {
  if (st.exp && st.exp.setId === setId) return;
  st.exp = { setId, runsAsked, scheme, mode, runs: new Map(), summary: null, status: "running", running: true, cur: [], last: [] };
  $("exp-runs-table").querySelector("tbody").innerHTML = "";
  $("exp-summary").textContent = "";
  renderExp();
}

function onExperimentEvent(ev) {
  if (!ev) return;
  const setId = Number(ev.set_id);
  const [kind, body] = oneofOf(ev);
  if (!kind) return;
  if (kind === "started") {
    showSet(setId, body.runs_asked, body.scheme, body.mode);
  } else if (!st.exp || st.exp.setId !== setId) {
    if (st.exp && st.exp.running) return; // another set's events while ours runs
    showSet(setId, null, null, null);
  }
  const x = st.exp;
  if (kind === "run") {
    if (!x.runs.has(body.run)) {
      x.runs.set(body.run, body);
      x.last = x.cur;
      x.cur = [];
    }
  } else if (kind === "summary") {
    x.summary = body;
    if (x.runsAsked === null) x.runsAsked = body.runs;
  } else if (kind === "ended") {
    x.status = body.status;
    x.running = false;
    x.runsAsked = body.runs_asked;
    if (body.error) x.error = body.error;
    refreshSets();
  }
  renderExp();
}

function renderExp() {
  const x = st.exp;
  if (!x) return;
  const runs = Array.from(x.runs.values()).sort((a, b) => a.run - b.run);
  const tbody = $("exp-runs-table").querySelector("tbody");
  tbody.innerHTML = runs.map((r) => `<tr data-run="${r.run}"><td>${r.run}</td><td>${fmt(r.calc_in)}</td><td>${fmt(r.actual_in)}</td>` +
    `<td>${fmt(r.err_in)}</td><td>${fmt(r.sigma_in)}</td><td>${fmt(r.elapsed_s, 2)}</td>` +
    `<td>${r.lost_samples || 0}/${r.bridged_samples || 0}</td></tr>`).join("");
  const asked = x.runsAsked || runs.length || 1;
  $("exp-progress").max = asked;
  $("exp-progress").value = runs.length;
  $("exp-progress-text").textContent = `${runs.length}/${x.runsAsked ?? "?"} runs`;
  $("exp-title").textContent = `set ${x.setId}${x.scheme ? ` · scheme ${x.scheme}` : ""}${x.mode ? ` · ${x.mode}` : ""} · ${x.status}${x.error ? ` — ${x.error}` : ""}`;
  $("exp-cancel").disabled = !x.running;
  if (x.summary) {
    const s = x.summary;
    $("exp-summary").textContent = `mean ${fmt(s.mean_in)} in · std ${fmt(s.std_in)} in · max err ${fmt(s.max_err_in)} in · within 2σ ${fmt(s.within_2sigma * 100, 0)} %`;
  }
  drawHistogram(runs.map((r) => r.err_in).filter((v) => Number.isFinite(v)));
  stats.exp = { set_id: x.setId, status: x.status, runs: runs.map((r) => ({ run: r.run, calc_in: r.calc_in, actual_in: r.actual_in, err_in: r.err_in })), summary: x.summary };
  st.dirty = true;
  if (!st.rafPending) { st.rafPending = true; requestAnimationFrame(draw); }
}

function drawHistogram(errs) {
  if (!plotHist) return;
  if (errs.length === 0) {
    plotHist.setData([[], []]);
    stats.hist = { edges: [], counts: [] };
    return;
  }
  let lo = Math.min(...errs), hi = Math.max(...errs);
  if (hi - lo < 1e-6) {
    const w = Math.max(1e-4, Math.abs(lo) * 0.1);
    lo -= w; hi += w;
  }
  const k = Math.min(HIST_MAX_BINS, Math.max(3, Math.ceil(Math.log2(errs.length)) + 1));
  const w = (hi - lo) / k;
  const counts = new Array(k).fill(0);
  for (const v of errs) counts[Math.min(k - 1, Math.floor((v - lo) / w))]++;
  const edges = Array.from({ length: k + 1 }, (_, i) => lo + i * w);
  const centres = counts.map((_, i) => lo + (i + 0.5) * w);
  plotHist.setData([centres, counts]);
  plotHist.setScale("x", { min: lo, max: hi }); // whole bars, edge to edge
  stats.hist = { edges, counts };
}

function drawTrace() {
  const x = st.exp;
  if (!x || !plotTrace) return;
  const tr = x.running && x.cur.length > 1 ? x.cur : x.last;
  if (!tr || tr.length < 2) return;
  const t0 = tr[0][0];
  plotTrace.setData([tr.map((r) => r[0] - t0), tr.map((r) => r[1]), tr.map((r) => r[2])]);
}

async function startSet() {
  const runs = Number($("exp-runs").value);
  if (!Number.isInteger(runs) || runs < 1 || runs > 10000) {
    logLine("refused", `start set: runs "${$("exp-runs").value}" must be a whole number 1..10000`);
    return;
  }
  const req = {
    scheme: Number($("exp-scheme").value), runs, mode: Number($("exp-mode").value), trace: $("exp-trace").checked,
  };
  await call("ExperimentService/StartExperiment", req, { onEvent: onExperimentEvent });
  refreshSets();
}

function cancelSet() {
  if (st.exp) call("ExperimentService/CancelExperiment", { id: st.exp.setId });
}

async function refreshSets() {
  const r = await call("ExperimentService/ListExperiments", {}, { quiet: true });
  if (!r.ok) return;
  const sets = (r.message.sets || []).slice(0, 20);
  for (const s of sets) {
    const id = Number(s.id);
    const known = st.sets.get(id);
    st.sets.set(id, { set: s, summary: known && known.set.status === s.status ? known.summary : null });
  }
  renderSets(sets);
  for (const s of sets) {
    const id = Number(s.id);
    if (st.sets.get(id).summary || s.runs_done === 0) continue;
    const g = await call("ExperimentService/GetExperiment", { id }, { quiet: true });
    if (g.ok) {
      st.sets.get(id).summary = g.message.summary;
      renderSets(sets);
    }
  }
}

function renderSets(sets) {
  const tbody = $("sets-table").querySelector("tbody");
  tbody.innerHTML = sets.map((s) => {
    const id = Number(s.id);
    const sum = (st.sets.get(id) || {}).summary;
    const started = new Date(s.started_unix_s * 1000).toLocaleString();
    const dl = ["csv", "log", "json", "mcap"].map((f) =>
      `<a href="/api/experiments/${id}/export?format=${f}" download>${f === "log" ? "1989 log" : f.toUpperCase()}</a>`).join(" ");
    return `<tr data-set="${id}"><td>${id}</td><td>${s.scheme}</td><td>${esc(s.mode)}</td><td>${esc(s.source)}</td>` +
      `<td>${s.runs_done}/${s.runs_asked}</td><td class="status-${esc(s.status)}">${esc(s.status)}${s.error ? ` — ${esc(s.error)}` : ""}</td>` +
      `<td>${esc(started)}</td><td>${sum ? fmt(sum.mean_in) : "—"}</td><td>${sum ? fmt(sum.std_in) : "—"}</td>` +
      `<td>${sum ? fmt(sum.max_err_in) : "—"}</td><td>${sum ? `${fmt(sum.within_2sigma * 100, 0)} %` : "—"}</td><td>${dl}</td></tr>`;
  }).join("");
}

// ---- calibration --------------------------------------------------------------------------------
async function calibrate() {
  if (st.calBusy) return;
  st.calBusy = true;
  $("cal-run").disabled = true;
  $("cal-progress").value = 0;
  $("cal-result").textContent = "";
  let result = null;
  const r = await call("CalibrationService/CalibrateAccelerometer", {}, {
    onEvent: (p) => {
      $("cal-progress").value = p.fraction || 0;
      $("cal-step").textContent = `${p.step} (${fmt((p.fraction || 0) * 100, 0)} %)`;
      if (p.result) result = p;
    },
  });
  st.calBusy = false;
  $("cal-run").disabled = false;
  if (r.ok && result) {
    const c = result.result;
    $("cal-progress").value = 1;
    $("cal-result").textContent =
      `scale factor ${fmt(c.scale_factor, 6)} = encoder ${fmt(result.encoder_distance_in)} in / computed ${fmt(result.computed_distance_in)} in · bias ${fmt(c.bias_g * 1e6, 2)} µG`;
  } else if (!r.ok) {
    $("cal-result").textContent = `refused: ${r.code} — ${r.message}`;
    $("cal-result").className = "bad-text";
  }
  refreshCalibration();
}

// ---- start -----------------------------------------------------------------------------------------
window.addEventListener("error", () => { stats.console_errors++; });
async function loadEnums() {
  try {
    const r = await fetch("/api/enums");
    if (r.ok) st.enums = await r.json();
    else logLine("refused", `/api/enums: HTTP ${r.status}`);
  } catch (e) {
    logLine("refused", `/api/enums: ${e}`);
  }
}

makePlots();
bindControls();
loadEnums().then(connect);
