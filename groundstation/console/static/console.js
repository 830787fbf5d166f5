// The swarm console page: one WebSocket, a map (SVG), three charts, the vehicle table, the
// event log and the operator's buttons. Plain JS, no library, no network beyond this server.
"use strict";

const NS = "http://www.w3.org/2000/svg";
const COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
  "#bcbd22", "#17becf", "#f7b6d2"];
const TRAIL = 40;          // positions kept per vehicle
const MAP_W = 900;         // map width in SVG pixels; the height follows the domain
const PAD = 44;            // room for the axes
const PAD_LEFT = 76;       // ... and for the y labels in units and metres

const token = new URLSearchParams(location.search).get("token");
const state = { scene: null, frames: 0, last: null, series: [], events: [], answers: [],
  trails: new Map(), groups: new Map(), operator: false, replay: null };
window.consoleState = state;  // for the browser tests and the curious

const $ = (id) => document.getElementById(id);
function el(tag, attrs = {}, parent = null) {
  const e = document.createElementNS(NS, tag);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  if (parent) parent.appendChild(e);
  return e;
}
const fmt = (x, d = 2) => (x === null || x === undefined ? "–" : Number(x).toFixed(d));
const colour = (id) => COLOURS[(id - 1) % COLOURS.length];

// -- map ------------------------------------------------------------------------------------------
let sx, sy, unitPx, mapH;
function drawScene(scene) {
  const [x0, x1, y0, y1] = scene.domain;
  unitPx = (MAP_W - PAD_LEFT - PAD) / (x1 - x0);
  mapH = Math.round((y1 - y0) * unitPx) + 2 * PAD;
  sx = (x) => PAD_LEFT + (x - x0) * unitPx;
  sy = (y) => mapH - PAD - (y - y0) * unitPx;  // north up
  const svg = $("map");
  svg.setAttribute("viewBox", `0 0 ${MAP_W} ${mapH}`);
  svg.replaceChildren();
  el("image", { href: heatMap(scene), x: sx(x0), y: sy(y1), width: (x1 - x0) * unitPx,
    height: (y1 - y0) * unitPx, preserveAspectRatio: "none" }, svg);
  if (scene.rings) {
    // A polygon area: its outline, and each keep-out zone (the later rings) greyed out.
    scene.rings.forEach((ring, k) => el("polygon", {
      class: k ? "keep-out" : "area",
      points: ring.map(([x, y]) => `${sx(x).toFixed(1)},${sy(y).toFixed(1)}`).join(" "),
      fill: k ? "#555" : "none", "fill-opacity": 0.8, stroke: "#fff", "stroke-width": 1.5 }, svg));
  } else {
    const [f0, f1, g0, g1] = scene.fence;
    el("rect", { x: sx(f0), y: sy(g1), width: (f1 - f0) * unitPx, height: (g1 - g0) * unitPx,
      fill: "none", stroke: "#fff", "stroke-dasharray": "6 4", "stroke-opacity": 0.6 }, svg);
  }
  drawAxes(svg, scene);
  // Disks under trails under markers, so that no vehicle's disk hides another's marker.
  for (const id of ["disks-layer", "trails-layer", "vehicles-layer"]) el("g", { id }, svg);
  state.groups = new Map();  // the vehicles are drawn again on the new layers at the next frame
  const north = el("text", { x: MAP_W - 18, y: 16, "text-anchor": "middle" }, svg);
  north.textContent = "N ↑";
}

function heatMap(scene) {
  const { rows, cols, values } = scene.grid;
  const canvas = document.createElement("canvas");
  canvas.width = cols; canvas.height = rows;
  const ctx = canvas.getContext("2d");
  const img = ctx.createImageData(cols, rows);
  const lut = scene.colours.map((c) => [1, 3, 5].map((i) => parseInt(c.slice(i, i + 2), 16)));
  for (let r = 0; r < rows; r++) {
    for (let c = 0; c < cols; c++) {
      const v = values[r * cols + c];
      const k = ((rows - 1 - r) * cols + c) * 4;  // grid rows run from y_min up
      if (v < 0) continue;  // outside the area: left transparent
      const rgb = lut[Math.min(lut.length - 1, Math.floor(v * (lut.length - 1)))];
      img.data.set([rgb[0], rgb[1], rgb[2], 255], k);
    }
  }
  ctx.putImageData(img, 0, 0);
  return canvas.toDataURL();
}

function niceStep(span) {
  const raw = span / 6, p = Math.pow(10, Math.floor(Math.log10(raw)));
  return [1, 2, 5, 10].map((m) => m * p).find((s) => s >= raw);
}

function drawAxes(svg, scene) {
  const [x0, x1, y0, y1] = scene.domain, m = scene.scale_m;
  const g = el("g", { class: "axis" }, svg);
  const step = niceStep(Math.max(x1 - x0, y1 - y0));
  for (let x = Math.ceil(x0 / step) * step; x <= x1 + 1e-9; x += step) {
    el("line", { x1: sx(x), x2: sx(x), y1: sy(y0), y2: sy(y0) + 5, stroke: "#888" }, g);
    const t = el("text", { x: sx(x), y: sy(y0) + 17, "text-anchor": "middle" }, g);
    t.textContent = `${+x.toFixed(3)} (${+(x * m).toFixed(1)} m)`;
  }
  for (let y = Math.ceil(y0 / step) * step; y <= y1 + 1e-9; y += step) {
    el("line", { x1: sx(x0) - 5, x2: sx(x0), y1: sy(y), y2: sy(y), stroke: "#888" }, g);
    const t = el("text", { x: sx(x0) - 7, y: sy(y) + 3, "text-anchor": "end" }, g);
    t.textContent = `${+y.toFixed(3)} (${+(y * m).toFixed(1)} m)`;
  }
  const label = el("text", { x: sx(x0), y: 14 }, g);
  label.textContent = `domain units, 1 unit = ${m} m; x east, y north`;
}

function drawVehicles(frame) {
  const layer = $("vehicles-layer");
  const seen = new Set();
  for (const v of frame.vehicles) {
    if (v.x === null || v.y === null) continue;
    seen.add(v.id);
    let g = state.groups.get(v.id);
    if (!g) {
      g = el("g", { class: "vehicle" }, layer);
      g.under = el("g", {}, $("disks-layer"));
      el("circle", { class: "margin", fill: "none", stroke: "#ff5555", "stroke-dasharray": "4 3" }, g.under);
      el("circle", { class: "disk", fill: colour(v.id), stroke: colour(v.id), "stroke-opacity": 0.8 }, g.under);
      g.trail = el("polyline", { class: "trail", fill: "none", stroke: colour(v.id), "stroke-opacity": 0.7 }, $("trails-layer"));
      el("circle", { class: "marker", r: 6, fill: colour(v.id), stroke: "#fff", "stroke-width": 1.5 }, g);
      el("text", { class: "label" }, g);
      state.groups.set(v.id, g);
    }
    const trail = state.trails.get(v.id) || [];
    const prev = trail[trail.length - 1];
    if (!prev || prev[0] !== v.x || prev[1] !== v.y) trail.push([v.x, v.y]);
    if (trail.length > TRAIL) trail.shift();
    state.trails.set(v.id, trail);
    const [cx, cy] = [sx(v.x), sy(v.y)];
    g.setAttribute("class", `vehicle ${v.health} ${v.role}`);
    g.under.setAttribute("class", v.health);
    g.dataset.id = v.id; g.dataset.x = v.x; g.dataset.y = v.y;
    const disk = g.under.querySelector(".disk");
    disk.setAttribute("cx", cx); disk.setAttribute("cy", cy);
    disk.setAttribute("r", Math.max(0, (v.r || 0) * unitPx));
    disk.setAttribute("fill-opacity", 0.08 + 0.5 * (v.P || 0));
    const margin = g.under.querySelector(".margin");
    margin.setAttribute("cx", cx); margin.setAttribute("cy", cy);
    margin.setAttribute("r", v.margin ? v.margin * unitPx : 0);
    g.trail.setAttribute("points",
      trail.map(([x, y]) => `${sx(x).toFixed(1)},${sy(y).toFixed(1)}`).join(" "));
    const marker = g.querySelector(".marker");
    marker.setAttribute("cx", cx); marker.setAttribute("cy", cy);
    const label = g.querySelector(".label");
    label.setAttribute("x", cx + 9); label.setAttribute("y", cy - 8);
    const lost = v.health === "lost" ? " ✕ lost" : v.health === "stale" ? " (stale)" : "";
    label.textContent = `${v.id} · ${fmt(v.alt_m, 1)} m${lost}`;
  }
  for (const [id, g] of state.groups) {
    if (!seen.has(id)) {
      g.remove(); g.under.remove(); g.trail.remove();
      state.groups.delete(id); state.trails.delete(id);
    }
  }
}

// -- charts ---------------------------------------------------------------------------------------
function chart(svg, points, { limit = null, limitLabel = "", lo = null, upTo = null } = {}) {
  const W = 300, H = 90, L = 38, B = 14;
  svg.setAttribute("viewBox", `0 0 ${W} ${H}`);
  svg.replaceChildren();
  const pts = points.filter((p) => p[1] !== null && (upTo === null || p[0] <= upTo));
  if (!pts.length) return;
  const t0 = points[0][0], t1 = Math.max(points[points.length - 1][0], t0 + 1);
  const ys = pts.map((p) => p[1]).concat(limit === null ? [] : [limit]);
  let y0 = lo === null ? Math.min(...ys) : lo, y1 = Math.max(...ys);
  if (y1 - y0 < 1e-9) { y0 -= 0.5; y1 += 0.5; }
  const px = (t) => L + (t - t0) / (t1 - t0) * (W - L - 4);
  const py = (y) => H - B - (y - y0) / (y1 - y0) * (H - B - 6);
  for (const y of [y0, y1]) {
    const t = el("text", { x: L - 3, y: py(y) + 3, "text-anchor": "end", fill: "#8b949e", "font-size": 9 }, svg);
    t.textContent = +y.toPrecision(4);
  }
  const tl = el("text", { x: W - 4, y: H - 2, "text-anchor": "end", fill: "#8b949e", "font-size": 9 }, svg);
  tl.textContent = `t = ${t0.toFixed(0)}–${t1.toFixed(0)} s`;
  if (limit !== null) {
    el("line", { x1: L, x2: W - 4, y1: py(limit), y2: py(limit), stroke: "#ff7b72", "stroke-dasharray": "4 3" }, svg);
    const below = py(limit) < 12;  // no room above the line: write under it
    const t = el("text", { x: L + 3, y: py(limit) + (below ? 10 : -3), fill: "#ff7b72", "font-size": 9 }, svg);
    t.textContent = limitLabel;
  }
  el("polyline", { class: "series", fill: "none", stroke: "#4cc2ff", "stroke-width": 1.5,
    points: pts.map((p) => `${px(p[0]).toFixed(1)},${py(p[1]).toFixed(1)}`).join(" ") }, svg);
}

function drawCharts(upTo = null) {
  const s = state.series, sc = state.scene;
  chart($("chart-H"), s.map((p) => [p[0], p[1]]), { limit: sc.H_max, limitLabel: "H_max", lo: 0, upTo });
  chart($("chart-closest"), s.map((p) => [p[0], p[2]]),
    { limit: sc.d_safe * sc.scale_m, limitLabel: "d_safe", lo: 0, upTo });
  chart($("chart-active"), s.map((p) => [p[0], p[4]]), { lo: 0, upTo });
}

// -- table, events, header ------------------------------------------------------------------------
const rows = new Map();  // vehicle id -> its table row, kept so that its land button stays clickable
function drawTable(frame) {
  const body = $("vehicles").tBodies[0];
  const seen = new Set();
  for (const v of frame.vehicles) {
    seen.add(v.id);
    let tr = rows.get(v.id);
    if (!tr) {
      tr = body.insertRow();
      tr.dataset.id = v.id;
      for (let k = 0; k < 12; k++) tr.insertCell();
      const cell = tr.insertCell();
      if (state.scene.kind === "live") {
        const b = document.createElement("button");
        b.textContent = "land";
        b.dataset.command = `land ${v.id}`; b.dataset.confirm = `Land vehicle ${v.id}?`;
        b.addEventListener("click", onCommand);
        cell.appendChild(b);
      }
      rows.set(v.id, tr);
    }
    tr.className = v.health;
    const cells = [v.id, v.robot ?? "–", v.state, v.mode, v.armed ? "yes" : "no", fmt(v.alt_m, 1),
      v.battery === null ? "–" : `${v.battery}%`, fmt(v.rx_hz, 0), fmt(v.loss_pct, 1),
      fmt(v.age_s, 1), v.health, v.signing || "–"];
    cells.forEach((c, k) => { if (tr.cells[k].textContent !== String(c)) tr.cells[k].textContent = c; });
    tr.cells[11].className = v.signing && v.signing !== "signed" ? "unsigned" : "";
    const b = tr.cells[12].firstChild;
    if (b) b.disabled = !state.operator;
  }
  for (const [id, tr] of rows) if (!seen.has(id)) { tr.remove(); rows.delete(id); }
}

function drawEvents(upTo = null) {
  const list = $("events");
  const shown = state.events.filter(([t]) => upTo === null || t <= upTo);
  if (list.childElementCount === shown.length) return;
  list.replaceChildren();
  for (const [t, text] of shown) {
    const li = document.createElement("li");
    li.textContent = `t=${t.toFixed(1)} ${text}`;
    list.appendChild(li);
  }
  list.scrollTop = list.scrollHeight;
}

function drawHeader(frame) {
  $("t").textContent = fmt(frame.t, 1);
  $("H").textContent = fmt(frame.H, 5);
  $("active").textContent = frame.active;
  $("phase").textContent = frame.phase + (frame.paused ? " (paused)" : "");
  $("phase").className = "badge " + (frame.phase === "aborted" ? "bad" : frame.paused ? "warn" : "ok");
  const c = $("closest-caption");
  c.textContent = frame.closest_m === null ? "closest pair (m) and d_safe"
    : `closest pair: ${frame.closest_m.toFixed(2)} m (vehicles ${frame.pair[0]} and ${frame.pair[1]}), d_safe ${(state.scene.d_safe * state.scene.scale_m).toFixed(2)} m`;
}

// -- commands -------------------------------------------------------------------------------------
function onCommand(event) {
  const b = event.currentTarget;
  if (b.dataset.confirm && !window.confirm(b.dataset.confirm)) return;
  send({ type: "command", command: b.dataset.command });
  showAnswer(`${b.dataset.command}: sent…`, false);
}
function showAnswer(text, error) {
  const a = $("answer");
  a.textContent = text;
  a.className = error ? "error" : "";
}
for (const b of document.querySelectorAll("#commands button[data-command]")) b.addEventListener("click", onCommand);
$("density-form").addEventListener("submit", (event) => {
  event.preventDefault();
  const file = $("density-file").value.trim();
  if (!file) return;
  const command = `density ${file}`;
  send({ type: "command", command });
  showAnswer(`${command}: sent…`, false);
});

// -- replay controls ------------------------------------------------------------------------------
$("play").addEventListener("click", () => {
  const playing = state.last && state.last.playing;
  send({ type: "replay", action: playing ? "pause" : "play" });
});
$("seek").addEventListener("input", (e) => send({ type: "replay", action: "seek", value: +e.target.value }));
$("speed").addEventListener("change", (e) => send({ type: "replay", action: "speed", value: +e.target.value }));

// -- the stream -----------------------------------------------------------------------------------
let ws = null;
function send(msg) { if (ws && ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify(msg)); }
window.consoleSend = send;

function onScene(scene) {
  state.scene = scene;
  state.operator = scene.operator;
  $("kind").textContent = scene.kind;
  const access = $("access");
  if (scene.kind === "replay") { access.textContent = "replay"; access.className = "badge"; }
  else if (scene.operator) { access.textContent = "operator"; access.className = "badge ok"; }
  else {
    access.textContent = scene.token_refused ? "access token refused: read-only" : "read-only";
    access.className = "badge " + (scene.token_refused ? "bad" : "warn");
  }
  for (const b of document.querySelectorAll("#commands button, #density-file")) b.disabled = !(scene.kind === "live" && scene.operator);
  $("commands").hidden = scene.kind !== "live";
  $("replay").hidden = scene.kind !== "replay";
  drawScene(scene);
}

function onHistory(h) {
  state.series = h.series;
  state.events = h.events;
  if (h.span) {
    const seek = $("seek");
    seek.min = h.span[0]; seek.max = h.span[1];
  }
  drawCharts(); drawEvents();
}

function onFrame(frame) {
  state.frames += 1;
  state.last = frame;
  const replay = state.scene.kind === "replay";
  if (!replay) {
    state.series.push([frame.t, frame.H, frame.closest_m, frame.pair, frame.active]);
  } else {
    $("seek").value = frame.t;
    $("replay-t").textContent = `t = ${frame.t.toFixed(1)} s`;
    $("play").textContent = frame.playing ? "pause" : "play";
  }
  drawHeader(frame); drawVehicles(frame); drawTable(frame);
  drawCharts(replay ? frame.t : null); drawEvents(replay ? frame.t : null);
}

function connect() {
  const url = `${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws` +
    (token ? `?token=${encodeURIComponent(token)}` : "");
  ws = new WebSocket(url);
  ws.onopen = () => { $("link").textContent = "connected"; $("link").className = "badge ok"; };
  ws.onclose = () => {
    $("link").textContent = "offline, retrying"; $("link").className = "badge bad";
    setTimeout(connect, 2000);
  };
  ws.onmessage = (event) => {
    const msg = JSON.parse(event.data);
    if (msg.type === "scene") onScene(msg);
    else if (msg.type === "history") onHistory(msg);
    else if (msg.type === "frame") onFrame(msg);
    else if (msg.type === "events") { state.events.push(...msg.events); drawEvents(); }
    else if (msg.type === "answer") {
      state.answers.push(msg);
      showAnswer(`${msg.command}: ${msg.answer}`, msg.answer.startsWith("error"));
    } else if (msg.type === "error") showAnswer(`refused: ${msg.error}`, true);
  };
}
connect();
