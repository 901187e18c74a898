// followme operator page: live MJPEG video, drag a box to select the target, follow mode (follow / orbit),
// Follow / Stop / Abort, status panel. The mode applies at the next Follow; the server refuses a change while
// following (stop first), and the selector then shows the mode in force again.
// Vanilla JS, no build step. The access token (when the server needs one) comes from the URL fragment
// (#token=...) or the token field, is kept in sessionStorage, and is sent as "Authorization: Bearer" (as
// ?token= on the video and the status WebSocket, which cannot carry headers). The server pushes the status
// over the WebSocket /ws/status: {"type": "status", "seq": N, "status": {...GET /api/status...}}.
"use strict";

const $ = (id) => document.getElementById(id);
let token = sessionStorage.getItem("followme-token") || "";
let info = { token_required: false, public_video: false };
let drag = null;          // {x0, y0, x1, y1} in canvas pixels while dragging
let socket = null;        // the status WebSocket while open
let retryTimer = null;
let lastStatusAt = 0;     // when the last status arrived (pushed or polled)
const STALE_MS = 3000;    // the badge says "reconnecting" only once no status came for this long

function readFragmentToken() {
  const m = /(?:^|[#&])token=([^&]+)/.exec(location.hash);
  if (m) {
    token = decodeURIComponent(m[1]);
    sessionStorage.setItem("followme-token", token);
    history.replaceState(null, "", location.pathname + location.search);  // keep it out of the address bar
  }
}

function headers(json) {
  const h = {};
  if (json) h["Content-Type"] = "application/json";
  if (token) h["Authorization"] = "Bearer " + token;
  return h;
}

function say(text, bad) {
  const el = $("message");
  el.textContent = text;
  el.style.color = bad ? "#ff7777" : "#ffcc66";
}

function startVideo() {
  const needToken = info.token_required && !info.public_video;
  const q = needToken && token ? "?token=" + encodeURIComponent(token) : "";
  $("video").src = "/video.mjpg" + q + (q ? "&" : "?") + "t=" + Date.now();
}

function setupVideoReconnect() {
  // the stream ends when the application restarts or the network drops: try again every 2 s
  $("video").addEventListener("error", () => setTimeout(startVideo, 2000));
}

async function control(path, body) {
  try {
    const r = await fetch(path, { method: "POST", headers: headers(true), body: JSON.stringify(body || {}) });
    const data = await r.json().catch(() => ({}));
    if (!r.ok || !data.ok) {
      say((data.error || ("HTTP " + r.status)), true);
      if (r.status === 401) $("token-form").hidden = false;
      return false;
    }
    say(data.message || "ok", false);
    if (data.status) showStatus(data.status);
    return true;
  } catch (e) {
    say("request failed: " + e, true);
    return false;
  }
}

function fmt(v, digits, unit) {
  if (v === null || v === undefined) return "–";
  return Number(v).toFixed(digits) + (unit || "");
}

function showStatus(s) {
  const st = $("st-state");
  st.textContent = s.state;
  st.className = s.state;
  $("st-reason").textContent = s.reason || "–";
  $("st-score").textContent = fmt(s.score, 2);
  $("st-mode").textContent = s.flight_mode;
  $("st-follow-mode").textContent = s.follow_mode || "–";
  if (s.follow_mode && document.activeElement !== $("follow-mode")) $("follow-mode").value = s.follow_mode;
  $("st-armed").textContent = s.armed ? "yes" : "no";
  $("st-alt").textContent = fmt(s.relative_alt_m, 1, " m");
  $("st-battery").textContent = s.battery_remaining_frac === null ? "–" : Math.round(s.battery_remaining_frac * 100) + " %";
  $("st-link").textContent = s.link_ok ? "ok" : "LOST";
  $("st-setpoint").textContent = fmt(s.setpoint_hz, 1, " Hz");
  $("st-fps").textContent = fmt(s.fps, 1);
  $("st-latency").textContent = fmt(s.latency_ms, 0, " ms");
  const f = (s.extra || {}).flight || {};
  $("st-speed").textContent = fmt(f.ground_speed_m_s, 1, " m/s");
  $("st-home").textContent = fmt(f.home_distance_m, 0, " m");
  $("st-fence").textContent = f.geofence_radius_m === null || f.geofence_radius_m === undefined ? "no geofence"
    : fmt(f.geofence_margin_m, 0, " m") + " of " + fmt(f.geofence_radius_m, 0, " m");
  const c = f.command;
  $("st-command").textContent = !c ? "none (nothing commanded)" :
    "fwd " + fmt(c.forward_m_s, 1) + " right " + fmt(c.right_m_s, 1) + " down " + fmt(c.down_m_s, 1) +
    " m/s, yaw " + fmt(c.yawspeed_deg_s, 0) + " deg/s";
  lastStatusAt = Date.now();
  connState("connected", true);
  showCandidate(s);
  showOutrun(s);
}

function showOutrun(s) {
  // the target is faster than the vehicle can follow (ControlStatus.outrun): said while the episode lasts
  const o = (s.extra || {}).outrun || {};
  $("outrun-banner").hidden = !o.active;
  if (o.active) $("outrun-text").textContent = o.text || "The target outruns the vehicle.";
}

function showCandidate(s) {
  // control.follow.lost.reacquire: confirm: a re-acquisition candidate waits for Accept / Reject
  const r = (s.extra || {}).reacquire || {};
  const c = r.candidate;
  $("reacquire-banner").hidden = !c;
  if (c) {
    $("reacquire-text").textContent = "Target candidate found (check " + fmt(c.verification, 2) +
      ", expires in " + fmt(c.expires_in_s, 0, " s") + "): follow it again?";
  }
}

function connState(text, ok) {
  $("conn").textContent = text;
  $("conn").className = "badge " + (ok ? "ok" : "bad");
}

function connectStatus() {
  // status pushed by the server; when the socket closes, one GET /api/status says why (401: token) and
  // shows the latest status, then the socket is tried again
  clearTimeout(retryTimer);
  if (socket) { socket.onclose = null; socket.close(); }
  const scheme = location.protocol === "https:" ? "wss://" : "ws://";
  const q = token ? "?token=" + encodeURIComponent(token) : "";
  socket = new WebSocket(scheme + location.host + "/ws/status" + q);
  socket.onmessage = (ev) => {
    const m = JSON.parse(ev.data);
    if (m.type === "status") showStatus(m.status);  // showStatus marks the badge connected
  };
  socket.onclose = () => { socket = null; checkStatus(); };
}

async function checkStatus() {
  try {
    const r = await fetch("/api/status", { headers: headers(false), cache: "no-store" });
    if (r.status === 401) {
      connState("token needed", false);
      $("token-form").hidden = false;
      return;  // tried again once a token is entered
    }
    if (r.ok) showStatus(await r.json());  // status still flows: the badge stays "connected"
  } catch (e) {
    if (Date.now() - lastStatusAt > STALE_MS) connState("no connection", false);
  }
  retryTimer = setTimeout(connectStatus, 2000);
}

function watchStale() {
  // one place decides the badge: "reconnecting" only when no status arrived for STALE_MS (no flicker while
  // the socket is re-opened and polled status keeps coming)
  setInterval(() => {
    if (lastStatusAt && Date.now() - lastStatusAt > STALE_MS && $("conn").textContent === "connected") {
      connState("reconnecting…", false);
    }
  }, 1000);
}

// --- drag to select ---------------------------------------------------------------------------------------
function canvasPoint(ev) {
  const c = $("overlay");
  const r = c.getBoundingClientRect();
  return { x: Math.min(Math.max(ev.clientX - r.left, 0), r.width), y: Math.min(Math.max(ev.clientY - r.top, 0), r.height) };
}

function drawDrag() {
  const c = $("overlay");
  const r = c.getBoundingClientRect();
  if (c.width !== Math.round(r.width) || c.height !== Math.round(r.height)) {
    c.width = Math.round(r.width);
    c.height = Math.round(r.height);
  }
  const g = c.getContext("2d");
  g.clearRect(0, 0, c.width, c.height);
  if (!drag) return;
  g.strokeStyle = "#00e5ff";
  g.lineWidth = 2;
  g.setLineDash([6, 4]);
  g.strokeRect(Math.min(drag.x0, drag.x1), Math.min(drag.y0, drag.y1), Math.abs(drag.x1 - drag.x0), Math.abs(drag.y1 - drag.y0));
}

function setupDrag() {
  const c = $("overlay");
  c.addEventListener("pointerdown", (ev) => {
    const p = canvasPoint(ev);
    drag = { x0: p.x, y0: p.y, x1: p.x, y1: p.y };
    c.setPointerCapture(ev.pointerId);
    drawDrag();
  });
  c.addEventListener("pointermove", (ev) => {
    if (!drag) return;
    const p = canvasPoint(ev);
    drag.x1 = p.x;
    drag.y1 = p.y;
    drawDrag();
  });
  c.addEventListener("pointerup", async (ev) => {
    if (!drag) return;
    const p = canvasPoint(ev);
    drag.x1 = p.x;
    drag.y1 = p.y;
    const r = c.getBoundingClientRect();
    const x = Math.min(drag.x0, drag.x1) / r.width, y = Math.min(drag.y0, drag.y1) / r.height;
    const w = Math.abs(drag.x1 - drag.x0) / r.width, h = Math.abs(drag.y1 - drag.y0) / r.height;
    if (w * r.width < 4 || h * r.height < 4) {
      drag = null;
      drawDrag();
      say("box too small: drag a box around the target", true);
      return;
    }
    const ok = await control("/api/select", { box_norm: [x, y, w, h] });
    setTimeout(() => { drag = null; drawDrag(); }, ok ? 800 : 0);
  });
}

async function init() {
  readFragmentToken();
  try {
    info = await (await fetch("/api/info", { cache: "no-store" })).json();
  } catch (e) { /* keep defaults */ }
  if (info.token_required && !token) $("token-form").hidden = false;
  $("token-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    token = $("token").value.trim();
    sessionStorage.setItem("followme-token", token);
    $("token-form").hidden = true;
    startVideo();
    connectStatus();
  });
  $("follow-mode").addEventListener("change", async (ev) => {
    await control("/api/mode", { mode: ev.target.value });
    ev.target.blur();  // the next pushed status shows the mode in force (the old one when refused)
  });
  $("btn-follow").addEventListener("click", () => control("/api/follow"));
  $("btn-stop").addEventListener("click", () => control("/api/stop"));
  $("btn-clear").addEventListener("click", () => control("/api/clear"));
  $("btn-abort").addEventListener("click", () => control("/api/abort"));
  $("btn-reacquire-accept").addEventListener("click", () => control("/api/reacquire", { accept: true }));
  $("btn-reacquire-reject").addEventListener("click", () => control("/api/reacquire", { accept: false }));
  setupDrag();
  setupVideoReconnect();
  window.addEventListener("resize", drawDrag);
  startVideo();
  connectStatus();
  watchStale();
}

init();
