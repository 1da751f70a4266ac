// The studio page: the board head-on (drawing area = whole board, aspect kept, centred: left
// u = -W/2, top v = +H/2), the field's image under the ink, ghosts of the takes, the take or
// run in progress, the field's own path dashed, the pen and the goal. Pointer events go to the
// server in board metres; the server decides what they mean in the current mode.
"use strict";
const token = new URLSearchParams(location.search).get("token") || "";
const canvas = document.getElementById("board");
const ctx = canvas.getContext("2d");
const $ = id => document.getElementById(id);
const RUN_ID_BASE = 1000000;       // live views of executions carry episode ids from here
const GOAL_GRAB_PX = 16;           // a pointer down this close to the goal star drags the goal
let board = null, mode = "record", pen = null, episode = null;
let takeInk = [], runInk = [], runEpisode = null, takes = [], rollout = null;
let field = null, fieldImg = null, goal = null, goalDrag = null, running = false;
// what a test or benchmark reads: executions started (run ids, in order) and how each ended
window.studioStats = { states: 0, learnClickMs: null, fieldShownMs: null, runs: [], started: [], ended: {} };

function area() {
  const s = Math.min(canvas.width / board[0], canvas.height / board[1]);
  return { s, x0: (canvas.width - s * board[0]) / 2, y0: (canvas.height - s * board[1]) / 2 };
}
function toBoard(px, py) {
  const a = area();
  const u = (px - a.x0) / a.s - board[0] / 2, v = board[1] / 2 - (py - a.y0) / a.s;
  return Math.abs(u) <= board[0] / 2 && Math.abs(v) <= board[1] / 2 ? [u, v] : null;
}
function toCanvas(p) {
  const a = area();
  return [a.x0 + (p[0] + board[0] / 2) * a.s, a.y0 + (board[1] / 2 - p[1]) * a.s];
}
function polyline(points, style, width, dash) {
  if (!points || points.length < 2) return;
  ctx.strokeStyle = style; ctx.lineWidth = width; ctx.lineJoin = ctx.lineCap = "round";
  ctx.setLineDash(dash || []);
  ctx.beginPath();
  points.forEach((p, i) => { const [x, y] = toCanvas(p); i ? ctx.lineTo(x, y) : ctx.moveTo(x, y); });
  ctx.stroke();
  ctx.setLineDash([]);
}
function star(p, r) {
  const [x, y] = toCanvas(p);
  ctx.beginPath();
  for (let k = 0; k < 10; k++) {
    const a = -Math.PI / 2 + k * Math.PI / 5, rr = k % 2 ? r * 0.45 : r;
    ctx.lineTo(x + rr * Math.cos(a), y + rr * Math.sin(a));
  }
  ctx.closePath(); ctx.fillStyle = "#e0a000"; ctx.fill(); ctx.strokeStyle = "#222"; ctx.lineWidth = 1.5; ctx.stroke();
}

let drawPending = false;
function draw() {                                                     // at most once per display frame
  if (drawPending) return;
  drawPending = true;
  requestAnimationFrame(() => { drawPending = false; drawNow(); });
}
function drawNow() {
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  if (!board) return;
  const a = area();
  ctx.save();
  ctx.beginPath(); ctx.rect(a.x0, a.y0, a.s * board[0], a.s * board[1]); ctx.clip();
  ctx.fillStyle = "#f7f7f2"; ctx.fillRect(a.x0, a.y0, a.s * board[0], a.s * board[1]);
  ctx.strokeStyle = "#e4e4ea"; ctx.lineWidth = 1;
  for (let g = -0.25; g <= 0.2501; g += 0.05) {                       // 5 cm grid
    const [gx] = toCanvas([g, 0]), [, gy] = toCanvas([0, g]);
    ctx.beginPath(); ctx.moveTo(gx, a.y0); ctx.lineTo(gx, a.y0 + a.s * board[1]); ctx.stroke();
    ctx.beginPath(); ctx.moveTo(a.x0, gy); ctx.lineTo(a.x0 + a.s * board[0], gy); ctx.stroke();
  }
  if (field && fieldImg && fieldImg.complete && goal) {                 // the field, shifted with its goal
    const du = goal[0] - field.drawn_goal[0], dv = goal[1] - field.drawn_goal[1];
    const [x0, y0] = toCanvas([field.extent[0] + du, field.extent[3] + dv]);
    const [x1, y1] = toCanvas([field.extent[1] + du, field.extent[2] + dv]);
    ctx.drawImage(fieldImg, x0, y0, x1 - x0, y1 - y0);
  }
  takes.forEach(t => polyline(t.points, "rgba(40, 60, 120, 0.28)", 4));   // ghosts of the takes
  polyline(takeInk, "#1a33d9", 3);
  if (mode === "execute" || running) {
    polyline(rollout && rollout.points, "#2a8f4a", 2.5, [9, 7]);
    polyline(runInk, "#b3261e", 3);
  }
  ctx.restore();
  if (goal) star(goal, goalDrag ? 13 : 10);
  if (pen) {
    const [x, y] = toCanvas(pen);
    ctx.fillStyle = "#222"; ctx.beginPath(); ctx.arc(x, y, 5, 0, 2 * Math.PI); ctx.fill();
  }
}

function setStatus(text, kind) { const s = $("status"); s.textContent = s.title = text; s.className = kind || ""; }
function setMode(name) {
  mode = name;
  $("mode-record").classList.toggle("active", name === "record");
  $("mode-execute").classList.toggle("active", name === "execute");
  draw();
}
function showTakes(list) {
  takes = list;
  const ol = $("takes");
  ol.replaceChildren(...list.map(t => {
    const li = document.createElement("li");
    li.textContent = t.problem ? `${t.file}: ${t.problem}` :
      `${t.file}  ${t.duration_s.toFixed(1)} s  ${(1e3 * t.path_length_m).toFixed(0)} mm${t.partial ? " (partial)" : ""}`;
    {
      const b = document.createElement("button");
      b.textContent = "delete"; b.className = "delete"; b.dataset.index = t.index;
      b.addEventListener("click", () => send({ type: "delete", index: t.index }));
      li.append(b);
    }
    return li;
  }));
  draw();
}
function addRun(msg) {
  window.studioStats.runs.push(msg);
  const li = document.createElement("li");
  li.dataset.folder = msg.folder;
  li.textContent = `${msg.name}: ${msg.converged ? "converged" : "did not converge"} ` +
    `(${msg.final_error_mm.toFixed(2)} mm)`;
  const b = document.createElement("button");
  b.textContent = "video"; b.className = "video";
  b.addEventListener("click", () => { b.disabled = true; send({ type: "video", folder: msg.folder }); });
  li.append(b);
  $("runs").append(li);
}

const ws = new WebSocket(`ws://${location.host}/ws?token=${encodeURIComponent(token)}`);
ws.binaryType = "blob";
function send(msg) { if (ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify(msg)); }
let frameUrl = null;
ws.onmessage = ev => {
  if (typeof ev.data !== "string") {                                  // a JPEG frame of the arm
    const url = URL.createObjectURL(ev.data), img = $("view");
    img.onload = () => { if (frameUrl) URL.revokeObjectURL(frameUrl); frameUrl = url; };
    img.src = url;
    return;
  }
  const msg = JSON.parse(ev.data);
  switch (msg.type) {
    case "hello":
      board = msg.board_size_m; $("skill").textContent = msg.skill; setMode(msg.mode); setStatus("ready"); break;
    case "state": {
      window.studioStats.states++;
      pen = msg.pen;
      const ink = msg.episode_id >= RUN_ID_BASE ? "run" : "take";
      if (ink === "run") {
        if (msg.episode_id !== runEpisode) { runEpisode = msg.episode_id; runInk = []; }
        runInk.length = msg.ink_from; runInk.push(...msg.ink);
        $("phase").textContent = msg.status;
      } else {
        if (msg.episode_id !== episode) { episode = msg.episode_id; takeInk = []; }
        if (msg.recording) { takeInk.length = msg.ink_from; takeInk.push(...msg.ink); }
        $("phase").textContent = msg.recording ? "recording" : "";
      }
      break;
    }
    case "status":
      setStatus(msg.text, msg.kind);
      if (msg.run_id !== undefined && msg.text !== "running") window.studioStats.ended[msg.run_id] = msg.text;
      running = msg.text === "running" ? true : (msg.text.startsWith("converged") || msg.text.startsWith("did not") ||
        msg.text.startsWith("stopped") ? false : running);
      $("stop").disabled = !running;
      break;
    case "mode": setMode(msg.name); break;
    case "takes": showTakes(msg.takes); break;
    case "learn": {
      const p = msg.phase ? `${msg.phase} it ${msg.iteration}  loss ${msg.loss.toExponential(2)}  val ${msg.val.toExponential(2)}` : "";
      $("learn-progress").textContent = [msg.text, p].filter(Boolean).join("\n");
      $("learn").disabled = msg.state === "running";
      break;
    }
    case "ask": $("ask-text").textContent = msg.text; $("ask").hidden = false; break;
    case "certificate": {
      const c = $("certificate");
      c.textContent = (msg.passed ? "passed" : `failed: ${msg.failed_checks.join(", ")}`) + "\n" + msg.text;
      c.className = msg.passed ? "passed" : "failed";
      break;
    }
    case "field": {
      field = msg; goal = msg.goal;
      const img = new Image();
      img.onload = () => { fieldImg = img; window.studioStats.fieldShownMs = performance.now(); draw(); };
      img.src = `field.png?token=${encodeURIComponent(token)}&v=${msg.version}`;
      break;
    }
    case "goal": goal = msg.goal; break;
    case "rollout": rollout = msg; runInk = []; window.studioStats.started.push(msg.run_id); break;
    case "run": addRun(msg); break;
    case "video": {
      const li = [...$("runs").children].find(el => el.dataset.folder === msg.folder);
      if (li) li.querySelector("button.video").textContent = "video written";
      break;
    }
  }
  draw();
};
ws.onclose = () => setStatus("disconnected: is the studio still running?", "err");

function boardPoint(ev) {
  const r = canvas.getBoundingClientRect();
  return toBoard((ev.clientX - r.left) * canvas.width / r.width, (ev.clientY - r.top) * canvas.height / r.height);
}
function nearGoal(ev) {
  if (!goal) return false;
  const r = canvas.getBoundingClientRect(), [gx, gy] = toCanvas(goal);
  const x = (ev.clientX - r.left) * canvas.width / r.width, y = (ev.clientY - r.top) * canvas.height / r.height;
  return Math.hypot(x - gx, y - gy) <= GOAL_GRAB_PX;
}
function pointer(kind, ev) {
  const p = boardPoint(ev);
  send({ type: "pointer", kind, u: p ? p[0] : null, v: p ? p[1] : null, t_ms: performance.timeOrigin + ev.timeStamp });
}
let down = false;
canvas.addEventListener("pointerdown", ev => {
  if (!board || (ev.pointerType === "mouse" && ev.button !== 0)) return;
  canvas.setPointerCapture(ev.pointerId);
  ev.preventDefault();
  if (!running && field && nearGoal(ev)) { goalDrag = boardPoint(ev); return; }
  down = true;
  pointer("down", ev);
});
canvas.addEventListener("pointermove", ev => {
  if (goalDrag) { const p = boardPoint(ev); if (p) { goal = goalDrag = p; draw(); } return; }
  if (!down) return;
  const events = ev.getCoalescedEvents ? ev.getCoalescedEvents() : [];
  (events.length ? events : [ev]).forEach(e => pointer("move", e));
});
for (const type of ["pointerup", "pointercancel"]) {
  canvas.addEventListener(type, ev => {
    if (goalDrag) { send({ type: "goal", u: goalDrag[0], v: goalDrag[1] }); goalDrag = null; draw(); return; }
    if (down) { down = false; pointer("up", ev); }
  });
}
$("mode-record").addEventListener("click", () => send({ type: "mode", name: "record" }));
$("mode-execute").addEventListener("click", () => send({ type: "mode", name: "execute" }));
$("learn").addEventListener("click", () => { window.studioStats.learnClickMs = performance.now(); send({ type: "learn" }); });
$("stop").addEventListener("click", () => send({ type: "stop" }));
$("replace").addEventListener("click", () => {
  $("ask").hidden = true; window.studioStats.learnClickMs = performance.now(); send({ type: "learn", replace: true });
});
$("keep").addEventListener("click", () => { $("ask").hidden = true; });
window.addEventListener("resize", draw);
