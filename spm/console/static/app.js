// The console page: the run's events over one websocket, drawn as they come; commands go back on it.
"use strict";
const token = new URLSearchParams(location.search).get("token") || "";
const $ = (id) => document.getElementById(id);
const view = $("view"), ctx2d = view.getContext("2d");
const state = {
  role: null, subtasks: {}, current: null, line: null, profile: null, target: null,
  iterations: [], request: null, marks: [], image: null, imageSize: [640, 480], liveSeq: 0, ended: false,
};
window.spmConsole = state;  // for the tests and the curious

let socket = null;
function connect() {
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  socket = new WebSocket(`${scheme}://${location.host}/ws?token=${encodeURIComponent(token)}`);
  socket.onopen = () => setConnection(true);
  socket.onclose = () => setConnection(false);
  socket.onerror = () => setConnection(false);
  socket.onmessage = (m) => receive(JSON.parse(m.data));
}
function setConnection(ok) {
  const el = $("connection");
  el.className = ok ? "ok" : "lost";
  el.textContent = ok ? "connected" : (state.ended ? "run ended: connection closed" : "CONNECTION LOST: this page no longer shows the run");
}
function send(action, fields = {}) {
  if (!socket || socket.readyState !== WebSocket.OPEN) { $("answer").textContent = "not connected"; return; }
  socket.send(JSON.stringify({ action, ...fields }));
}

function receive(msg) {
  if (msg.type === "hello") {
    state.role = msg.role;
    $("role").textContent = msg.role === "commander" ? "you command this run" : "read-only: another page commands the run";
    document.body.classList.toggle("readonly", msg.role !== "commander");
    operatorState(msg.operator);
  } else if (msg.type === "event") {
    onEvent(msg.event);
  } else if (msg.type === "operator_state") {
    operatorState(msg);
  } else if (msg.type === "live_frame") {
    state.liveSeq = msg.seq;
    if (!state.request) loadImage(`live.jpg?token=${encodeURIComponent(token)}&seq=${msg.seq}`);
  } else if (msg.type === "refused") {
    $("answer").textContent = `refused: ${msg.reason}`;
    if (state.request && msg.action === "mark") $("mark-problem").textContent = msg.reason;
  } else if (msg.type === "accepted") {
    $("answer").textContent = `${msg.action}: accepted`;
  }
}

function onEvent(e) {
  switch (e.type) {
    case "run_start":
      $("procedure").textContent = e.procedure_name || e.procedure;
      buildTree(e.phases); break;
    case "subtask_start": setStatus(e.subtask, "running"); state.current = e.subtask; break;
    case "hand_over": setStatus(e.subtask, e.confirm ? "waiting" : "running"); state.current = e.subtask; showCurrent(e.subtask, "hand-over"); break;
    case "subtask_end": setStatus(e.subtask, e.status, e.reason); break;
    case "state": if (e.subtask && e.state) showCurrent(e.subtask, e.state); break;
    case "perception_setup": if (e.line) state.line = [e.line.start_px, e.line.end_px]; draw(); break;
    case "operator_mark": if (e.kind === "line") state.line = e.pixels; else state.grasp = e.pixels[0]; draw(); break;
    case "line_tracked": state.line = e.pixels; draw(); break;
    case "perception":
      state.profile = e.profile_px; state.target = e.target ? e.target.px : null; draw(); break;
    case "iteration": addIteration(e); break;
    case "fault": addFault(`${e.subtask || e.arm || "run"}: ${e.reason}`); break;
    case "motion_interrupted":
      addFault(`${e.arm} held during ${e.step}` + (e.to_target_mm !== undefined ? `, ${e.to_target_mm.toFixed(1)} mm short of its target` : "") + `: ${e.reason}`); break;
    case "line_lost": addFault(`${e.subtask}: ${e.reason}: mark the line again`); break;
    case "safe_stop": if (!e.already_safe) addFault(`safe stop ${e.arm}: ${e.reason}`, true); break;
    case "paused": $("paused-note").textContent = "PAUSED: every arm holds"; break;
    case "resumed": $("paused-note").textContent = ""; break;
    case "run_end":
      state.ended = true;
      $("run-status").textContent = `run ${e.status}` + (e.reason ? `: ${e.reason}` : "");
      $("run-status").dataset.status = e.status; break;
  }
}

function buildTree(phases) {
  const tree = $("tree"); tree.textContent = "";
  for (const ph of phases) {
    const li = document.createElement("li"); li.textContent = ph.name || ph.id;
    const ol = document.createElement("ol");
    for (const s of ph.subtasks) {
      const sli = document.createElement("li");
      sli.id = `st-${s.id}`; sli.dataset.status = "pending";
      sli.innerHTML = `<span class="name"></span> <span class="status">pending</span>`;
      sli.querySelector(".name").textContent = `${s.name || s.id} (${s.type}${s.arm ? " on " + s.arm : ""})`;
      ol.appendChild(sli); state.subtasks[s.id] = sli;
    }
    li.appendChild(ol); tree.appendChild(li);
  }
}
function setStatus(id, status, reason) {
  const li = state.subtasks[id]; if (!li) return;
  li.dataset.status = status; li.className = `st-${status}`;
  li.querySelector(".status").textContent = status + (reason && status !== "succeeded" ? `: ${reason}` : "");
}
function showCurrent(id, st) { $("current").textContent = `${id}: ${st}`; $("current").dataset.state = st; }
function addFault(text, safe = false) {
  const li = document.createElement("li"); li.textContent = text; if (safe) li.className = "safe"; $("faults").appendChild(li);
}
function addIteration(e) {
  state.iterations.push(e);
  const tr = document.createElement("tr");
  const px = e.target && e.target.px ? e.target.px.map((v) => v.toFixed(0)).join(", ") : "—";
  tr.innerHTML = `<td>${e.iteration + 1}</td><td>${px}</td><td>${(100 * (e.exposure_fraction || 0)).toFixed(0)} %</td>`;
  $("iterations").querySelector("tbody").appendChild(tr);
  plot();
}
function plot() {
  const c = $("plot"), g = c.getContext("2d"); g.clearRect(0, 0, c.width, c.height);
  g.strokeStyle = "#999"; g.strokeRect(0, 0, c.width, c.height);
  const n = state.iterations.length; if (!n) return;
  g.strokeStyle = "#1565c0"; g.lineWidth = 2; g.beginPath();
  state.iterations.forEach((e, i) => {
    const x = n === 1 ? c.width / 2 : (i / (n - 1)) * (c.width - 10) + 5, y = c.height - 5 - (e.exposure_fraction || 0) * (c.height - 10);
    i ? g.lineTo(x, y) : g.moveTo(x, y);
  });
  g.stroke();
}

function operatorState(op) {
  if (!op) return;
  $("paused-note").textContent = op.paused ? "PAUSED: every arm holds" : (op.stopping ? `STOPPING: ${op.stopping}` : "");
  const ho = op.hand_over;
  $("hand-over").hidden = !ho;
  if (ho) { $("hand-over-name").textContent = ho.name; $("hand-over").dataset.subtask = ho.subtask; }
  const req = (op.requests || [])[0] || null;
  if (req && (!state.request || state.request.id !== req.id)) {
    state.request = req; state.marks = []; state.imageSize = req.image_size_px;
    $("mark-what").textContent = req.kind === "line"
      ? `${req.subtask}: mark the dissection line — click its start, then its end, then confirm`
      : `${req.subtask}: mark the grasp point — click it, then confirm`;
    $("mark-problem").textContent = req.problem || "";
    loadImage(`record/${req.frame}?token=${encodeURIComponent(token)}`);
  } else if (!req && state.request) {
    state.request = null; state.marks = [];
  }
  $("mark").hidden = !state.request;
  $("mark").dataset.request = state.request ? state.request.id : "";
  updateMarkButton();
}
function needed() { return state.request && state.request.kind === "line" ? 2 : 1; }
function updateMarkButton() { $("mark-confirm").disabled = !state.request || state.marks.length !== needed(); }

function loadImage(src) {
  const img = new Image();
  img.onload = () => { state.image = img; view.dataset.loaded = src; draw(); };
  img.src = src;
}
function draw() {
  ctx2d.clearRect(0, 0, view.width, view.height);
  if (state.image) ctx2d.drawImage(state.image, 0, 0, view.width, view.height);
  const polyline = (pts, colour, width) => {
    if (!pts || pts.length < 2) return;
    ctx2d.strokeStyle = colour; ctx2d.lineWidth = width; ctx2d.beginPath();
    pts.forEach((p, i) => (i ? ctx2d.lineTo(p[0], p[1]) : ctx2d.moveTo(p[0], p[1])));
    ctx2d.stroke();
  };
  const dot = (p, colour, r = 5) => { ctx2d.fillStyle = colour; ctx2d.beginPath(); ctx2d.arc(p[0], p[1], r, 0, 2 * Math.PI); ctx2d.fill(); };
  if (state.request) {
    state.marks.forEach((p) => dot(p, "#00e5ff", 6));
    if (state.request.kind === "line") polyline(state.marks, "#00e5ff", 2);
    return;
  }
  polyline(state.line, "#00c853", 2);
  polyline(state.profile && state.profile.filter((p) => p && isFinite(p[0])), "#ffab00", 1);
  if (state.target) dot(state.target, "#d50000", 6);
  if (state.grasp) dot(state.grasp, "#aa00ff", 6);
}

view.addEventListener("click", (ev) => {
  if (!state.request) return;
  const r = view.getBoundingClientRect();
  const p = [((ev.clientX - r.left) * view.width) / r.width, ((ev.clientY - r.top) * view.height) / r.height];
  if (state.marks.length >= needed()) state.marks = [];
  state.marks.push(p.map((v) => Math.round(v)));
  updateMarkButton(); draw();
});
$("mark-clear").onclick = () => { state.marks = []; updateMarkButton(); draw(); };
$("mark-confirm").onclick = () => state.request && send("mark", { request: state.request.id, points: state.marks });
$("pause").onclick = () => send("pause");
$("resume").onclick = () => send("resume");
$("stop").onclick = () => send("stop");
$("hand-over-confirm").onclick = () => send("confirm_hand_over", { subtask: $("hand-over").dataset.subtask });
$("hand-over-decline").onclick = () => send("decline_hand_over", { subtask: $("hand-over").dataset.subtask });
connect();
