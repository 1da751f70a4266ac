// The drawing pad: shows the board head-on, sends pointer events in board metres, draws the
// measured pen and its ink. The drawing area maps linearly onto the whole board, aspect kept
// and centred: left edge u = -W/2, right +W/2, top v = +H/2, bottom v = -H/2.
"use strict";
const token = new URLSearchParams(location.search).get("token") || "";
const canvas = document.getElementById("board");
const ctx = canvas.getContext("2d");
const statusEl = document.getElementById("status");
const buttons = Object.fromEntries(["start", "stop", "discard", "redo", "quit"].map(id => [id, document.getElementById(id)]));
let board = null;            // [W, H] m
let ink = [];                // measured pen positions of the episode in progress, [[u, v], ...]
let episode = null, pen = null, hand = null, recording = false, ended = false, control = true;
let frameUrl = null;
window.padStats = { states: 0, frames: 0 };  // messages received, for `benchmark teleop`

function area() {            // the board's rectangle on the canvas, in canvas pixels
  const s = Math.min(canvas.width / board[0], canvas.height / board[1]);
  return { s, x0: (canvas.width - s * board[0]) / 2, y0: (canvas.height - s * board[1]) / 2 };
}
function toBoard(px, py) {   // canvas pixels -> board metres, or null outside the board
  const a = area();
  const u = (px - a.x0) / a.s - board[0] / 2, v = board[1] / 2 - (py - a.y0) / a.s;
  return Math.abs(u) <= board[0] / 2 && Math.abs(v) <= board[1] / 2 ? [u, v] : null;
}
function toCanvas(p) {
  const a = area();
  return [a.x0 + (p[0] + board[0] / 2) * a.s, a.y0 + (board[1] / 2 - p[1]) * a.s];
}

function draw() {
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  if (!board) return;
  const a = area();
  ctx.fillStyle = "#f7f7f2";
  ctx.fillRect(a.x0, a.y0, a.s * board[0], a.s * board[1]);
  ctx.strokeStyle = "#dde"; ctx.lineWidth = 1;
  for (let g = -0.2; g <= 0.2001; g += 0.05) {                   // 5 cm grid
    const [gx] = toCanvas([g, 0]), [, gy] = toCanvas([0, g]);
    ctx.beginPath(); ctx.moveTo(gx, a.y0); ctx.lineTo(gx, a.y0 + a.s * board[1]); ctx.stroke();
    ctx.beginPath(); ctx.moveTo(a.x0, gy); ctx.lineTo(a.x0 + a.s * board[0], gy); ctx.stroke();
  }
  if (ink.length > 1) {
    ctx.strokeStyle = "#1a33d9"; ctx.lineWidth = 3; ctx.lineJoin = ctx.lineCap = "round";
    ctx.beginPath();
    ink.forEach((p, i) => { const [x, y] = toCanvas(p); i ? ctx.lineTo(x, y) : ctx.moveTo(x, y); });
    ctx.stroke();
  }
  if (hand && dragging) {
    const [x, y] = toCanvas(hand);
    ctx.strokeStyle = "#e80"; ctx.lineWidth = 2; ctx.beginPath(); ctx.arc(x, y, 9, 0, 2 * Math.PI); ctx.stroke();
  }
  if (pen) {
    const [x, y] = toCanvas(pen);
    ctx.fillStyle = recording ? "#e22" : "#222"; ctx.beginPath(); ctx.arc(x, y, 5, 0, 2 * Math.PI); ctx.fill();
  }
}

function setStatus(text, kind) {
  statusEl.textContent = statusEl.title = text;
  statusEl.className = kind || "";
}

const ws = new WebSocket(`ws://${location.host}/ws?token=${encodeURIComponent(token)}`);
ws.binaryType = "blob";
function send(msg) { if (ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify(msg)); }
ws.onmessage = ev => {
  if (typeof ev.data !== "string") {                            // a JPEG frame of the arm
    window.padStats.frames++;
    const url = URL.createObjectURL(ev.data);
    const img = document.getElementById("view");
    img.onload = () => { if (frameUrl) URL.revokeObjectURL(frameUrl); frameUrl = url; };
    img.src = url;
    return;
  }
  const msg = JSON.parse(ev.data);
  if (msg.type === "hello") {
    board = msg.board_size_m; setStatus("ready"); draw();
    return;
  }
  if (msg.type !== "state" || ended) return;                    // after Quit the session's last states change nothing
  window.padStats.states++;
  if (msg.episode_id !== episode) { episode = msg.episode_id; ink = []; }
  if (msg.recording) { ink.length = msg.ink_from; ink.push(...msg.ink); }
  pen = msg.pen; hand = msg.hand; recording = msg.recording; control = msg.control;
  document.getElementById("pen").textContent = `u ${(1e3 * pen[0]).toFixed(1)} mm, v ${(1e3 * pen[1]).toFixed(1)} mm`;
  document.getElementById("saved").textContent = msg.saved;
  document.getElementById("viewonly").hidden = control;
  buttons.start.disabled = recording || !control;
  buttons.stop.disabled = buttons.discard.disabled = !recording || !control;
  buttons.redo.disabled = buttons.quit.disabled = !control;
  if (recording) setStatus(`recording ${msg.episode_s.toFixed(1)} s`, "rec");
  else {
    const saved = msg.status.match(/^saved (demo_\d+)/);
    const bad = msg.status.startsWith("not saved") || msg.status.includes("warning");
    setStatus(saved ? `saved ${saved[1]}` : msg.status, bad ? "err" : "");
  }
  showTake(msg.take);
  draw();
};
ws.onclose = () => { if (!ended) setStatus("disconnected: is the recorder still running?", "err"); buttons.start.disabled = true; };

function showTake(take) {  // the last saved take's numbers and warnings
  document.getElementById("take").hidden = !take;
  if (!take) return;
  document.getElementById("take-file").textContent = take.file + (take.partial ? " (partial)" : "");
  document.getElementById("take-duration").textContent = `${take.duration_s.toFixed(2)} s`;
  document.getElementById("take-path").textContent = `${(1e3 * take.path_length_m).toFixed(0)} mm`;
  document.getElementById("take-peak").textContent = `${take.peak_speed_m_s.toFixed(2)} m/s`;
  const list = document.getElementById("take-warnings");
  list.replaceChildren(...take.warnings.map(w => { const li = document.createElement("li"); li.textContent = w; return li; }));
}

let dragging = false;
function pointer(kind, ev) {
  const r = canvas.getBoundingClientRect();
  const p = toBoard((ev.clientX - r.left) * canvas.width / r.width, (ev.clientY - r.top) * canvas.height / r.height);
  send({ type: "pointer", kind, u: p ? p[0] : null, v: p ? p[1] : null, t_ms: performance.timeOrigin + ev.timeStamp });
}
canvas.addEventListener("pointerdown", ev => {
  if (!board || !control || (ev.pointerType === "mouse" && ev.button !== 0)) return;
  canvas.setPointerCapture(ev.pointerId);
  dragging = true;
  pointer("down", ev);
  ev.preventDefault();
});
canvas.addEventListener("pointermove", ev => {
  if (!dragging) return;
  const events = ev.getCoalescedEvents ? ev.getCoalescedEvents() : [];
  (events.length ? events : [ev]).forEach(e => pointer("move", e));
});
for (const type of ["pointerup", "pointercancel"]) {
  canvas.addEventListener(type, ev => { if (dragging) { dragging = false; pointer("up", ev); } });
}
for (const name of ["start", "stop", "discard", "redo"]) {
  buttons[name].addEventListener("click", ev => { ev.currentTarget.blur(); send({ type: "command", name }); });  // blur: SPACE is a shortcut, not a click
}
function quit() {
  ended = true;
  send({ type: "command", name: "quit" });
  Object.values(buttons).forEach(b => { b.disabled = true; });
  setStatus("session ended");
}
buttons.quit.addEventListener("click", quit);
document.getElementById("takecontrol").addEventListener("click", () => send({ type: "take_control", token }));
document.addEventListener("keydown", ev => {   // SPACE start/stop, X discard, R redo, Esc quit
  if (!board || !control || ended || ev.repeat || ev.ctrlKey || ev.altKey || ev.metaKey) return;
  const key = ev.key.toLowerCase();
  if (key === " ") send({ type: "command", name: recording ? "stop" : "start" });
  else if (key === "x") send({ type: "command", name: "discard" });
  else if (key === "r") send({ type: "command", name: "redo" });
  else if (key === "escape") quit();
  else return;
  ev.preventDefault();
});
window.addEventListener("resize", draw);
