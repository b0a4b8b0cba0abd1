// The live view's page: polls the JSON API and draws on canvases. One request of each kind
// is in flight at a time (a slow browser drops ticks, it never queues them).
"use strict";

const token = new URLSearchParams(location.search).get("token");
const q = (path) => token ? path + (path.includes("?") ? "&" : "?") + "token=" + encodeURIComponent(token) : path;
const $ = (id) => document.getElementById(id);

let info = null;          // /api/info
let history = [];         // rows (t_s, alpha, alpha measured, h) of every tick seen
let follow = true;        // recorded view: follow the newest tick
let drawn = {tick: -1, images: 0, view: null};
const pageId = Math.random().toString(36).slice(2, 12) || "page";  // the server counts the pages viewing

async function getJSON(path) {
  const r = await fetch(q(path), {cache: "no-store"});
  if (!r.ok) throw new Error(path + ": " + r.status);
  return r.json();
}

function loadImage(url) {
  return new Promise((resolve, reject) => {
    const img = new Image();
    img.onload = () => resolve(img);
    img.onerror = reject;
    img.src = q(url);
  });
}

// -- plotting -----------------------------------------------------------------------------
function axes(ctx, w, h, xr, yr, xlabel, ylabel) {
  const m = {l: 58, r: 8, t: 8, b: 28};
  const X = (x) => m.l + (x - xr[0]) / (xr[1] - xr[0]) * (w - m.l - m.r);
  const Y = (y) => h - m.b - (y - yr[0]) / (yr[1] - yr[0]) * (h - m.t - m.b);
  ctx.clearRect(0, 0, w, h);
  ctx.strokeStyle = "#999"; ctx.lineWidth = 1;
  ctx.strokeRect(m.l, m.t, w - m.l - m.r, h - m.t - m.b);
  ctx.fillStyle = "#444"; ctx.font = "11px sans-serif";
  const tx = ticks(xr), ty = ticks(yr);
  ctx.textAlign = "center";
  for (const x of tx.values) { ctx.fillText(x.toFixed(tx.decimals), X(x), h - m.b + 13); }
  ctx.fillText(xlabel, w / 2, h - 3);
  ctx.textAlign = "right";
  for (const y of ty.values) { ctx.fillText(y.toFixed(ty.decimals), m.l - 4, Y(y) + 4); }
  ctx.save(); ctx.translate(11, h / 2); ctx.rotate(-Math.PI / 2); ctx.textAlign = "center";
  ctx.fillText(ylabel, 0, 0); ctx.restore();
  ctx.textAlign = "left";
  return {X, Y, m};
}

// tick positions for the range r, and the decimals that tell them apart
function ticks(r) {
  const span = r[1] - r[0], step = Math.pow(10, Math.floor(Math.log10(span / 4)));
  const s = span / step > 20 ? step * 5 : span / step > 8 ? step * 2 : step;
  const values = [];
  for (let v = Math.ceil(r[0] / s) * s; v <= r[1] + 1e-12; v += s) values.push(v);
  return {values, step: s, decimals: Math.max(0, -Math.floor(Math.log10(s) + 1e-9))};
}

function range(values, pad) {
  const v = values.filter((x) => x !== null && isFinite(x));
  if (!v.length) return [0, 1];
  let lo = Math.min(...v), hi = Math.max(...v);
  if (hi - lo < 1e-9) { lo -= 1; hi += 1; }
  const p = (hi - lo) * (pad || 0.08);
  return [lo - p, hi + p];
}

function line(ctx, xs, ys, X, Y, colour, width) {
  ctx.strokeStyle = colour; ctx.lineWidth = width || 1.5; ctx.beginPath();
  let pen = false;
  for (let i = 0; i < xs.length; i++) {
    if (ys[i] === null || xs[i] === null) { pen = false; continue; }
    if (pen) ctx.lineTo(X(xs[i]), Y(ys[i])); else ctx.moveTo(X(xs[i]), Y(ys[i]));
    pen = true;
  }
  ctx.stroke();
}

// A range snapped outward to its axis ticks: it changes only when the data cross a tick,
// so the axes (text is the dear part of a canvas) are redrawn rarely.
function snapped(values) {
  const r = range(values), s = ticks(r).step;
  return [Math.floor(r[0] / s) * s, Math.ceil(r[1] / s) * s];
}

// T(S) or kbar(S): the axes, the keep-out and the legend on an offscreen canvas, made again
// only when the range changes; each tick draws that and the two lines.
const profileBase = {};
function profilePlot(id, s, measured, valid, target, label) {
  const c = $(id), ctx = c.getContext("2d");
  const yr = snapped(measured.map((v, i) => valid[i] ? v : null).concat(target));
  let base = profileBase[id];
  if (!base || base.yr[0] !== yr[0] || base.yr[1] !== yr[1]) {
    const canvas = (base && base.canvas) || document.createElement("canvas");
    canvas.width = c.width; canvas.height = c.height;
    const b = canvas.getContext("2d");
    const {X, Y, m} = axes(b, c.width, c.height, [-0.5, 0.5], yr, "s (material arc length / L)", label);
    b.fillStyle = "rgba(120,120,120,0.15)";   // the clamp keep-out, shaded
    for (let i = 0; i < s.length; i++) {
      if (!info.allowed[i]) b.fillRect(X(s[i]) - 1, m.t, 2.5, c.height - m.t - m.b);
    }
    b.fillStyle = "#2a7"; b.fillText("target", c.width - 100, 20);
    b.fillStyle = "#c52"; b.fillText("measured", c.width - 55, 20);
    base = profileBase[id] = {canvas, yr, X, Y, m};
  }
  const {X, Y, m} = base;
  ctx.clearRect(0, 0, c.width, c.height);
  ctx.drawImage(base.canvas, 0, 0);
  line(ctx, s, target, X, Y, "#2a7", 2);
  line(ctx, s, measured.map((v, i) => valid[i] ? v : null), X, Y, "#c52", 1.5);
  ctx.strokeStyle = "#888"; ctx.lineWidth = 1; ctx.beginPath();   // invalid stations: crosses on the axis
  const y0 = c.height - m.b - 5;
  for (let i = 0; i < s.length; i++) {
    if (valid[i]) continue;
    const x = X(s[i]);
    ctx.moveTo(x - 2.5, y0 - 2.5); ctx.lineTo(x + 2.5, y0 + 2.5); ctx.moveTo(x - 2.5, y0 + 2.5); ctx.lineTo(x + 2.5, y0 - 2.5);
  }
  ctx.stroke();
}

// The hysteresis plot: the history's lines are drawn once onto an offscreen canvas and only
// the new rows are added each tick; the whole is redrawn only when the axes' ranges grow.
const loopPlot = {base: null, drawn: 0, xr: null, yr: null, X: null, Y: null, lo: [Infinity, Infinity], hi: [-Infinity, -Infinity]};

function grow(i, v) {
  if (v === null || !isFinite(v)) return;
  if (v < loopPlot.lo[i]) loopPlot.lo[i] = v;
  if (v > loopPlot.hi[i]) loopPlot.hi[i] = v;
}

function padded(lo, hi) {
  if (!isFinite(lo)) return [0, 1];
  if (hi - lo < 1e-9) { lo -= 1; hi += 1; }
  const p = (hi - lo) * 0.08;
  return [lo - p, hi + p];
}

function segments(ctx, from, col, X, Y, colour, width) {
  ctx.strokeStyle = colour; ctx.lineWidth = width; ctx.beginPath();
  let pen = false;
  for (let i = Math.max(0, from - 1); i < history.length; i++) {
    const x = history[i][col], y = history[i][3];
    if (x === null || y === null) { pen = false; continue; }
    if (pen) ctx.lineTo(X(x), Y(y)); else ctx.moveTo(X(x), Y(y));
    pen = true;
  }
  ctx.stroke();
}

function hysteresisPlot(t) {
  const c = $("loop"), ctx = c.getContext("2d");
  for (let i = loopPlot.drawn; i < history.length; i++) {
    grow(0, history[i][1]); grow(0, history[i][2]); grow(1, history[i][3]);
  }
  const th = Object.values(info.thresholds || {});
  for (const v of th) { grow(0, v); grow(0, -v); }
  grow(1, 0);
  const xr = padded(loopPlot.lo[0], loopPlot.hi[0]), yr = padded(loopPlot.lo[1], loopPlot.hi[1]);
  // a range that grew: widen it by a quarter at once, so that a ramp redraws the whole rarely
  const inside = (r, o) => o && r[0] >= o[0] && r[1] <= o[1];
  if (!loopPlot.base || !inside(xr, loopPlot.xr) || !inside(yr, loopPlot.yr)) {
    const widen = (r) => { const w = 0.25 * (r[1] - r[0]); return [r[0] - (loopPlot.base ? w : 0), r[1] + (loopPlot.base ? w : 0)]; };
    loopPlot.xr = widen(xr); loopPlot.yr = widen(yr);
    loopPlot.base = loopPlot.base || document.createElement("canvas");
    loopPlot.base.width = c.width; loopPlot.base.height = c.height;
    const b = loopPlot.base.getContext("2d");
    const {X, Y, m} = axes(b, c.width, c.height, loopPlot.xr, loopPlot.yr, "alpha (1/L)", "centre height (L)");
    loopPlot.X = X; loopPlot.Y = Y;
    b.setLineDash([4, 4]); b.strokeStyle = "#888";
    for (const t of th) for (const v of [t, -t]) {
      b.beginPath(); b.moveTo(X(v), m.t); b.lineTo(X(v), c.height - m.b); b.stroke();
    }
    b.setLineDash([]);
    b.strokeStyle = "#bbb"; b.beginPath(); b.moveTo(m.l, Y(0)); b.lineTo(c.width - m.r, Y(0)); b.stroke();
    b.fillStyle = "#25c"; b.fillText("programme", c.width - 130, 20);
    b.fillStyle = "rgb(230,120,30)"; b.fillText("measured", c.width - 60, 20);
    loopPlot.drawn = 0;
  }
  const b = loopPlot.base.getContext("2d");
  segments(b, loopPlot.drawn, 2, loopPlot.X, loopPlot.Y, "rgba(230,120,30,0.8)", 1);
  segments(b, loopPlot.drawn, 1, loopPlot.X, loopPlot.Y, "#25c", 1.5);
  loopPlot.drawn = history.length;
  ctx.clearRect(0, 0, c.width, c.height);
  ctx.drawImage(loopPlot.base, 0, 0);
  if (t && t.alpha_per_L !== null && t.centre_height_L !== null) {   // the tick on view
    ctx.fillStyle = "#d22"; ctx.beginPath();
    ctx.arc(loopPlot.X(t.alpha_per_L), loopPlot.Y(t.centre_height_L), 4, 0, 2 * Math.PI); ctx.fill();
  }
}

// an ImageBitmap's or a VideoFrame's (ImageDecoder's) size
const size = (img) => img.displayWidth ? [img.displayWidth, img.displayHeight] : [img.width, img.height];

function drawVisible(img, t) {
  const c = $("visible"), ctx = c.getContext("2d");
  if (img) {
    const [w, h] = size(img);
    if (c.width !== w || c.height !== h) { c.width = w; c.height = h; }
    ctx.drawImage(img, 0, 0);
  }
  else { ctx.fillStyle = "#333"; ctx.fillRect(0, 0, c.width, c.height); }
  const xy = t.stations.track_xy_px, valid = t.stations.track_valid, lit = t.stations.lit;
  ctx.lineWidth = 9; ctx.strokeStyle = "rgba(255,150,0,0.75)"; ctx.beginPath();  // the lit mask
  for (let i = 1; i < xy.length; i++) {
    if (lit[i] && lit[i - 1] && xy[i][0] !== null && xy[i - 1][0] !== null) {
      ctx.moveTo(xy[i - 1][0], xy[i - 1][1]); ctx.lineTo(xy[i][0], xy[i][1]);
    }
  }
  ctx.stroke();
  ctx.lineWidth = 1; ctx.strokeStyle = "#0cf"; ctx.beginPath();                     // the centreline
  let pen = false;
  for (const p of xy) { if (p[0] === null) { pen = false; continue; } pen ? ctx.lineTo(p[0], p[1]) : ctx.moveTo(p[0], p[1]); pen = true; }
  ctx.stroke();
  for (let i = 0; i < xy.length; i += 10) {                                          // every 10th station
    if (xy[i][0] === null) continue;
    ctx.fillStyle = valid[i] ? "#0f0" : "#f00"; ctx.fillRect(xy[i][0] - 1.5, xy[i][1] - 1.5, 3, 3);
  }
}

function drawThermal(img, t) {
  const c = $("thermal"), ctx = c.getContext("2d");
  if (!img) { ctx.fillStyle = "#333"; ctx.fillRect(0, 0, c.width, c.height); return; }
  const [w, h] = size(img), k = Math.max(1, Math.floor(320 / w));
  if (c.width !== w * k || c.height !== h * k) { c.width = w * k; c.height = h * k; }
  ctx.imageSmoothingEnabled = false; ctx.drawImage(img, 0, 0, c.width, c.height);
  const xy = t.stations.thermal_xy_px || [], valid = t.stations.temp_valid;
  for (let i = 0; i < xy.length; i += 5) {
    if (xy[i][0] === null) continue;
    ctx.fillStyle = valid[i] ? "#0f0" : "#f00";
    ctx.fillRect((xy[i][0] + 0.5) * k - 1, (xy[i][1] + 0.5) * k - 1, 2, 2);
  }
}

function showStatus(st, t) {
  if (t) {  // the tick on view (a recorded session's slider may hold an earlier one)
    st = Object.assign({}, st, {tick: t.tick, t_s: t.t_s, alpha_per_L: t.alpha_per_L,
      alpha_measured_per_L: t.alpha_measured_per_L, centre_height_L: t.centre_height_L, state: t.state,
      segment: t.segment, segment_kind: t.segment_kind, safety: t.safety, compute_ms: t.compute_ms,
      time_left_s: Math.max(0, info.duration_s - (t.t_s || 0))});
  }
  const dark = st.safety && st.safety.dark;
  const rows = [
    ["run", `${st.protocol} (${st.mode})${st.finished ? ": ended, " + (st.exit_status || "") : st.paused ? ": paused" : ""}`],
    ["time", `${(st.t_s ?? 0).toFixed(1)} s, ${(st.time_left_s ?? 0).toFixed(1)} s left at most`],
    ["segment", `${st.segment} (${st.segment_kind})`],
    ["alpha", `${fmtn(st.alpha_per_L)} /L programme, ${fmtn(st.alpha_measured_per_L)} /L measured`],
    ["centre height", `${fmtn(st.centre_height_L, 4)} L (${st.state})`],
    ["safety", dark ? `dark: ${st.safety.reasons.join(", ")}` : "ok"],
    ["tick compute", `${fmtn(st.compute_ms, 2)} ms; late ticks ${st.late_ticks}` +
      (st.frames_dropped != null ? `; camera frames not used ${st.frames_dropped}` : "")],
  ];
  // each value is one text node, written only when its text changed (a change costs a
  // layout)
  const body = $("status").tBodies[0];
  if (body.rows.length !== rows.length) {
    body.textContent = "";
    for (const r of rows) {
      const tr = body.insertRow(), value = document.createTextNode("");
      tr.insertCell().textContent = r[0];
      tr.insertCell().appendChild(value);
    }
  }
  rows.forEach((r, i) => setText(body.rows[i].cells[1].firstChild, r[1]));
  const safety = body.rows[5].cells[1];
  if (safety.classList.contains("bad") !== Boolean(dark)) safety.classList.toggle("bad", Boolean(dark));
  const events = st.transitions || [], list = $("transitions");
  const key = events.length + ":" + (events.length ? events[events.length - 1].t_s : "");
  if (list.dataset.key !== key) {  // the server sends the newest 20
    list.replaceChildren(...events.map((e) => {
      const li = document.createElement("li");
      li.textContent = `${e.event} at t = ${e.t_s} s, alpha = ${e.alpha_per_L} /L`;
      return li;
    }));
    list.dataset.key = key;
  }
  setText($("tick").firstChild, String(st.tick));
  for (const b of ["pause", "resume", "stop"]) {
    const off = st.mode !== "live" || st.finished;
    if ($(b).disabled !== off) $(b).disabled = off;
  }
}
function setText(node, text) { if (node.data !== text) node.data = text; }
const fmtn = (v, d) => v === null || v === undefined ? "–" : v.toFixed(d ?? 3);

// -- the update cycle ---------------------------------------------------------------------
// One request a tick (/api/view), one at a time: the server answers when the loop has a tick
// newer than the one drawn, with the status, the new history rows and, for that tick, its
// arrays and its two frames in one body. A slow browser asks less often (it drops ticks,
// never queues them); a hidden tab asks nothing. The frames are decoded off the main thread
// (createImageBitmap) and everything is drawn once, in the next animation frame.
function parts(buf) {
  const out = [], view = new DataView(buf);
  for (let at = 0; at + 4 <= buf.byteLength;) {
    const n = view.getUint32(at, true);
    out.push(new Uint8Array(buf, at + 4, n)); at += 4 + n;
  }
  return out;
}
const text = new TextDecoder();
const json = (bytes) => JSON.parse(text.decode(bytes));
// A frame's JPEG bytes decoded off the main thread: WebCodecs' ImageDecoder where there is one
// (no Blob: a Blob is registered with the browser process, a round trip a frame), else
// createImageBitmap of a Blob. Either gives something drawImage takes and close() frees.
async function bitmap(bytes, type) {
  if (!bytes || !bytes.length) return null;
  try {
    if (typeof ImageDecoder === "function") {
      const decoder = new ImageDecoder({data: bytes, type});
      try { return (await decoder.decode()).image; } finally { decoder.close(); }
    }
    return await createImageBitmap(new Blob([bytes], {type}));
  } catch (e) {
    return null;
  }
}
const nextFrame = () => new Promise((resolve) => requestAnimationFrame(resolve));
const pause = (ms) => new Promise((resolve) => setTimeout(resolve, ms));

let shownStatus = "", runEnded = null;  // runEnded: the live run's exit status once it ended
async function cycle() {
  let path = `/api/view?after=${drawn.tick}&since=${history.length}&page=${pageId}`;
  if (info.mode === "recorded") {
    const slider = $("slider");
    path += `&tick=${slider.value}`;
  }
  const r = await fetch(q(path), {cache: "no-store"});
  if (!r.ok) throw new Error("/api/view: " + r.status);
  const [stBytes, tickBytes, visBytes, thBytes] = parts(await r.arrayBuffer());
  const st = json(stBytes);
  for (const row of st.history.rows) history.push(row);
  if (info.mode === "recorded") {
    const slider = $("slider");
    slider.max = Math.max(0, st.n_ticks - 1);
    if (follow) slider.value = slider.max;
  }
  let t = drawn.view, fresh = false, vis = null, th = null;
  if (tickBytes && tickBytes.length) {
    t = json(tickBytes);
    [vis, th] = await Promise.all([bitmap(visBytes, "image/jpeg"), bitmap(thBytes, "image/jpeg")]);
    fresh = true;
  }
  const key = JSON.stringify([st.tick, st.paused, st.finished, st.exit_status, st.late_ticks, st.transitions, t && t.tick]);
  if (!fresh && !st.history.rows.length && key === shownStatus) return false;
  await nextFrame();
  if (fresh) {
    drawVisible(vis, t); drawThermal(th, t);
    if (vis) vis.close();
    if (th) th.close();
    const s = info.stations_s;
    profilePlot("temp", s, t.stations.temp_c, t.stations.temp_valid, t.stations.target_temp_c, "T (C)");
    profilePlot("kbar", s, t.stations.kbar_per_L, t.stations.kbar_valid, t.stations.target_kbar_per_L, "kbar (1/L)");
    drawn.view = t; drawn.tick = t.tick; drawn.images += (vis ? 1 : 0);
    document.body.dataset.drawnTick = t.tick;
    document.body.dataset.images = drawn.images;
  }
  if (fresh || st.history.rows.length) hysteresisPlot(t);
  if (fresh || key !== shownStatus) { showStatus(st, t); shownStatus = key; }
  // a live run that ended: this answer carried its last tick (the server takes it before it
  // says the run ended), so there is nothing more to ask for
  if (info.mode === "live" && st.finished) runEnded = st.exit_status || "ended";
  return fresh;
}

// how a live run ended, as the header says it (completed / aborted / failed)
const ENDED = {completed: "the programme finished", aborted: "stopped before the end",
               failed: "the loop stopped on an error or a safety abort"};
function showEnded(status) {
  const reply = $("control-reply");
  reply.textContent = `run ended: ${status}` + (ENDED[status] ? ` (${ENDED[status]})` : "") + "; the view has stopped";
  reply.className = status === "completed" ? "ended" : "ended bad";
}

async function update() {
  let failures = 0;
  while (runEnded === null) {
    if (document.hidden) {  // nothing is asked or drawn for a tab nobody sees
      await new Promise((resolve) => document.addEventListener("visibilitychange", resolve, {once: true}));
      continue;
    }
    let fresh = false;
    try {
      fresh = await cycle();
      if (failures) { $("control-reply").textContent = ""; failures = 0; }
    } catch (e) {
      // no answer: the server is gone (the run's process ended without telling the page) or
      // the network failed; ask again, less and less often
      failures += 1;
      $("control-reply").textContent = `view: no answer from the server (${e.message}); ` +
        (info.mode === "live" ? "the run may have ended; " : "") + "asking again";
      await pause(Math.min(10_000, 1000 * failures));
      continue;
    }
    // live: the server paced the request to the loop; a recorded view (or no tick yet) asks again soon
    if (!fresh && runEnded === null && (info.mode === "recorded" || drawn.view === null)) await pause(100);
  }
  showEnded(runEnded);
}

async function control(name) {
  const reply = $("control-reply");
  try {
    const r = await fetch(q(`/api/control/${name}`), {method: "POST"});
    const body = await r.json();
    if (runEnded === null) reply.textContent = r.ok ? `${name}: ${body.takes_effect}` : `${name} refused: ${body.error}`;
  } catch (e) {
    if (runEnded === null) reply.textContent = `${name}: no answer from the server (${e.message})`;
  }
}

async function start() {
  info = await getJSON("/api/info");
  $("protocol").textContent = info.protocol;
  $("mode").textContent = info.mode;
  if (info.mode === "recorded") {
    $("slider-row").hidden = false;
    $("slider").addEventListener("input", () => { follow = false; });
    $("follow").addEventListener("click", () => { follow = true; });
  }
  for (const b of ["pause", "resume", "stop"]) $(b).addEventListener("click", () => control(b));
  update();
}
start();
