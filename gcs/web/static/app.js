// fleet-gcs web station: one WebSocket to the station (gcs web), a canvas map in the world frame,
// the fleet table, the formation-error plot, the operator's buttons. No library, no network but
// this page's own server. window.station is the page's state (read by the browser tests).
"use strict";

// The operator commands the page sends (protocols/command.py; gcs run validates them).
const COMMANDS = {
  pause: () => ({cmd: "pause"}),
  resume: () => ({cmd: "resume"}),
  abort: () => ({cmd: "abort"}),
  hold: (rover) => ({cmd: "hold", rover}),
  release: (rover) => ({cmd: "release", rover}),
  readmit: (rover) => ({cmd: "readmit", rover}),
  speed: (v_d) => ({cmd: "speed", v_d}),          // the formation speed, world units/s
  slots: (slots) => ({cmd: "slots", slots}),   // {follower name: [dx, dy]} (x ahead, y left; world units)
};
const TRAIL = 120, PLOT_S = 120, MAX_LINES = 10;
const COLORS = ["#3a66d6", "#d2691e", "#2e8b57", "#8a2be2", "#c71585", "#008b8b", "#b8860b", "#4682b4", "#800000", "#556b2f"];

const S = window.station = {
  fleet: null, readOnly: false, role: "", names: [], sysids: [], rows: [], x: [], y: [], th: [], v: [], poseAge: [],
  ferr: null, formation: null, path: null, alarms: [], mission: null, map: null, trails: [], ferrHist: [],
  restarts: 0, statusAge: null, frameAt: 0, connected: false, frames: 0, replies: [], wsOpens: 0, bytes: 0,
  handleMs: 0, drawMs: 0, draws: 0,
  // for tests and the curious: rover positions and the mine cells the page holds
  poses() { return this.names.map((n, i) => ({name: n, x: this.x[i], y: this.y[i], th: this.th[i]})); },
  mineCells() { return this.map ? this.map.counts.mine : 0; },
};
const $ = (id) => document.getElementById(id);
let ws = null, nextId = 1, backoffMs = 250, dirty = true;
const pending = new Map();

// ------------------------------------------------------------------ connection

function connect() {
  ws = new WebSocket((location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws");
  ws.onopen = () => { S.connected = true; S.wsOpens += 1; backoffMs = 250; banner(); };
  ws.onmessage = (ev) => {
    S.bytes += ev.data.length;
    const t0 = performance.now(), m = JSON.parse(ev.data);
    m.t === "reply" ? onReply(m) : onFrame(m);
    S.handleMs += performance.now() - t0;
  };
  ws.onclose = () => {
    S.connected = false; ws = null; banner();
    setTimeout(connect, backoffMs); backoffMs = Math.min(backoffMs * 2, 4000);
  };
}

function banner() {
  const el = $("conn");
  if (!S.connected) { el.className = "conn down"; el.textContent = "web station unreachable: reconnecting…"; return; }
  const age = S.statusAge == null ? null : S.statusAge + (performance.now() - S.frameAt) / 1000;
  if (age == null) { el.className = "conn stale"; el.textContent = "no fleet status yet (is gcs run running?)"; }
  else if (age > 3) { el.className = "conn stale"; el.textContent = `no fleet status for ${age.toFixed(0)} s (gcs run stopped?)`; }
  else {
    el.className = "conn live";
    el.textContent = "live" + (S.restarts ? ` (gcs run restarted ${S.restarts}×, last at ${S.restartedAt})` : "");
  }
}
setInterval(banner, 500);

// ------------------------------------------------------------------ frames

function onFrame(m) {
  S.frames += 1;
  if (m.t === "full") {
    S.fleet = m.fleet; S.readOnly = m.read_only; S.role = m.role; $("fleet-name").textContent = m.fleet;
    if (m.restart || (m.restarts || 0) > S.restarts) { S.restartedAt = new Date().toLocaleTimeString(); }
    if (m.names) setRovers(m.names, m.sysids);
    if (m.rows) S.rows = m.rows;
    setReadOnly();
  }
  if (m.names && m.t !== "full") setRovers(m.names, m.sysids);
  if (m.restarts != null) { if (m.restarts > S.restarts && !S.restartedAt) S.restartedAt = new Date().toLocaleTimeString(); S.restarts = m.restarts; }
  if (m.age !== undefined) { S.statusAge = m.age; S.frameAt = performance.now(); }
  if (m.rows && m.t !== "full") for (const [i, row] of Object.entries(m.rows)) S.rows[+i] = row;
  if (m.x) {
    Object.assign(S, {x: m.x, y: m.y, th: m.th, v: m.v, poseAge: m.page, ferr: m.ferr});
    pushTrails(); pushFerr(m.time_s, m.ferr);
  }
  for (const k of ["formation", "path", "alarms", "mission"]) if (m[k] !== undefined) S[k] = m[k];
  if (m.map !== undefined) setMap(m.map);
  if (m.cells) applyCells(m.cells[0], m.cells[1]);
  if (m.t === "full" || m.rows || m.x) renderTable();
  if (m.t === "full" || m.alarms) renderAlarms();
  if (m.t === "full" || m.formation) renderSlotEditor();
  renderMission(); banner();
  dirty = true;
}

function setRovers(names, sysids) {
  const same = names.length === S.names.length && names.every((n, i) => n === S.names[i]);
  S.names = names; S.sysids = sysids;
  if (!same) { S.trails = names.map(() => []); S.ferrHist = []; buildTable(); }
}

function pushTrails() {
  for (let i = 0; i < S.names.length; i++) {
    if (S.x[i] == null) continue;
    const t = S.trails[i] || (S.trails[i] = []), last = t[t.length - 1];
    if (!last || last[0] !== S.x[i] || last[1] !== S.y[i]) { t.push([S.x[i], S.y[i]]); if (t.length > TRAIL) t.shift(); }
  }
}

function pushFerr(t, e) {
  if (t == null || !e) return;
  const h = S.ferrHist;
  if (h.length && t < h[h.length - 1].t) h.length = 0;  // gcs run restarted: its clock started over
  const lead = S.formation ? S.formation.leader : 0, fe = e.filter((v, i) => i !== lead && v != null).sort((a, b) => a - b);
  const q = (x) => (fe.length ? fe[Math.min(fe.length - 1, Math.floor(x * (fe.length - 1)))] : null);
  h.push({t, e: e.length - 1 <= MAX_LINES ? e : null, q: [q(1), q(0.9), q(0.5)]});  // a big fleet: quantiles only
  while (h.length && h[0].t < t - PLOT_S) h.shift();
}

// ------------------------------------------------------------------ the map layers

function setMap(m) {
  if (!m) { S.map = null; return; }
  const cells = new Uint8Array(m.rows * m.cols);
  let at = 0;
  for (let k = 0; k < m.rle.length; k += 2) { cells.fill(m.rle[k], at, at + m.rle[k + 1]); at += m.rle[k + 1]; }
  const img = new ImageData(m.cols, m.rows), canvas = document.createElement("canvas");
  canvas.width = m.cols; canvas.height = m.rows;
  S.map = {rows: m.rows, cols: m.cols, cell: m.cell, x0: m.x0, y0: m.y0, seq: m.seq, cells, img, canvas, counts: {rock: 0, mine: 0, swept: 0}};
  for (let i = 0; i < cells.length; i++) paint(i, cells[i]);
  countLayers();
}

function applyCells(idx, val) {
  if (!S.map) return;
  for (let k = 0; k < idx.length; k++) { S.map.cells[idx[k]] = val[k]; paint(idx[k], val[k]); }
  countLayers();
}

function countLayers() {
  const c = {rock: 0, mine: 0, swept: 0}, cells = S.map.cells;
  for (let i = 0; i < cells.length; i++) { const v = cells[i]; if (v) { c.rock += v & 1; c.mine += (v >> 1) & 1; c.swept += (v >> 2) & 1; } }
  S.map.counts = c;
  S.map.dirtyImage = true;
}

function paint(i, v) {
  const m = S.map, row = Math.floor(i / m.cols), col = i % m.cols;
  const p = ((m.rows - 1 - row) * m.cols + col) * 4, d = m.img.data;  // row 0 is the southern edge
  const rgb = v & 2 ? [224, 32, 27] : v & 1 ? [107, 91, 75] : v & 4 ? [205, 233, 200] : null;
  if (rgb) { d[p] = rgb[0]; d[p + 1] = rgb[1]; d[p + 2] = rgb[2]; d[p + 3] = 255; } else d[p + 3] = 0;
}

// ------------------------------------------------------------------ drawing

const view = {auto: true, cx: 0, cy: 0, scale: 1};

function bounds() {
  let x0 = Infinity, y0 = Infinity, x1 = -Infinity, y1 = -Infinity;
  const add = (x, y) => { if (x == null) return; x0 = Math.min(x0, x); y0 = Math.min(y0, y); x1 = Math.max(x1, x); y1 = Math.max(y1, y); };
  if (S.map) { add(S.map.x0, S.map.y0); add(S.map.x0 + S.map.cols * S.map.cell, S.map.y0 + S.map.rows * S.map.cell); }
  for (let i = 0; i < S.x.length; i++) add(S.x[i], S.y[i]);
  return x0 === Infinity ? [-10, -10, 10, 10] : [x0, y0, x1, y1];
}

function fit(c) {
  const [x0, y0, x1, y1] = bounds(), pad = 0.06;
  const w = Math.max(x1 - x0, 1), h = Math.max(y1 - y0, 1);
  view.cx = (x0 + x1) / 2; view.cy = (y0 + y1) / 2;
  view.scale = Math.min(c.width / (w * (1 + 2 * pad)), c.height / (h * (1 + 2 * pad)));
}

function draw() {
  requestAnimationFrame(draw);
  if (!dirty) return;
  dirty = false;
  const t0 = performance.now(), c = $("map"), g = c.getContext("2d");
  if (view.auto) fit(c);
  const X = (x) => (x - view.cx) * view.scale + c.width / 2, Y = (y) => c.height / 2 - (y - view.cy) * view.scale;
  g.clearRect(0, 0, c.width, c.height);
  drawMap(g, X, Y);
  drawPath(g, X, Y);
  drawTrails(g, X, Y);
  drawSlots(g, X, Y);
  drawRovers(g, X, Y);
  $("scale").textContent = `  1 unit = ${view.scale.toFixed(2)} px`;
  drawPlot();
  S.drawMs += performance.now() - t0; S.draws += 1;
}

function drawMap(g, X, Y) {
  const m = S.map;
  if (!m) return;
  if (m.dirtyImage) { m.canvas.getContext("2d").putImageData(m.img, 0, 0); m.dirtyImage = false; }
  const left = X(m.x0), top = Y(m.y0 + m.rows * m.cell), w = m.cols * m.cell * view.scale, h = m.rows * m.cell * view.scale;
  g.imageSmoothingEnabled = false;
  g.drawImage(m.canvas, left, top, w, h);
  g.strokeStyle = "#1d2330"; g.lineWidth = 1.5; g.strokeRect(left, top, w, h);  // the area border
}

function drawPath(g, X, Y) {
  if (!S.path) return;
  const [px, py] = S.path;
  g.strokeStyle = "#3a66d6"; g.lineWidth = 1.5; g.setLineDash([6, 4]);
  g.beginPath(); px.forEach((x, k) => (k ? g.lineTo(X(x), Y(py[k])) : g.moveTo(X(x), Y(py[k])))); g.stroke();
  g.setLineDash([]);
}

function drawTrails(g, X, Y) {
  g.lineWidth = 1;
  const keep = S.names.length > 200 ? 20 : TRAIL;  // a big fleet: short trails
  for (let c = 0; c < COLORS.length; c++) {  // one path per colour: a few strokes, not one per rover
    g.strokeStyle = COLORS[c] + "88"; g.beginPath();
    for (let i = c; i < S.trails.length; i += COLORS.length) {
      const t = S.trails[i];
      for (let k = Math.max(0, t.length - keep); k < t.length; k++) {
        const x = X(t[k][0]), y = Y(t[k][1]);
        k === Math.max(0, t.length - keep) ? g.moveTo(x, y) : g.lineTo(x, y);
      }
    }
    g.stroke();
  }
}

function slotXY() {
  const f = S.formation, out = [];
  if (!f || !f.order) return out;
  const L = f.leader, lx = S.x[L], ly = S.y[L], th = (S.th[L] || 0) * Math.PI / 180;
  if (lx == null) return out;
  const c = Math.cos(th), s = Math.sin(th);
  for (let k = 1; k < f.order.length; k++) {
    const dx = f.offsets[0][k], dy = f.offsets[1][k];
    out.push({rover: f.order[k], x: lx + c * dx - s * dy, y: ly + s * dx + c * dy});
  }
  return out;
}

function drawSlots(g, X, Y) {
  g.strokeStyle = "#8a2be2"; g.lineWidth = 1.5;
  for (const s of slotXY()) {
    g.beginPath(); g.arc(X(s.x), Y(s.y), 5, 0, 2 * Math.PI); g.stroke();
    if (S.x[s.rover] != null && S.names.length <= 200) {  // a big fleet: the circles only
      g.setLineDash([2, 3]); g.beginPath(); g.moveTo(X(s.x), Y(s.y)); g.lineTo(X(S.x[s.rover]), Y(S.y[s.rover])); g.stroke(); g.setLineDash([]);
    }
  }
}

function drawRovers(g, X, Y) {
  if (S.names.length > 200) return drawManyRovers(g, X, Y);
  const labels = S.names.length <= 30, lead = S.formation ? S.formation.leader : 0;
  g.font = "11px system-ui";
  for (let i = 0; i < S.names.length; i++) {
    if (S.x[i] == null) continue;
    const x = X(S.x[i]), y = Y(S.y[i]), th = -(S.th[i] || 0) * Math.PI / 180, r = S.names.length > 200 ? 4 : 9;
    const phase = (S.rows[i] || [])[0] || "";
    g.fillStyle = phase.startsWith("ACTIVE") ? COLORS[i % COLORS.length] : phase.startsWith("HELD") ? "#e69500" : "#888";
    g.beginPath();
    g.moveTo(x + r * Math.cos(th), y + r * Math.sin(th));
    g.lineTo(x + r * Math.cos(th + 2.5), y + r * Math.sin(th + 2.5));
    g.lineTo(x + r * Math.cos(th - 2.5), y + r * Math.sin(th - 2.5));
    g.closePath(); g.fill();
    if (i === lead) { g.strokeStyle = "#1d2330"; g.lineWidth = 1.5; g.stroke(); }
    if (labels) { g.fillStyle = "#1d2330"; g.fillText(S.names[i], x + r + 2, y - r); }
  }
}

function drawManyRovers(g, X, Y) {  // a big fleet: small triangles, one path per fill colour
  const groups = new Map();
  for (let i = 0; i < S.names.length; i++) {
    if (S.x[i] == null) continue;
    const phase = (S.rows[i] || [])[0] || "";
    const col = phase.startsWith("ACTIVE") ? COLORS[i % COLORS.length] : phase.startsWith("HELD") ? "#e69500" : "#888";
    (groups.get(col) || groups.set(col, []).get(col)).push(i);
  }
  for (const [col, idx] of groups) {
    g.fillStyle = col; g.beginPath();
    for (const i of idx) {
      const x = X(S.x[i]), y = Y(S.y[i]), th = -(S.th[i] || 0) * Math.PI / 180, r = 4;
      g.moveTo(x + r * Math.cos(th), y + r * Math.sin(th));
      g.lineTo(x + r * Math.cos(th + 2.5), y + r * Math.sin(th + 2.5));
      g.lineTo(x + r * Math.cos(th - 2.5), y + r * Math.sin(th - 2.5));
      g.closePath();
    }
    g.fill();
  }
}

function drawPlot() {
  const c = $("plot"), g = c.getContext("2d"), h = S.ferrHist;
  g.clearRect(0, 0, c.width, c.height);
  if (!h.length) return;
  const t1 = h[h.length - 1].t, t0 = Math.max(t1 - PLOT_S, h[0].t), span = Math.max(t1 - t0, 1), followers = [];
  (h[h.length - 1].e || []).forEach((v, i) => { if (S.formation && i !== S.formation.leader) followers.push(i); });
  const big = !h[h.length - 1].e;
  const series = !big
    ? followers.map((i) => ({name: S.names[i], color: COLORS[i % COLORS.length], f: (e) => e[i]}))
    : [{name: "max", color: "#a32020", f: (e, p) => p.q[0]}, {name: "p90", color: "#d2691e", f: (e, p) => p.q[1]},
       {name: "median", color: "#3a66d6", f: (e, p) => p.q[2]}];
  let ymax = 1;
  for (const p of h) for (const s of series) { const v = p.e || big ? s.f(p.e || [], p) : null; if (v != null && v > ymax) ymax = v; }
  const X = (t) => 34 + (t - t0) / span * (c.width - 44), Y = (v) => c.height - 16 - v / ymax * (c.height - 26);
  g.strokeStyle = "#c8ccd4"; g.fillStyle = "#444"; g.font = "10px system-ui"; g.lineWidth = 1;
  g.beginPath(); g.moveTo(34, 8); g.lineTo(34, c.height - 16); g.lineTo(c.width - 10, c.height - 16); g.stroke();
  g.fillText(ymax.toFixed(1), 2, 14); g.fillText("0", 22, c.height - 16); g.fillText(`last ${span.toFixed(0)} s (fleet clock)`, c.width - 130, c.height - 3);
  series.forEach((s, k) => {
    g.strokeStyle = s.color; g.lineWidth = 1.5; g.beginPath();
    let pen = false;
    for (const p of h) { const v = p.e || big ? s.f(p.e || [], p) : null; if (v == null) { pen = false; continue; } pen ? g.lineTo(X(p.t), Y(v)) : g.moveTo(X(p.t), Y(v)); pen = true; }
    g.stroke(); g.fillStyle = s.color; g.fillText(s.name, 44 + k * 70, 12);
  });
}

// ------------------------------------------------------------------ table, alarms, editor

function buildTable() {
  const body = $("fleet").tBodies[0];
  body.textContent = "";
  S.names.forEach((name, i) => {
    const tr = body.insertRow();
    tr.dataset.slot = i;
    for (let k = 0; k < 10; k++) tr.insertCell();
    tr.cells[0].textContent = name; tr.cells[1].textContent = S.sysids[i]; tr.cells[9].className = "alarms"; tr.cells[2].className = "phase";
    const td = tr.insertCell();
    for (const what of ["hold", "release"]) {
      const b = document.createElement("button");
      b.textContent = what === "hold" ? "Hold" : "Release"; b.className = "rover-" + what; b.dataset.rover = S.sysids[i];
      b.onclick = () => send(COMMANDS[what](S.sysids[i]));
      td.appendChild(b);
    }
  });
  setReadOnly();
}

const cell = (v) => (v == null ? "-" : typeof v === "boolean" ? (v ? "yes" : "no") : typeof v === "number" ? (Number.isInteger(v) ? String(v) : v.toFixed(1)) : String(v));

function renderTable() {
  const body = $("fleet").tBodies[0];
  for (let i = 0; i < S.names.length; i++) {
    const tr = body.rows[i];
    if (!tr) continue;
    const [phase, link, mode, armed, drops, alarm] = S.rows[i] || [];
    const vals = [phase, link, mode, armed, S.v[i], (S.poseAge || [])[i], drops, alarm || ""];
    const seen = tr.texts || (tr.texts = []);  // what the cells show: no DOM reads
    vals.forEach((v, k) => { const t = cell(v); if (seen[k] !== t) { seen[k] = t; tr.cells[k + 2].textContent = t; } });
    if (tr.alarmed !== Boolean(alarm)) { tr.alarmed = Boolean(alarm); tr.classList.toggle("alarm", tr.alarmed); }
  }
}

function renderAlarms() {
  const el = $("alarms"), txt = (S.alarms || []).map((a) => `ALARM ${a.rover}: ${a.cause} (since ${a.since_wall || a.since_s})`);
  if (el.dataset.txt === txt.join("|")) return;
  el.dataset.txt = txt.join("|"); el.textContent = "";
  for (const t of txt) { const d = document.createElement("div"); d.textContent = t; el.appendChild(d); }
}

function renderMission() {
  const m = S.mission;
  $("mission").textContent = !m ? "" : m.t_s == null ? "mission not started"
    : `mission ${m.t_s.toFixed(1)}` + (m.duration_s ? ` / ${m.duration_s.toFixed(0)} s` : " s");
}

function renderSlotEditor() {
  const f = S.formation, body = $("slots").tBodies[0];
  const key = f ? JSON.stringify([f.order, f.offsets]) : "";
  if (body.dataset.key === key || document.activeElement?.closest?.("#slots")) return;
  body.dataset.key = key; body.textContent = "";
  if (!f) return;
  for (let k = 1; k < f.order.length && k <= 50; k++) {
    const tr = body.insertRow();
    tr.insertCell().textContent = S.names[f.order[k]];
    for (const axis of [0, 1]) {
      const inp = document.createElement("input");
      inp.type = "number"; inp.step = "0.5"; inp.value = f.offsets[axis][k]; inp.dataset.axis = axis;
      tr.insertCell().appendChild(inp);
    }
  }
}

function setReadOnly() {
  document.querySelectorAll("button").forEach((b) => { if (!b.closest("#confirm")) b.disabled = S.readOnly; });
  $("readonly").hidden = !S.readOnly;
  $("readonly").textContent = `read-only station (role ${S.role})`;
}

// ------------------------------------------------------------------ commands

function send(req) {
  const id = nextId++;
  if (!ws || ws.readyState !== WebSocket.OPEN) { onReply({id, req, ok: false, reason: "not connected to the web station"}); return; }
  pending.set(id, req);
  ws.send(JSON.stringify({t: "cmd", id, req}));
}

function onReply(m) {
  const req = m.req || pending.get(m.id) || {};
  pending.delete(m.id);
  S.replies.push({req, ok: m.ok, reason: m.reason});
  const li = document.createElement("li");
  li.className = m.ok ? "ok" : "refused";
  li.textContent = `${new Date().toLocaleTimeString()} ${req.cmd}${req.rover != null ? " " + req.rover : ""}: ${m.ok ? "accepted" : "refused"}: ${m.reason}`;
  $("replies").prepend(li);
}

$("pause").onclick = () => send(COMMANDS.pause());
$("resume").onclick = () => send(COMMANDS.resume());
$("abort").onclick = () => { $("confirm").hidden = false; };
$("abort-no").onclick = () => { $("confirm").hidden = true; };
$("abort-yes").onclick = () => { $("confirm").hidden = true; send(COMMANDS.abort()); };
$("set-speed").onclick = () => send(COMMANDS.speed(parseFloat($("speed").value)));
$("set-slots").onclick = () => {
  const slots = {};
  for (const tr of $("slots").tBodies[0].rows) {
    const inp = tr.querySelectorAll("input");
    slots[tr.cells[0].textContent] = [parseFloat(inp[0].value), parseFloat(inp[1].value)];
  }
  send(COMMANDS.slots(slots));
};

// pan and zoom (double-click: fit again)
const mapEl = $("map");
mapEl.addEventListener("wheel", (e) => { e.preventDefault(); view.auto = false; view.scale *= e.deltaY < 0 ? 1.2 : 1 / 1.2; dirty = true; });
let drag = null;
mapEl.addEventListener("mousedown", (e) => { drag = [e.clientX, e.clientY]; });
window.addEventListener("mouseup", () => { drag = null; });
window.addEventListener("mousemove", (e) => {
  if (!drag) return;
  view.auto = false; view.cx -= (e.clientX - drag[0]) / view.scale; view.cy += (e.clientY - drag[1]) / view.scale;
  drag = [e.clientX, e.clientY]; dirty = true;
});
mapEl.addEventListener("dblclick", () => { view.auto = true; dirty = true; });

connect();
requestAnimationFrame(draw);
