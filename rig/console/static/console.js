// The rig console and the prompter (body class "prompter"), for rig record and rig layout:
// live state over a WebSocket, camera frames as binary messages (header with the frame's
// markers + JPEG), controls as POST /api/control with this session's token (from ?token=).
"use strict";
const PROMPTER = document.body.classList.contains("prompter");
const TOKEN = new URLSearchParams(location.search).get("token");
const MARKER = "#00ff66";
const SCALE = 2;  // canvas pixels per preview pixel: crisp marker names over the image
const $ = (id) => document.getElementById(id);
let canControl = false;
let lastBeats = null;
let socket = null;
const cueHistory = window.cueHistory = [];  // the cues shown, newest last (tests read it)
const cams = {};  // name -> {canvas, ctx, info, missing, led, ready}

const PANEL_EVERY_MS = 250;  // counters and times: 4 redraws a second are plenty
let panelAt = 0;

// Each change to the page costs the browser a style/layout pass: change only what changed.
function setText(el, t) { if (el && el.textContent !== t) el.textContent = t; }
function setHTML(el, h) { if (el && el._html !== h) { el.innerHTML = h; el._html = h; } }
function setData(el, k, v) { if (el && el.dataset[k] !== v) el.dataset[k] = v; }
function setClass(el, c) { if (el && el.className !== c) el.className = c; }

function authHeaders() {
  return TOKEN ? { Authorization: "Bearer " + TOKEN } : {};
}

function fmt(x, digits, unit) {
  return x === null || x === undefined ? "–" : x.toFixed(digits) + (unit || "");
}

function renderCue(s) {
  const c = s.cue;
  const prompt = $("prompt-text"), countin = $("countin");
  if (!c) {
    setText(prompt, "");
    setText(countin, s.outcome ? "session " + s.outcome : "");
    setData($("prompt"), "phase", "none");
    return;
  }
  setText(prompt, c.prompt);
  setData($("prompt"), "phase", c.phase);
  setData($("prompt"), "takeId", c.take_id);
  let word = "";
  if (c.phase === "count-in") word = String(c.count);
  else if (c.phase === "prompt") word = "get ready";
  else if (c.phase === "recording") word = "● now";
  else if (c.phase === "aborted") word = "take aborted";
  setText(countin, s.outcome ? "session " + s.outcome : word);
  const last = cueHistory[cueHistory.length - 1];
  if (!last || last.take_id !== c.take_id || last.phase !== c.phase || last.countin !== word) {
    cueHistory.push({ take_id: c.take_id, phase: c.phase, prompt: c.prompt, countin: word });
    if (cueHistory.length > 100) cueHistory.shift();
  }
  setText($("take"), `take ${c.number} of ${c.total}`);
}

function renderConsole(s) {
  const c = s.cue;
  const st = $("state");
  setText(st, s.layout ? "layout: " + s.layout.phase
    : s.outcome ? "session " + s.outcome : (s.state || ""));
  setData(document.body, "state", s.outcome ? "ended" : (s.state || ""));
  setClass(st, "state " + (s.state || "").split(" ")[0]);
  setText($("take-detail"), s.layout ? "rig layout: the names of each camera's markers" : c
    ? `${c.kind} ${c.item}, repetition ${c.repetition} · ${c.take_id}` +
      (c.supersedes ? ` · redo of ${c.supersedes}` : "") + (c.reason ? ` · ${c.reason}` : "") +
      ` · plan ${s.plan_done}/${s.plan_total} done`
    : `plan ${s.plan_done ?? 0}/${s.plan_total ?? 0} done`);
  const ended = !!s.outcome;
  for (const b of document.querySelectorAll(".controls button")) {
    if (b.disabled !== (!canControl || ended)) b.disabled = !canControl || ended;
  }
  for (const cam of s.cameras) camera(cam);
  const now = performance.now();
  if (now - panelAt < PANEL_EVERY_MS) return;
  panelAt = now;
  setText($("times"), c && c.elapsed_s !== null
    ? `elapsed ${c.elapsed_s.toFixed(1)} s · remaining ${fmt(c.remaining_s, 1, " s")}` : "");
  const m = s.metronome;
  if (m) {
    setHTML($("metronome"), m.connected
      ? `<span class="${m.locked ? "ok" : "warn"}">${m.locked ? "connected, locked" : "connected, NOT locked"}</span>, ${s.beats} beats, ${m.bad_lines} bad lines`
      : `<span class="bad">NOT CONNECTED</span>`);
    setText($("clock"), `offset ${fmt(m.offset_ms, 3, " ms")}, drift ${fmt(m.drift_ppm, 1, " ppm")}, band ±${fmt(m.band_us, 0, " µs")}`);
  }
  const q = s.queue_fill;
  setHTML($("queue"), q === null || q === undefined ? "–"
    : `<span class="${q > 0.5 ? "bad" : q > 0.2 ? "warn" : "ok"}">${(100 * q).toFixed(0)} %</span>`);
  setText($("disk"), s.free_mb === null ? "–" : `${Math.round(s.free_mb).toLocaleString()} MB`);
  for (const cam of s.cameras) {
    const v = camera(cam);
    setText(v.info, `${fmt(cam.fps, 1, " fps")} · frames ${cam.frames ?? "–"} · drops ${cam.drops ?? "–"} · markers ${cam.markers_total - cam.missing.length}/${cam.markers_total}`);
    setText(v.missing, cam.problem ? "" : (cam.missing.length ? "missing: " + cam.missing.join(", ") : ""));
    setText(v.problem, cam.problem ? "PROBLEM: " + cam.problem : "");
    setClass(v.led, "led" + (cam.led_lit ? " on" : ""));
    v.led.title = `LED ${cam.led_lit === null ? "not seen yet" : cam.led_lit ? "on" : "off"} (brightness ${fmt(cam.led, 1)})`;
    setData(v.root, "missing", String(cam.missing.length));
  }
}

// rig layout: its message instead of the prompt, and (on the prompter too) the labelled
// reference frames
function renderLayout(s) {
  const el = $("layout"), on = !!s.layout;
  if (el && el.hidden === on) el.hidden = !on;
  for (const id of ["prompt", "countin"]) {
    const e = $(id);
    if (e && e.hidden !== on) e.hidden = on;
  }
  if (!on) return;
  setText(el, s.layout.message);
  setData(el, "phase", s.layout.phase);
  setText($("take"), "rig layout");
  if (PROMPTER) for (const cam of s.cameras) camera(cam);
}

function render(s) {
  renderLayout(s);
  if (!s.layout) renderCue(s);
  if (s.beats !== lastBeats) {
    if (lastBeats !== null) {
      const b = $("beat");
      if (b) { b.classList.add("on"); setTimeout(() => b.classList.remove("on"), 120); }
    }
    lastBeats = s.beats;
  }
  if (!PROMPTER) renderConsole(s);
}

function camera(cam) {
  if (cams[cam.name]) return cams[cam.name];
  const root = document.createElement("div");
  root.className = "camera";
  root.id = "camera-" + cam.name;
  root.innerHTML = `<h2><span>${cam.name}</span><span class="led"></span><span class="info"></span></h2>
    <canvas width="${SCALE * cam.width}" height="${SCALE * cam.height}"></canvas>
    <div class="problem"></div><div class="missing"></div>`;
  $("cameras").appendChild(root);
  const canvas = root.querySelector("canvas");
  // what was drawn last, as properties (not attributes: those would restyle the page)
  canvas.frameIndex = -1;
  canvas.markers = [];
  canvas.scale = SCALE;
  // alpha: false: the preview is opaque, so the browser composites the canvas without blending
  const v = { root, canvas, ctx: canvas.getContext("2d", { alpha: false }), info: root.querySelector(".info"),
              missing: root.querySelector(".missing"), problem: root.querySelector(".problem"),
              led: root.querySelector(".led"), ready: null };
  cams[cam.name] = v;
  return v;
}

function drawFrame(v, header, bmp) {
  const { canvas, ctx } = v;
  const w = bmp.displayWidth ?? bmp.width, h = bmp.displayHeight ?? bmp.height;
  if (canvas.width !== SCALE * w || canvas.height !== SCALE * h) {
    canvas.width = SCALE * w; canvas.height = SCALE * h;
  }
  // each preview pixel as a 2 x 2 block: smoothing would cost the browser 4 times as much
  ctx.imageSmoothingEnabled = false;
  ctx.drawImage(bmp, 0, 0, canvas.width, canvas.height);
  bmp.close();
  ctx.strokeStyle = MARKER; ctx.fillStyle = MARKER; ctx.lineWidth = 1.5;
  ctx.font = "10px sans-serif";
  ctx.beginPath();
  for (const [, x, y] of header.markers) {
    ctx.moveTo(SCALE * x + 5, SCALE * y); ctx.arc(SCALE * x, SCALE * y, 5, 0, 2 * Math.PI);
  }
  ctx.stroke();
  for (const [name, x, y] of header.markers) ctx.fillText(name, SCALE * x + 7, SCALE * y - 5);
  canvas.frameIndex = header.index;
  canvas.markers = header.markers;
  window.framesDrawn = (window.framesDrawn || 0) + 1;
}

// Every paint costs the browser a whole frame of its pipeline (style, layout, commit,
// compositing), however little changed. So frames are decoded as they arrive and drawn
// together, with the state that came with them, in one animation frame once no decode is
// pending: the server sends the cameras' previews of one instant and the state together.
// Only the newest decoded frame of a camera is drawn; an older one not drawn yet is dropped.
let paintScheduled = false, paintTimer = null, decoding = 0, pendingState = null;
function schedulePaint() {
  if (paintScheduled || decoding > 0) return;
  paintScheduled = true;
  requestAnimationFrame(paint);
  paintTimer = setTimeout(paint, 200);  // a browser that gives no animation frames still draws
}
function paint() {
  if (!paintScheduled) return;  // the animation frame or the timer came first
  paintScheduled = false;
  clearTimeout(paintTimer);
  if (pendingState) { const s = pendingState; pendingState = null; render(s); }
  for (const v of Object.values(cams)) {
    if (v.ready) { drawFrame(v, v.ready[0], v.ready[1]); v.ready = null; }
  }
}
function queueState(s) {
  if (pendingState) render(pendingState);  // never skip one: each may carry a cue or a beat
  pendingState = s;
}
function state(s) {
  queueState(s);
  schedulePaint();
}

// ImageDecoder (WebCodecs) decodes from the message's bytes in the page; createImageBitmap
// needs a Blob, which makes a round trip through the browser process for every frame.
async function decodeJpeg(bytes) {
  if (typeof ImageDecoder === "undefined") {
    return createImageBitmap(new Blob([bytes], { type: "image/jpeg" }));
  }
  const decoder = new ImageDecoder({ data: bytes, type: "image/jpeg" });
  try {
    return (await decoder.decode()).image;  // a VideoFrame: drawImage() takes it; close() frees it
  } finally {
    decoder.close();
  }
}

// A camera's view; a camera first named by the state not rendered yet gets its view now.
function cameraView(name) {
  if (cams[name]) return cams[name];
  const c = pendingState && (pendingState.cameras || []).find((x) => x.name === name);
  return c ? camera(c) : null;
}

// One camera's frame (a part of an update): 4-byte header length, JSON header, JPEG.
async function frame(bytes) {
  const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  const n = view.getUint32(0);
  const header = JSON.parse(new TextDecoder().decode(bytes.subarray(4, 4 + n)));
  const v = cameraView(header.camera);
  if (!v) return;
  const bmp = await decodeJpeg(bytes.subarray(4 + n));
  const newest = v.ready ? v.ready[0].index : v.canvas.frameIndex;
  if (header.index <= newest) { bmp.close(); return; }  // a newer frame was decoded meanwhile
  if (v.ready) v.ready[1].close();
  v.ready = [header, bmp];
}

// An update with frames: parts of 4-byte length + bytes; the first the state JSON (empty
// when it did not change), then a frame per camera. All of it is drawn in one paint.
async function update(buf) {
  const view = new DataView(buf), parts = [];
  for (let at = 0; at + 4 <= buf.byteLength; ) {
    const n = view.getUint32(at);
    parts.push(new Uint8Array(buf, at + 4, n));
    at += 4 + n;
  }
  if (parts.length && parts[0].length) queueState(JSON.parse(new TextDecoder().decode(parts[0])));
  decoding++;
  try {
    await Promise.all(parts.slice(1).map(frame));
  } finally {
    decoding--;
  }
  schedulePaint();
}

function connect() {
  socket = new WebSocket(`ws://${location.host}/ws${PROMPTER ? "?frames=0" : ""}`);
  socket.binaryType = "arraybuffer";
  socket.onopen = () => document.body.classList.remove("disconnected");
  socket.onmessage = (ev) => (typeof ev.data === "string" ? state(JSON.parse(ev.data)) : update(ev.data));
  socket.onclose = () => {
    document.body.classList.add("disconnected");
    const st = $("state");
    if (st) st.textContent = "rig not reachable (reconnecting)";
    setTimeout(connect, 1000);
  };
}

async function sendControl(action) {
  const out = $("control-result");
  try {
    const r = await fetch("/api/control", {
      method: "POST",
      headers: { "Content-Type": "application/json", ...authHeaders() },
      body: JSON.stringify({ action }),
    });
    const j = await r.json();
    out.textContent = r.ok ? `${action}: sent (obeyed when the take ends)` : `${action}: refused (${r.status}): ${j.error}`;
    out.dataset.status = String(r.status);
  } catch (e) {
    out.textContent = `${action}: rig not reachable`;
  }
}

async function init() {
  if (!PROMPTER) {
    const r = await fetch("/api/session", { headers: authHeaders() });
    canControl = (await r.json()).control;
    $("mode").textContent = canControl ? "operator" : "read-only (open the URL with ?token= printed by rig record to control)";
    $("mode").className = "mode " + (canControl ? "operator" : "readonly");
    for (const b of document.querySelectorAll(".controls button")) {
      b.disabled = !canControl;
      b.addEventListener("click", () => sendControl(b.dataset.action));
    }
    const keys = { n: "next", r: "redo", s: "skip", p: "pause", q: "quit" };
    document.addEventListener("keydown", (ev) => {
      if (canControl && keys[ev.key] && !ev.ctrlKey && !ev.metaKey && !ev.altKey) sendControl(keys[ev.key]);
    });
  }
  connect();
}

init();
