// SMoFinder's page: a thin client of the JSON API under /api (see docs/web-api.md).
// Plain JavaScript, no libraries: stick figures are drawn on 2-D canvases
// through the camera of smofinder/render.py (orthographic, upright, looking
// down by the elevation the server sends, from the side the motion spreads
// widest, following the root), which the user may orbit and zoom.
// The address's hash holds what is shown (motion, range, k, ε, result,
// frame), so a view can be shared, reloaded and reached with Back/Forward.
"use strict";

const $ = (id) => document.getElementById(id);

// A request that gets no answer within this time counts as a server unreachable
// (a test may set window.SMOFINDER_REQUEST_TIMEOUT_MS before the page loads).
const REQUEST_TIMEOUT_MS = window.SMOFINDER_REQUEST_TIMEOUT_MS || 20000;

// An error of a request that never got an answer: the server is stopped, frozen or gone.
class Unreachable extends Error {
  constructor(why) {
    super(`server unreachable (${why})`);
    this.unreachable = true;
  }
}

async function api(path, body) {
  const controller = new AbortController();
  const timer = setTimeout(() => controller.abort(), REQUEST_TIMEOUT_MS);
  const options = body === undefined ? {signal: controller.signal} : {
    method: "POST", headers: {"Content-Type": "application/json"}, body: JSON.stringify(body), signal: controller.signal,
  };
  let response, payload;
  try {
    response = await fetch(path, options);
    payload = await response.json().catch(() => null);
  } catch (e) {
    throw new Unreachable(controller.signal.aborted ? `no answer in ${REQUEST_TIMEOUT_MS / 1000} s` : "no connection");
  } finally {
    clearTimeout(timer);
  }
  noteReachable();
  if (!response.ok || payload === null) {
    throw new Error((payload && payload.error) || `the server answered ${response.status} ${response.statusText}`);
  }
  return payload;
}

// --- the server unreachable: one banner, and a retry of whatever failed -------
const retries = new Map();  // what to do again, by name

// Show the banner for error `e` if the server was unreachable (and keep `again` to retry);
// true when it was, so that the caller does not print the error itself.
function unreachable(e, name, again) {
  if (!e || !e.unreachable) return false;
  retries.set(name, again);
  $("offline-text").textContent = `${e.message[0].toUpperCase()}${e.message.slice(1)} — is smofinder serve still running?`;
  $("offline").hidden = false;
  return true;
}

function noteReachable() {
  if (!retries.size) $("offline").hidden = true;
}

function retryAll() {
  const again = [...retries.values()];
  retries.clear();
  $("offline").hidden = true;
  for (const f of again) f();
}

const COLOURS = {l: "#2864cd", r: "#d23c32", c: "#3c3c3c"};
const DEFAULT_ELEVATION = 12 * Math.PI / 180;  // render.py's ELEVATION, until the server says
const FOOT = /^(l|r)(foot|toes)$|^(left|right).*(foot|toe)|^(l|r)_?(foot|toe|ankle)|_(l|r)_(foot|toe)/i;

// A canvas's size in CSS pixels, its backing store made that size times the
// screen's devicePixelRatio (sharp on HiDPI and 4K screens) and its context
// scaled so that drawing is in CSS pixels.  A canvas outside the page (a
// thumbnail's tile) keeps its size and is drawn at `ratio` device pixels per unit.
function fitCanvas(canvas, ctx, ratio = 1) {
  const w = canvas.clientWidth, h = canvas.clientHeight;
  if (w && h) {
    const dpr = window.devicePixelRatio || 1;
    const pw = Math.round(w * dpr), ph = Math.round(h * dpr);
    if (canvas.width !== pw || canvas.height !== ph) { canvas.width = pw; canvas.height = ph; }
    ctx.setTransform(pw / w, 0, 0, ph / h, 0, 0);
    return {w, h};
  }
  ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
  return {w: canvas.width / ratio, h: canvas.height / ratio};
}

// One canvas showing one motion's stick figure at any of its frames.
class Viewer {
  constructor(canvas, lockBox, interactive = true, ratio = 1) {
    this.canvas = canvas;
    this.lockBox = lockBox;
    this.ctx = canvas.getContext("2d");
    this.ratio = ratio;
    this.data = null;
    this.label = interactive;
    this.resetCamera();
    if (!interactive) return;
    // Mouse, pen or finger: drag to turn (a finger's vertical swipe still scrolls the page).
    let drag = null;
    canvas.addEventListener("pointerdown", (e) => {
      drag = {x: e.clientX, y: e.clientY};
      canvas.setPointerCapture(e.pointerId);
    });
    const end = () => { drag = null; };
    canvas.addEventListener("pointerup", end);
    canvas.addEventListener("pointercancel", end);
    canvas.addEventListener("pointermove", (e) => {
      if (!drag) return;
      this.turn += (e.clientX - drag.x) * 0.01;
      this.elevation = Math.max(-0.2, Math.min(1.4, this.elevation + (e.clientY - drag.y) * 0.01));
      drag = {x: e.clientX, y: e.clientY};
      this.redraw();
    });
    // A finger's sideways swipe is the figure's alone: the browser neither pans nor flings
    // it (a fling still running would swallow the next tap, on Find say, as its stop).
    let touch = null;  // where the touch began
    canvas.addEventListener("touchstart", (e) => { touch = e.touches[0]; }, {passive: true});
    canvas.addEventListener("touchmove", (e) => {
      const t = e.touches[0];
      if (e.cancelable && Math.abs(t.clientX - touch.clientX) > Math.abs(t.clientY - touch.clientY)) e.preventDefault();
    }, {passive: false});
    canvas.addEventListener("wheel", (e) => {
      e.preventDefault();
      this.zoom = Math.max(0.3, Math.min(5, this.zoom * Math.exp(-e.deltaY * 0.001)));
      this.redraw();
    }, {passive: false});
    canvas.addEventListener("dblclick", () => { this.resetCamera(); this.redraw(); });
  }

  resetCamera() {
    this.turn = 0;
    this.elevation = this.data && this.data.elevation !== undefined ? this.data.elevation : DEFAULT_ELEVATION;
    this.zoom = 1;
  }

  clear() {
    this.data = null;
    delete this.canvas.dataset.motion;
    delete this.canvas.dataset.frame;
    this.redraw();
  }

  setData(data) {
    this.data = data;
    if (!this.lockBox || !this.lockBox.checked) this.resetCamera();  // each motion starts from the default camera
    this.pos = Float32Array.from(data.positions);
    this.joints = data.joints.length;
    const n = data.frames.length, J = this.joints, p = this.pos;
    // The camera follows the root on the floor, averaged over about a second.
    const half = Math.max(0, Math.round(data.fps / data.step / 2));
    this.track = new Float32Array(2 * n);
    for (let i = 0; i < n; i++) {
      let sx = 0, sz = 0, c = 0;
      for (let k = Math.max(0, i - half); k <= Math.min(n - 1, i + half); k++) {
        sx += p[k * J * 3]; sz += p[k * J * 3 + 2]; c++;
      }
      this.track[2 * i] = sx / c; this.track[2 * i + 1] = sz / c;
    }
    let top = 0, reach = 0;
    for (let i = 0; i < n; i++) {
      for (let j = 0; j < J; j++) {
        const o = (i * J + j) * 3;
        top = Math.max(top, p[o + 1] - data.ground);
        reach = Math.max(reach, Math.hypot(p[o] - this.track[2 * i], p[o + 2] - this.track[2 * i + 1]));
      }
    }
    this.height = top;
    this.radius = Math.max(top / 2, reach) * 1.05 || 1;
    // The joints drawn as dots take the colour of the bone that ends at them.
    this.jointSide = new Array(J).fill("c");
    data.edges.forEach(([, b], i) => { this.jointSide[b] = data.sides[i]; });
    this.contacts = this.footContacts();
    this.row = 0;
    this.frame = data.frames[0];
    this.redraw();
  }

  // Per loaded frame, the sides ("l", "r") whose foot is on the floor: a foot
  // point near the ground that hardly moves horizontally.
  footContacts() {
    const d = this.data, J = this.joints, p = this.pos, n = d.frames.length;
    const feet = {l: [], r: []};
    d.joints.forEach((name, j) => {
      const m = FOOT.exec(name.replace(/:end$/, ""));
      if (!m) return;
      const side = (m[1] || m[3] || m[5] || m[7] || "").toLowerCase()[0];
      if (side === "l" || side === "r") feet[side].push(j);
    });
    const near = 0.06 * this.height, slow = 0.9 * this.height;  // file units, per second
    const dt = d.step / d.fps;
    const out = [];
    for (let i = 0; i < n; i++) {
      const on = [];
      for (const side of ["l", "r"]) {
        const hit = feet[side].some((j) => {
          const o = (i * J + j) * 3, q = ((i > 0 ? i - 1 : Math.min(n - 1, i + 1)) * J + j) * 3;
          const speed = n > 1 ? Math.hypot(p[o] - p[q], p[o + 2] - p[q + 2]) / dt : 0;
          return p[o + 1] - d.ground < near && speed < slow;
        });
        if (hit) on.push(side);
      }
      out.push(on);
    }
    this.feet = feet;
    return out;
  }

  rowOf(frame) {
    const d = this.data;
    return Math.max(0, Math.min(d.frames.length - 1, Math.round((frame - d.start) / d.step)));
  }

  // Show file frame `frame` (the nearest loaded frame is drawn).
  show(frame) {
    if (!this.data) return;
    this.frame = Math.round(frame);
    this.row = this.rowOf(frame);
    this.canvas.dataset.frame = String(this.frame);
    this.redraw();
  }

  // render.py's camera: orthographic, world y up on screen, looking down by the
  // elevation, scaled so that the figure's reach fits.
  camera() {
    const d = this.data, az = d.azimuth + this.turn, el = this.elevation;
    const forward = [Math.sin(az), 0, Math.cos(az)];
    const right = [-Math.cos(az), 0, Math.sin(az)];
    const up = [Math.sin(el) * forward[0], Math.cos(el), Math.sin(el) * forward[2]];
    const tx = this.track[2 * this.row], tz = this.track[2 * this.row + 1], ty = d.ground + this.height / 2;
    const scale = Math.min(this.w, this.h) / (2.2 * this.radius) * this.zoom;
    return {right, up, scale, tx, ty, tz, cx: this.w / 2, cy: this.h / 2};
  }

  screen(cam, p) {
    const v = [p[0] - cam.tx, p[1] - cam.ty, p[2] - cam.tz];
    return [cam.cx + cam.scale * (v[0] * cam.right[0] + v[2] * cam.right[2]),
            cam.cy - cam.scale * (v[0] * cam.up[0] + v[1] * cam.up[1] + v[2] * cam.up[2])];
  }

  point(j) {
    const o = (this.row * this.joints + j) * 3, p = this.pos;
    return [p[o], p[o + 1], p[o + 2]];
  }

  redraw() {
    const ctx = this.ctx, {w, h} = fitCanvas(this.canvas, ctx, this.ratio);
    this.w = w;
    this.h = h;
    ctx.fillStyle = "#fafaf7";
    ctx.fillRect(0, 0, w, h);
    if (!this.data) return;
    const d = this.data, cam = this.camera();
    this.canvas.dataset.camera = `${this.turn.toFixed(3)} ${this.elevation.toFixed(3)} ${this.zoom.toFixed(3)}`;
    // The floor: a grid at the lowest point the figure reaches, fixed in the world.
    const reach = this.radius * 3, step = Math.pow(10, Math.floor(Math.log10(this.radius * 2 / 3)));
    ctx.strokeStyle = "#cdcdc6";
    ctx.lineWidth = 1;
    ctx.beginPath();
    for (let k = Math.floor((cam.tx - reach) / step); k <= Math.ceil((cam.tx + reach) / step); k++) {
      this.line(ctx, cam, [k * step, d.ground, cam.tz - reach], [k * step, d.ground, cam.tz + reach]);
    }
    for (let k = Math.floor((cam.tz - reach) / step); k <= Math.ceil((cam.tz + reach) / step); k++) {
      this.line(ctx, cam, [cam.tx - reach, d.ground, k * step], [cam.tx + reach, d.ground, k * step]);
    }
    ctx.stroke();
    // Ground contact: a mark on the floor under a foot that stands on it.
    const on = this.label ? this.contacts[this.row] || [] : [];
    this.canvas.dataset.contact = on.join("");
    for (const side of on) {
      for (const j of this.feet[side]) {
        const p = this.point(j), [sx, sy] = this.screen(cam, [p[0], d.ground, p[2]]);
        ctx.fillStyle = side === "l" ? "rgba(40,100,205,0.45)" : "rgba(210,60,50,0.45)";
        ctx.beginPath();
        ctx.ellipse(sx, sy, 7, 3, 0, 0, 2 * Math.PI);
        ctx.fill();
      }
    }
    ctx.lineWidth = this.label ? 3 : 1.5;
    ctx.lineCap = "round";
    d.edges.forEach(([a, b], i) => {
      ctx.strokeStyle = COLOURS[d.sides[i]];
      ctx.beginPath();
      this.line(ctx, cam, this.point(a), this.point(b));
      ctx.stroke();
    });
    if (!this.label) return;  // a thumbnail: bones only
    for (let j = 0; j < this.joints; j++) {
      const [sx, sy] = this.screen(cam, this.point(j));
      ctx.fillStyle = "#fff";
      ctx.beginPath();
      ctx.arc(sx, sy, 2.6, 0, 2 * Math.PI);
      ctx.fill();
      ctx.strokeStyle = COLOURS[this.jointSide[j]];
      ctx.lineWidth = 1.2;
      ctx.stroke();
    }
    if (!this.label) return;
    ctx.fillStyle = "#333";
    ctx.font = "13px system-ui, sans-serif";
    ctx.fillText(`${d.name}  frame ${this.frame}`, 8, 18);
  }

  line(ctx, cam, a, b) {
    const p = this.screen(cam, a), q = this.screen(cam, b);
    ctx.moveTo(p[0], p[1]);
    ctx.lineTo(q[0], q[1]);
  }
}

// --- state ---------------------------------------------------------------
const state = {
  source: null,      // {kind: "motion"|"upload", id, name, data}
  time: 0,           // current frame (file number, fractional) of the query motion
  range: null,       // [start, end] file frames of the query clip
  playing: false,
  results: [],       // the last query's matches, in rank order
  query: null,       // what the last query asked and its answer's header
  queryKey: null,    // the hash of the last query (to reuse its results on Back/Forward)
  expanded: new Set(),  // motion ids whose other passages are shown
  result: null,      // {match, data, window: [start, end], alignment: frames or null}
  uploads: [],       // [{id, name, format, n_frames, fps}]
  wait: null,        // {start, ready}: since when the user waits for a result to play
  lastTick: null,
};
const queryView = new Viewer($("query-view"), $("lock-query-camera"));
const resultView = new Viewer($("result-view"), $("lock-result-camera"));
const positionsCache = new Map();

function first() { return state.source.data.start; }
function last() { return state.source.data.end; }

function setStatus(id, text, kind) {
  $(id).textContent = text;
  $(id).classList.toggle("error", kind === true || kind === "error");
  $(id).classList.toggle("warning", kind === "warning");
}

function sourceField() { return state.source.kind === "motion" ? "motion_id" : "upload_id"; }

// --- the address: what is shown, in the hash --------------------------------
let restoring = false;

function urlParams() {
  const p = new URLSearchParams();
  if (!state.source) return p;
  p.set(state.source.kind === "motion" ? "motion" : "upload", state.source.id);
  if (state.range) { p.set("start", state.range[0]); p.set("end", state.range[1]); }
  // The settings of the results shown, not of the fields: a setting changed while
  // its query runs (or before it is asked) must not be written into their entry.
  const asked = state.query && state.results.length ? state.query.settings : settings();
  p.set("k", asked.k);
  p.set("eps", asked.eps);
  if (!asked.own) p.set("own", "0");
  if (state.result && state.results.length) {
    p.set("result", state.result.match.rank);
    const shift = state.result.window[0] - state.result.match.start;
    if (shift) p.set("shift", shift);
  }
  if (!state.playing) p.set("frame", Math.round(state.time));
  return p;
}

function settings() { return {k: $("k").value, eps: $("epsilon").value, own: $("own-motion").checked}; }

function writeUrl(push) {
  if (restoring) return;
  const hash = "#" + urlParams().toString();
  if (hash === location.hash) return;
  if (push) history.pushState(null, "", hash);
  else history.replaceState(null, "", hash);
}

let frameUrlTimer = null;
function noteFrame() {  // the paused frame goes to the address, at most every 300 ms
  if (restoring || frameUrlTimer) return;
  frameUrlTimer = setTimeout(() => { frameUrlTimer = null; writeUrl(false); }, 300);
}

async function restoreFromUrl() {
  const p = new URLSearchParams(location.hash.slice(1));
  const kind = p.has("motion") ? "motion" : p.has("upload") ? "upload" : null;
  if (!kind) return;
  restoring = true;
  try {
    const id = kind === "motion" ? Number(p.get("motion")) : p.get("upload");
    if (!state.source || state.source.kind !== kind || state.source.id !== id) {
      if (!await openSource(kind, id)) return;
    }
    $("own-motion").checked = p.get("own") !== "0";
    if (p.has("k")) $("k").value = p.get("k");
    if (p.has("eps")) $("epsilon").value = p.get("eps");
    if (p.has("start") && p.has("end")) {
      $("range-start").value = p.get("start");
      $("range-end").value = p.get("end");
      if (!checkRange()) return;
    } else if (state.range) {
      state.range = null;
      $("range-start").value = $("range-end").value = "";
      drawTimeline();
    }
    if (p.has("result") && state.range) {
      const rank = Number(p.get("result"));
      const key = queryKey();
      if (key !== state.queryKey || !state.results.some((r) => r.rank === rank)) await runQuery(rank);
      else if (!state.result || state.result.match.rank !== rank) await selectResult(rank);
      // The result's window as shifted by "previous" / "next" (0: its passage).
      if (state.result && state.result.match.rank === rank) setWindow(Number(p.get("shift")) || 0);
    } else if (state.results.length) {
      clearResults();
    }
    if (p.has("frame")) {
      play(false);
      seek(Number(p.get("frame")));
    }
  } finally {
    restoring = false;
  }
}

// --- motions -------------------------------------------------------------
let filterTimer = null;
async function listMotions() {
  try {
    const q = encodeURIComponent($("filter").value.trim());
    const res = await api(`/api/motions?q=${q}&limit=1000`);
    const list = $("motion-list");
    list.replaceChildren(...res.motions.map((m) => {
      const li = document.createElement("li");
      li.dataset.id = m.id;
      li.dataset.name = m.name;
      li.dataset.frames = m.n_frames;
      const thumb = poseStrip(m.id, m.first_frame, m.first_frame + m.n_frames - 1, motionThumbs);
      const text = document.createElement("span");
      text.className = "text";
      const name = document.createElement("span");
      name.className = "name";
      name.textContent = m.name;
      const desc = document.createElement("span");
      desc.className = "desc";
      desc.textContent = `${m.description || ""} (${m.format === "bvh" ? "BVH, " : m.format === "gltf" ? "glTF, " : m.format === "fbx" ? "FBX, " : ""}${m.seconds.toFixed(1)} s)`;
      text.append(name, desc);
      li.append(thumb, text);
      li.addEventListener("click", () => openSource("motion", m.id, true));
      if (state.source && state.source.kind === "motion" && state.source.id === m.id) li.classList.add("selected");
      return li;
    }));
    $("motion-count").textContent = `${res.total} motion${res.total === 1 ? "" : "s"}`;
    list.dataset.q = $("filter").value.trim();
  } catch (e) {
    $("motion-list").replaceChildren();
    unreachable(e, "motions", listMotions);
    setStatus("motion-count", e.message, true);
  }
}

// Thumbnails: a strip of five poses of a motion (or of one passage of it), drawn
// when it scrolls into view of its list (`observer`).
function thumbObserver(root) {
  const observer = new IntersectionObserver((entries) => {
    for (const entry of entries) {
      if (!entry.isIntersecting) continue;
      observer.unobserve(entry.target);
      drawThumbnail(entry.target).catch(() => {});
    }
  }, {root});
  return observer;
}
const motionThumbs = thumbObserver($("motion-list"));
const resultThumbs = thumbObserver($("results-box"));

// The result rows' strips, kept while the results stay (a list redrawn, e.g. a motion's
// passages shown, reuses them instead of asking the server again).
const resultStrips = new Map();

function poseStrip(motionId, start, end, observer) {
  const key = `${motionId}/${start}/${end}`;
  if (observer === resultThumbs && resultStrips.has(key)) return resultStrips.get(key);
  const thumb = document.createElement("canvas");
  thumb.className = "thumb";
  const dpr = window.devicePixelRatio || 1;
  thumb.width = Math.round(96 * dpr);
  thumb.height = Math.round(32 * dpr);
  Object.assign(thumb.dataset, {motionId, start, end});
  thumb.observer = observer;
  observer.observe(thumb);
  if (observer === resultThumbs) resultStrips.set(key, thumb);
  return thumb;
}

const thumbQueue = [];
let thumbBusy = false;
function drawThumbnail(canvas) {
  return new Promise((resolve, reject) => {
    thumbQueue.push(async () => {
      try {
        if (!canvas.isConnected) {  // a list redrawn meanwhile: drawn when (if) it shows again
          canvas.observer.observe(canvas);
          resolve();
          return;
        }
        const n = 5, {motionId, start, end} = canvas.dataset;
        const step = Math.max(1, Math.min(120, Math.floor((end - start + 1) / n)));
        const data = await api(`/api/motions/${motionId}/positions?start=${start}&end=${end}&step=${step}`);
        const tile = document.createElement("canvas"), ratio = canvas.width / 96;
        tile.width = Math.floor(canvas.width / n);
        tile.height = canvas.height;
        const view = new Viewer(tile, null, false, ratio);
        view.setData(data);
        const ctx = canvas.getContext("2d"), count = Math.min(n, data.frames.length);
        for (let i = 0; i < count; i++) {
          view.show(data.frames[Math.floor(i * data.frames.length / count)]);
          ctx.drawImage(tile, i * tile.width, 0);
        }
        canvas.dataset.poses = String(count);
        resolve();
      } catch (e) {
        reject(e);
      }
    });
    pumpThumbnails();
  });
}

// One thumbnail at a time, and none while the user waits for a query or a result.
function pumpThumbnails() {
  if (thumbBusy || !thumbQueue.length) return;
  if (state.wait) { setTimeout(pumpThumbnails, 300); return; }
  thumbBusy = true;
  thumbQueue.shift()().finally(() => { thumbBusy = false; pumpThumbnails(); });
}

async function positionsOf(kind, id) {
  const key = `${kind}/${id}`;
  if (!positionsCache.has(key)) {
    positionsCache.set(key, api(`/api/${kind === "motion" ? "motions" : "uploads"}/${id}/positions`));
  }
  try {
    return await positionsCache.get(key);
  } catch (e) {
    positionsCache.delete(key);
    throw e;
  }
}

// Open a motion (or upload) as the query's; `push`: a new entry in the history.
async function openSource(kind, id, push) {
  try {
    setStatus("query-status", "loading…");
    const data = await positionsOf(kind, id);
    state.source = {kind, id, name: data.name, data};
    state.range = null;
    clearResults();
    queryView.setData(data);
    $("query-view").dataset.motion = data.name;
    $("query-title").textContent = `${data.name}${data.description ? " — " + data.description : ""} ` +
      `(frames ${data.start}–${data.end}, ${(data.n_frames / data.fps).toFixed(1)} s)` +
      (kind === "upload" ? " — uploaded" : "");
    markSelectedSource();
    $("scrub").min = data.start;
    $("scrub").max = data.end;
    for (const b of ["scrub", "play", "run-query", "step-back", "step-forward"]) $(b).disabled = false;
    $("range-start").value = "";
    $("range-end").value = "";
    seek(data.start);
    setStatus("query-status", "mark a range on the timeline (or I and O)");
    play(true);
    if (push) writeUrl(true);
    return true;
  } catch (e) {
    const gone = unreachable(e, "open", () => openSource(kind, id, push));
    setStatus("query-status", gone ? `${e.message} — retry when it is back` : e.message, true);
    return false;
  }
}

function markSelectedSource() {
  const s = state.source;
  document.querySelectorAll("#motion-list li").forEach((li) =>
    li.classList.toggle("selected", !!s && s.kind === "motion" && Number(li.dataset.id) === s.id));
  document.querySelectorAll("#upload-list li").forEach((li) =>
    li.classList.toggle("selected", !!s && s.kind === "upload" && li.dataset.id === s.id));
}

// --- time ------------------------------------------------------------------
function comparing() { return state.result !== null && state.range !== null; }

function resultFrame(t) {
  const r = state.result, [s, e] = state.range, [w0, w1] = r.window;
  const shifted = w0 !== r.match.start || w1 !== r.match.end;
  if ($("sync").value === "dtw" && r.alignment && !shifted) {
    return r.alignment[Math.max(0, Math.min(r.alignment.length - 1, Math.round(t) - s))];
  }
  return w0 + (e > s ? (t - s) / (e - s) : 0) * (w1 - w0);
}

function seek(t) {
  if (!state.source) return;
  state.time = Math.max(first(), Math.min(last(), t));
  queryView.show(state.time);
  $("scrub").value = Math.round(state.time);
  $("frame-label").textContent = `frame ${Math.round(state.time)} · ${((Math.round(state.time) - 1) / state.source.data.fps).toFixed(2)} s`;
  if (comparing() && resultView.data) resultView.show(resultFrame(state.time));
  drawTimeline();
  drawResultTimeline();
  if (!state.playing) noteFrame();
}

function step(n) {
  if (!state.source) return;
  play(false);
  seek(Math.round(state.time) + n);
}

function play(on) {
  const was = state.playing;
  state.playing = on;
  $("play").textContent = on ? "Pause" : "Play";
  state.lastTick = null;
  if (was && !on) noteFrame();
}

function tick(now) {
  if (state.playing && state.source && state.lastTick !== null) {
    const speed = Number($("speed").value);
    let t = state.time + (now - state.lastTick) / 1000 * state.source.data.fps * speed;
    const [lo, hi] = comparing() ? state.range : [first(), last()];
    if (t > hi || t < lo) t = lo;
    seek(t);
  }
  state.lastTick = now;
  if (state.wait && state.wait.ready) {
    // The result's first frame has been drawn and plays: the wait is over (performance.now(),
    // the clock the request was stamped with: a frame's timestamp may be older than the request).
    const ms = performance.now() - state.wait.start;
    state.wait = null;
    $("wait").dataset.ms = String(Math.round(ms));
    const server = state.query && state.query.elapsed !== undefined ? `, the query ${state.query.elapsed.toFixed(2)} s of it` : "";
    $("wait").textContent = `you waited ${(ms / 1000).toFixed(2)} s${server}`;
    $("spinner").hidden = true;
  }
  requestAnimationFrame(tick);
}

// --- timelines ---------------------------------------------------------------
const NICE = [1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 2000, 5000, 10000, 20000, 50000, 100000];
const NICE_SECONDS = [0.1, 0.2, 0.5, 1, 2, 5, 10, 15, 30, 60, 120, 300, 600, 1800, 3600];

function timelineFrame(x) {
  const c = $("timeline"), rect = c.getBoundingClientRect();
  const u = Math.max(0, Math.min(1, (x - rect.left) / rect.width));
  return Math.round(first() + u * (last() - first()));
}

// Labels along a timeline, each at its tick unless it would run into the one
// before it or off the right end (then it is left out: the tick stays).
function labeller(ctx, width) {
  let right = -Infinity;
  const boxes = [];
  return {
    put(text, px, y) {
      const w = ctx.measureText(text).width, x = Math.min(width - w - 1, px + 2);
      if (x < right + 6) return false;
      ctx.fillText(text, x, y);
      right = x + w;
      boxes.push([Math.round(x), Math.round(x + w)]);
      return true;
    },
    boxes,
  };
}

// The query motion's timeline: frame numbers above, seconds below, the marked
// range, and the current frame.
function drawTimeline() {
  const c = $("timeline"), ctx = c.getContext("2d"), {w: width} = fitCanvas(c, ctx);
  ctx.clearRect(0, 0, width, c.height);
  if (!state.source) return;
  const d = state.source.data, lo = first(), hi = last();
  const x = (f) => (f - lo) / Math.max(1, hi - lo) * width;
  const pxPerFrame = width / Math.max(1, hi - lo);
  ctx.fillStyle = "#e8e8e3";
  ctx.fillRect(0, 14, width, 14);
  if (state.range) {
    ctx.fillStyle = "#7fb0e0";
    ctx.fillRect(x(state.range[0]), 12, Math.max(2, x(state.range[1]) - x(state.range[0])), 18);
  }
  ctx.font = "10px system-ui, sans-serif";
  ctx.fillStyle = "#777";
  ctx.strokeStyle = "#999";
  ctx.lineWidth = 1;
  // Frame ticks: minor at least 6 px apart, labelled at least 60 px apart.
  const minor = NICE.find((n) => n * pxPerFrame >= 6) || NICE[NICE.length - 1];
  const major = NICE.find((n) => n * pxPerFrame >= 60 && n % minor === 0) || NICE[NICE.length - 1];
  const frameLabels = [], above = labeller(ctx, width);
  ctx.beginPath();
  for (let f = Math.ceil(lo / minor) * minor; f <= hi; f += minor) {
    const big = f % major === 0;
    ctx.moveTo(x(f) + 0.5, big ? 6 : 10);
    ctx.lineTo(x(f) + 0.5, 14);
    if (big && above.put(String(f), x(f), 8)) frameLabels.push(f);
  }
  // Second ticks below the bar, labelled.
  const pxPerSecond = pxPerFrame * d.fps;
  const sec = NICE_SECONDS.find((s) => s * pxPerSecond >= 50) || 3600;
  const secondLabels = [], below = labeller(ctx, width);
  const t0 = (lo - 1) / d.fps, t1 = hi / d.fps;
  for (let k = Math.ceil(t0 / sec); k * sec <= t1 + 1e-9; k++) {
    const s = k * sec, px = x(1 + s * d.fps);
    ctx.moveTo(px + 0.5, 28);
    ctx.lineTo(px + 0.5, 34);
    if (below.put(`${+s.toFixed(1)} s`, px, 44)) secondLabels.push(+s.toFixed(1));
  }
  ctx.stroke();
  c.dataset.frameTicks = frameLabels.join(" ");
  c.dataset.secondTicks = secondLabels.join(" ");
  c.dataset.labelBoxes = JSON.stringify([above.boxes, below.boxes]);
  ctx.fillStyle = "#b00020";
  ctx.fillRect(x(state.time) - 1, 10, 2, 22);
}

// The result motion's timeline: where the result passage lies, the window shown, the frame.
function drawResultTimeline() {
  const c = $("result-timeline"), ctx = c.getContext("2d"), {w: width, h: height} = fitCanvas(c, ctx);
  ctx.clearRect(0, 0, width, height);
  const r = state.result;
  if (!r) { delete c.dataset.window; return; }
  const lo = r.data.first_frame, hi = r.data.first_frame + r.data.n_frames - 1;
  const x = (f) => (f - lo) / Math.max(1, hi - lo) * width;
  ctx.fillStyle = "#e8e8e3";
  ctx.fillRect(0, 4, width, 10);
  ctx.fillStyle = "#bcd3ea";
  ctx.fillRect(x(r.match.start), 2, Math.max(2, x(r.match.end) - x(r.match.start)), 14);
  ctx.fillStyle = "#2864cd";
  ctx.fillRect(x(r.window[0]), 6, Math.max(2, x(r.window[1]) - x(r.window[0])), 6);
  if (resultView.data && resultView.frame !== undefined) {
    ctx.fillStyle = "#b00020";
    ctx.fillRect(x(resultView.frame) - 1, 0, 2, height);
  }
  c.dataset.window = `${r.window[0]}-${r.window[1]}`;
}

// A range the user typed: refused as the API refuses it (never clamped).
function checkRange() {
  const a = $("range-start").value.trim(), b = $("range-end").value.trim();
  if (!state.source) return false;
  if (a === "" || b === "") {
    setStatus("query-status", "mark a range first (drag on the timeline, or I and O)", true);
    return false;
  }
  if (!/^-?\d+$/.test(a) || !/^-?\d+$/.test(b)) {
    setStatus("query-status", `frames must be whole numbers, got ${a} to ${b}`, true);
    return false;
  }
  const s = Number(a), e = Number(b), d = state.source.data;
  if (s > e) {
    setStatus("query-status", `frame range ${s}:${e} is reversed`, true);
    return false;
  }
  if (s < d.start || e > d.end) {
    setStatus("query-status", `frame range ${s}:${e} is outside ${d.name}'s frames ${d.start}..${d.end}`, true);
    return false;
  }
  setRange(s, e);
  return true;
}

function setRange(a, b) {
  if (!state.source) return;
  const s = Math.max(first(), Math.min(a, b)), e = Math.min(last(), Math.max(a, b));
  const changed = !state.range || state.range[0] !== s || state.range[1] !== e;
  state.range = [s, e];
  $("range-start").value = s;
  $("range-end").value = e;
  setStatus("query-status", `query: frames ${s}–${e} (${((e - s + 1) / state.source.data.fps).toFixed(2)} s)`);
  drawTimeline();
  // A new range replaces the address's (the same range checked again before a query must not:
  // the address is still that of the results shown, a setting changed since not in it).
  if (changed) writeUrl(false);
}

function markStart() {
  if (state.source) setRange(Math.round(state.time), state.range ? state.range[1] : last());
}

function markEnd() {
  if (state.source) setRange(state.range ? state.range[0] : first(), Math.round(state.time));
}

// Mouse, pen or finger (pointer events; the timeline takes touches, the page does not scroll on it).
(function timelineEvents() {
  const c = $("timeline");
  let down = null;
  c.addEventListener("pointerdown", (e) => {
    if (!state.source) return;
    down = {x: e.clientX, frame: timelineFrame(e.clientX)};
    c.setPointerCapture(e.pointerId);
  });
  c.addEventListener("pointermove", (e) => {
    if (down && Math.abs(e.clientX - down.x) > 3) setRange(down.frame, timelineFrame(e.clientX));
  });
  c.addEventListener("pointerup", (e) => {
    if (!down) return;
    if (Math.abs(e.clientX - down.x) <= 3) seek(down.frame);
    else { setRange(down.frame, timelineFrame(e.clientX)); seek(state.range[0]); }
    down = null;
  });
  c.addEventListener("pointercancel", () => { down = null; });
})();

// --- query and results -----------------------------------------------------
function numberField(id, name, lo, hi, whole) {
  const text = $(id).value.trim();
  const want = `${whole ? "a whole number" : "a number"} within ${lo}..${hi}`;
  if (text === "") throw new Error(`${name} is empty: give ${want}`);
  const v = Number(text);
  if (!Number.isFinite(v) || (whole && !Number.isInteger(v))) throw new Error(`${name} must be ${want}, got ${text}`);
  if (v < lo || v > hi) throw new Error(`${name} must be within ${lo}..${hi}, got ${text}`);
  return v;
}

// What a query asks, as one string: ``asked`` the settings (by default the fields').
function queryKey(asked = settings()) {
  if (!state.source || !state.range) return null;
  return [state.source.kind, state.source.id, state.range[0], state.range[1], asked.k, asked.eps, asked.own].join("/");
}

function clearResults() {
  resultStrips.clear();
  state.results = [];
  state.query = null;
  state.queryKey = null;
  state.result = null;
  state.expanded.clear();
  renderResults();
  resultView.clear();
  drawResultTimeline();
  $("prev-n").disabled = $("next-n").disabled = true;
  $("export-button").disabled = !state.source;
  $("result-title").textContent = "Run a query, then click a result";
}

// Run the query of the marked range; `rank`: the result to show (default: the first row).
async function runQuery(rank) {
  if (!state.source) return;
  const asked = performance.now();
  let k, epsilon;
  try {
    if (!checkRange()) { clearResults(); return; }
    k = numberField("k", "k", 1, 100, true);
    epsilon = numberField("epsilon", "ε", 0, 10, false);
  } catch (err) {
    clearResults();
    setStatus("query-status", err.message, true);
    return;
  }
  const asking = settings();
  const body = {start: state.range[0], end: state.range[1], k, epsilon};
  body[sourceField()] = state.source.id;
  // without its own motion, the server's k results are all of other motions (not fewer than k)
  if (!asking.own && state.source.kind === "motion") body.exclude_motion = true;
  setStatus("query-status", "searching…");
  $("wait").textContent = "";
  $("spinner").hidden = false;
  $("run-query").disabled = true;
  try {
    const res = await api("/api/query", body);
    resultStrips.clear();
    state.results = res.results;
    state.query = {...res.query, elapsed: res.elapsed, settings: asking, source: {kind: state.source.kind, id: state.source.id}};
    state.queryKey = queryKey(asking);
    state.expanded.clear();
    state.result = null;
    renderResults();
    setStatus("query-status", `${res.results.length} passage${res.results.length === 1 ? "" : "s"} in ${res.elapsed.toFixed(2)} s`);
    // Open on the best result that is not the clip itself (which stays listed, marked).
    const rows = displayedRows(), other = rows.find((row) => !isClipItself(row.r));
    const target = rank !== undefined && state.results.some((r) => r.rank === rank) ? rank
                 : other ? other.r.rank : rows.length ? rows[0].r.rank : null;
    if (target !== null) {
      state.wait = {start: asked, ready: false};
      await selectResult(target);
    } else {
      state.wait = null;
      $("spinner").hidden = true;
    }
    if (rank === undefined) writeUrl(true);
  } catch (err) {
    clearResults();  // a failed query leaves no results of an earlier one
    state.wait = null;
    $("spinner").hidden = true;
    const gone = unreachable(err, "query", () => runQuery(rank));
    setStatus("query-status", gone ? `${err.message} — retry when it is back` : `query failed: ${err.message}`, true);
  } finally {
    $("run-query").disabled = false;
  }
}

// Whether result `r` is the query's own passage (of its motion, covering at least
// half of the marked range): found at distance 0, it tells nothing new.
function isClipItself(r) {
  const s = state.query && state.query.source;
  if (!s || s.kind !== "motion" || r.motion_id !== s.id || state.query.start === undefined) return false;
  const a = state.query.start, b = state.query.end;
  const overlap = Math.min(b, r.end) - Math.max(a, r.start) + 1;
  return overlap >= (b - a + 1) / 2;
}

// The rows shown: one per motion (its best passage; the others when expanded),
// or every passage; the query's own motion left out if the user says so (the
// server leaves it out too, and the switch asks again, so that k others come).
function displayedRows() {
  let rs = state.results;
  if (!$("own-motion").checked && state.source && state.source.kind === "motion") {
    rs = rs.filter((r) => r.motion_id !== state.source.id);
  }
  if (!$("group-results").checked) return rs.map((r) => ({r, sub: false, more: 0}));
  const groups = new Map();
  for (const r of rs) {
    if (!groups.has(r.motion_id)) groups.set(r.motion_id, []);
    groups.get(r.motion_id).push(r);
  }
  const rows = [];
  for (const [id, list] of groups) {
    rows.push({r: list[0], sub: false, more: list.length - 1});
    if (state.expanded.has(id)) list.slice(1).forEach((r) => rows.push({r, sub: true, more: 0}));
  }
  return rows;
}

function renderResults() {
  preview.hide();
  const rows = displayedRows();
  $("results").tBodies[0].replaceChildren(...rows.map(({r, sub, more}) => {
    const tr = document.createElement("tr");
    tr.dataset.rank = r.rank;
    tr.dataset.motion = r.motion;
    tr.dataset.motionId = r.motion_id;
    tr.dataset.start = r.start;
    tr.dataset.end = r.end;
    if (sub) tr.className = "sub";
    const toggle = document.createElement("td");
    toggle.className = "toggle";
    if (more) {
      const b = document.createElement("button");
      b.type = "button";
      const open = state.expanded.has(r.motion_id);
      b.textContent = open ? "▾" : `▸ +${more}`;
      b.title = open ? "hide this motion's other passages" : `show this motion's ${more} other passage${more === 1 ? "" : "s"}`;
      b.className = "expand";
      b.addEventListener("click", (e) => {
        e.stopPropagation();
        if (open) state.expanded.delete(r.motion_id); else state.expanded.add(r.motion_id);
        renderResults();
      });
      toggle.append(b);
    }
    tr.append(toggle);
    const cells = [r.rank, r.motion, r.description || "", `${r.start}–${r.end}`,
                   `${r.seconds[0].toFixed(2)}–${r.seconds[1].toFixed(2)}`, r.distance.toFixed(4)];
    cells.forEach((v, k) => {
      const td = document.createElement("td");
      td.textContent = v;
      if (k === 0 || k === 5) td.className = "num";
      if (k === 4) td.className = "seconds";
      if (k === 1) {  // the motion: its name over five poses of the passage
        td.className = "motion";
        td.replaceChildren(poseStrip(r.motion_id, r.start, r.end, resultThumbs), document.createElement("br"), v);
        if (isClipItself(r)) {
          const tag = document.createElement("span");
          tag.className = "tag self";
          tag.textContent = "the clip itself";
          tag.title = "the query's own passage: listed, but the page opens on the best other result";
          td.append(tag);
          tr.classList.add("self");
        }
      }
      tr.append(td);
    });
    // Where the passage lies in its motion.
    const where = document.createElement("td"), mini = document.createElement("div"), bar = document.createElement("span");
    mini.className = "mini";
    const [lo, hi] = r.motion_frames || [1, r.end];
    const span = Math.max(1, hi - lo + 1);
    bar.style.left = `${(100 * (r.start - lo) / span).toFixed(2)}%`;
    bar.style.width = `${(100 * (r.end - r.start + 1) / span).toFixed(2)}%`;
    mini.title = `frames ${r.start}–${r.end} of ${lo}–${hi}`;
    mini.append(bar);
    where.append(mini);
    tr.append(where);
    tr.addEventListener("click", () => selectResult(r.rank, true));
    tr.addEventListener("pointerenter", (e) => { if (e.pointerType === "mouse") preview.show(r, tr); });  // not a tap
    tr.addEventListener("pointerleave", () => preview.hide());
    return tr;
  }));
  const shown = new Set(rows.map((row) => row.r.motion_id)).size;
  $("results-count").textContent = state.results.length
    ? `${rows.length} row${rows.length === 1 ? "" : "s"}, ${shown} motion${shown === 1 ? "" : "s"} (of ${state.results.length} passages)` : "";
  $("export-button").disabled = !state.source;
  markSelectedRow();
}

// A hover preview: the passage of the result row under the mouse plays in a small
// figure above the row, after a moment (a row merely crossed fetches nothing).
const preview = {
  canvas: $("preview"), view: new Viewer($("preview"), null, false), timer: null, anim: null, token: 0,
  show(r, tr) {
    this.hide();
    const mine = this.token;
    this.timer = setTimeout(async () => {
      try {
        const step = Math.max(1, Math.round((r.end - r.start + 1) / 90));
        const data = await api(`/api/motions/${r.motion_id}/positions?start=${r.start}&end=${r.end}&step=${step}`);
        if (mine !== this.token) return;
        const c = this.canvas, box = tr.getBoundingClientRect();
        c.hidden = false;
        c.style.left = `${Math.max(4, Math.min(innerWidth - c.offsetWidth - 4, box.left + box.width * 0.4))}px`;
        c.style.top = `${box.top > c.offsetHeight + 8 ? box.top - c.offsetHeight - 4 : box.bottom + 4}px`;
        this.view.setData(data);
        c.dataset.motion = r.motion;
        c.dataset.rank = r.rank;
        let i = 0;
        const next = () => { this.view.show(data.frames[i++ % data.frames.length]); };
        next();
        this.anim = setInterval(next, 1000 * data.step / data.fps);
      } catch (e) { /* no preview, nothing else lost */ }
    }, 250);
  },
  hide() {
    this.token++;
    clearTimeout(this.timer);
    clearInterval(this.anim);
    this.canvas.hidden = true;
    delete this.canvas.dataset.motion;
    delete this.canvas.dataset.rank;
  },
};

function markSelectedRow() {
  const rank = state.result ? state.result.match.rank : null;
  for (const tr of $("results").tBodies[0].rows) {
    const on = Number(tr.dataset.rank) === rank;
    tr.classList.toggle("selected", on);
    if (on) tr.scrollIntoView({block: "nearest"});
  }
}

// Show result `rank` beside the clip; `push`: a new entry in the history.
async function selectResult(rank, push) {
  const match = state.results.find((r) => r.rank === rank);
  if (!match) return;
  const query = {start: state.range[0], end: state.range[1]};
  query[sourceField()] = state.source.id;
  if (!state.wait) state.wait = {start: performance.now(), ready: false};
  $("spinner").hidden = false;
  try {
    const [data, aligned] = await Promise.all([
      positionsOf("motion", match.motion_id),
      api("/api/align", {...query, result: {motion_id: match.motion_id, start: match.start, end: match.end}}),
    ]);
    state.result = {match, data, window: [match.start, match.end], alignment: aligned.result_frames};
    resultView.setData(data);
    $("result-view").dataset.motion = match.motion;
    markSelectedRow();
    $("prev-n").disabled = $("next-n").disabled = false;
    showResultTitle();
    seek(state.range[0]);
    play(true);
    state.wait.ready = true;
    if (push) writeUrl(true);
  } catch (e) {
    state.wait = null;
    $("spinner").hidden = true;
    const gone = unreachable(e, "result", () => selectResult(rank, push));
    setStatus("query-status", gone ? `${e.message} — retry when it is back` : e.message, true);
  }
}

function nextResult(direction) {
  const rows = displayedRows();
  if (!rows.length) return;
  const at = state.result ? rows.findIndex((row) => row.r.rank === state.result.match.rank) : -1;
  const i = at < 0 ? 0 : Math.max(0, Math.min(rows.length - 1, at + direction));
  if (i !== at) selectResult(rows[i].r.rank, true);
}

function showResultTitle() {
  const r = state.result, [w0, w1] = r.window, m = r.match;
  const offset = w0 - m.start;
  $("result-title").textContent = `#${m.rank} ${m.motion}${m.description ? " — " + m.description : ""}: ` +
    `frames ${w0}–${w1}${offset ? ` (${offset > 0 ? "+" : ""}${offset})` : ""}, distance ${m.distance.toFixed(4)}`;
}

// Show the result's window `shift` frames from its passage (kept within its motion).
function setWindow(shift) {
  const r = state.result;
  const lo = r.data.start, hi = r.data.end, length = r.match.end - r.match.start;
  const w0 = Math.max(lo, Math.min(hi - length, r.match.start + shift));
  if (w0 === r.window[0]) return;
  r.window = [w0, w0 + length];
  showResultTitle();
  seek(state.range[0]);
}

function shiftResult(direction) {
  const r = state.result;
  if (!r) return;
  const n = Math.max(1, Math.round(Number($("nav-n").value) || 200));
  setWindow(r.window[0] - r.match.start + direction * n);
  writeUrl(true);
}

// --- export ------------------------------------------------------------------
function download(name, text, type) {
  const a = document.createElement("a");
  a.href = URL.createObjectURL(new Blob([text], {type}));
  a.download = name;
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(a.href), 2000);
}

function exportName(ext) {
  const q = state.query;
  return `smofinder-${q.name}-${q.start}-${q.end}.${ext}`;
}

const CSV_COLUMNS = ["rank", "motion", "motion_id", "description", "start", "end", "seconds_start", "seconds_end", "distance", "fps"];

function csvCell(v) {
  // a text cell that a spreadsheet would run as a formula (= + - @, a tab or a CR first) gets a ' first
  // (OWASP's rule, as the server's csv_bytes does); numbers are written as they are
  let s = String(v);
  if (typeof v === "string" && /^[=+\-@\t\r]/.test(s)) s = "'" + s;
  return /[",\n\r]/.test(s) || /^'/.test(s) ? `"${s.replace(/"/g, '""')}"` : s;
}

function exportRows() {  // what the table shows, flat, without the server's file paths
  const own = !$("own-motion").checked && state.source.kind === "motion";
  return state.results.filter((r) => !own || r.motion_id !== state.source.id)
    .map(({path, ...rest}) => rest);  // eslint-disable-line no-unused-vars
}

function exportCsv() {
  const lines = [CSV_COLUMNS.join(",")];
  for (const r of exportRows()) {
    const row = {...r, seconds_start: r.seconds[0], seconds_end: r.seconds[1]};
    lines.push(CSV_COLUMNS.map((c) => csvCell(row[c] ?? "")).join(","));
  }
  download(exportName("csv"), lines.join("\n") + "\n", "text/csv");
}

function exportJson() {
  const {source, settings: asked, ...query} = state.query;  // eslint-disable-line no-unused-vars
  download(exportName("json"), JSON.stringify({query, results: exportRows()}, null, 2) + "\n", "application/json");
}

function exportLinks(p, what, owner, start, end) {
  p.querySelector(".what").textContent = what;
  for (const format of ["bvh", "amc", "asf"]) {
    const a = p.querySelector(`.${format}`);
    const q = new URLSearchParams(owner);
    q.set("start", start);
    q.set("end", end);
    q.set("format", format);
    a.href = `/api/export?${q}`;
  }
}

function openExport() {
  if (!state.source) return;
  const s = state.source, [a, b] = state.range || [first(), last()];
  $("export-csv").disabled = $("export-json").disabled = !state.query;
  if ($("export-clip")) {  // the files of GET /api/export
    exportLinks($("export-clip"), `${s.name} ${a}–${b}`, s.kind === "motion" ? {motion_id: s.id} : {upload: s.id}, a, b);
    const r = state.result;
    $("export-result").hidden = !r;
    if (r) exportLinks($("export-result"), `#${r.match.rank} ${r.match.motion} ${r.window[0]}–${r.window[1]}`,
                       {motion_id: r.match.motion_id}, r.window[0], r.window[1]);
  }
  $("export-dialog").showModal();
}

// --- uploads -----------------------------------------------------------------
// The bytes of a file as base64 (a glTF or GLB upload), in slices small enough for String.fromCharCode.
async function base64Of(file) {
  const bytes = new Uint8Array(await file.arrayBuffer());
  let text = "";
  for (let i = 0; i < bytes.length; i += 0x8000) text += String.fromCharCode(...bytes.subarray(i, i + 0x8000));
  return btoa(text);
}

// What a file's first bytes say it is not, in the words the server would use; "" when it may be right.
async function wrongFile(file, kind) {
  const head = new Uint8Array(await file.slice(0, 4096).arrayBuffer());
  const stem = file.name.replace(/\.[^.]*$/, "");
  if (kind === "fbx") {
    const text = new TextDecoder().decode(head);
    if (text.startsWith("Kaydara FBX Binary") || /^\s*;/.test(text)) return "";
    return `upload refused: ${stem}: not an FBX file (a binary FBX begins with "Kaydara FBX Binary", an ASCII one with ";")`;
  }
  if (kind === "glb" || kind === "gltf") {
    const text = new TextDecoder().decode(head);
    if (text.startsWith("glTF") || /^\s*\{/.test(text.replace(/^\uFEFF/, ""))) return "";
    return `upload refused: ${stem}: not a glTF or GLB file (a GLB begins with the bytes "glTF", a .gltf with "{")`;
  }
  if (head.includes(0)) return `upload refused: ${stem}: binary data, not a${kind === "bvh" ? " BVH" : "n AMC"} text file`;
  const text = new TextDecoder().decode(head).replace(/^\uFEFF/, "").trimStart();
  if (kind === "bvh" && !/^HIERARCHY\b/i.test(text)) {
    return `upload refused: ${stem}:1: not a BVH file: it does not start with HIERARCHY`;
  }
  return "";
}

function megabytes(n) { return `${(n / (1 << 20)).toFixed(n < 10 << 20 ? 2 : 1)} MB`; }

// The bytes an upload sends (its JSON body), without reading the files: text as is
// (at least; a non-ASCII character takes more), a glTF or GLB in base64.
function uploadBytes(file, kind, others) {
  const motion = kind === "glb" || kind === "gltf" || kind === "fbx" ? Math.ceil(file.size / 3) * 4 : file.size;
  return others.reduce((n, f) => n + (f ? f.size : 0), motion);
}

let uploading = null, uploadCancelled = false;  // the XMLHttpRequest under way; the user said stop

// POST `body` (a Blob of JSON) to /api/uploads with its progress shown; the answer, or an error.
function sendUpload(body) {
  return new Promise((resolve, reject) => {
    const xhr = new XMLHttpRequest();
    uploading = xhr;
    xhr.open("POST", "/api/uploads");
    xhr.setRequestHeader("Content-Type", "application/json");
    xhr.responseType = "json";
    xhr.timeout = 2 * REQUEST_TIMEOUT_MS + body.size / 500;  // sending (the server waits a second per MB), then reading
    xhr.upload.onprogress = (e) => {
      if (!e.lengthComputable) return;
      $("upload-progress").max = e.total;
      $("upload-progress").value = e.loaded;
      setStatus("upload-status", e.loaded < e.total ? `uploading ${Math.floor(100 * e.loaded / e.total)}% of ${megabytes(e.total)}…`
                                                     : "sent: the server reads the file…");
    };
    xhr.onload = () => {
      const payload = xhr.response;
      if (xhr.status >= 200 && xhr.status < 300 && payload) resolve(payload);
      else reject(new Error((payload && payload.error) || `the server answered ${xhr.status} ${xhr.statusText}`));
    };
    xhr.onerror = () => reject(new Unreachable("no connection"));
    xhr.ontimeout = () => reject(new Unreachable(`no answer in ${Math.round(xhr.timeout / 1000)} s`));
    xhr.onabort = () => reject(Object.assign(new Error("upload cancelled"), {cancelled: true}));
    xhr.send(body);
  });
}

function uploadBusy(on) {
  $("upload-button").disabled = on;
  $("upload-cancel").hidden = !on;
  $("upload-progress").hidden = !on;
  if (on) $("upload-progress").removeAttribute("value");  // indeterminate while the files are read
}

async function upload() {
  const file = $("upload-motion").files[0], asf = $("upload-asf").files[0], mapping = $("upload-mapping").files[0];
  const lower = file ? file.name.toLowerCase() : "";
  const kind = lower.endsWith(".bvh") ? "bvh" : lower.endsWith(".gltf") ? "gltf" : lower.endsWith(".glb") ? "glb"
             : lower.endsWith(".fbx") ? "fbx" : "amc";
  const isBvh = kind === "bvh", isBinary = kind === "gltf" || kind === "glb" || kind === "fbx";  // sent in base64
  if (!file || (!isBvh && !isBinary && !asf)) {
    setStatus("upload-status", "choose a BVH, glTF, GLB or FBX file, or an AMC file and its ASF skeleton", true);
    return;
  }
  // Checked here before anything is sent: what the file is, and its size against the server's limit.
  const wrong = await wrongFile(file, kind);
  if (wrong) { setStatus("upload-status", wrong, true); return; }
  const bytes = uploadBytes(file, kind, [isBvh || isBinary ? mapping : asf]);
  if (state.maxBody && bytes > state.maxBody) {
    setStatus("upload-status", `upload refused before sending: ${file.name} makes a request of ${megabytes(bytes)}` +
              `${isBinary ? " (in base64)" : ""}; this server takes at most ${megabytes(state.maxBody)} in one request ` +
              `(whoever runs it can raise that with smofinder serve --max-upload-mb)`, true);
    return;
  }
  uploadBusy(true);
  uploadCancelled = false;
  setStatus("upload-status", "reading the file…");
  try {
    const fields = isBvh ? {name: file.name, bvh: await file.text()}
                 : isBinary ? {name: file.name, [kind === "fbx" ? "fbx" : "gltf"]: await base64Of(file)}
                 : {name: file.name, amc: await file.text(), asf: await asf.text(), asf_name: asf.name};
    if ((isBvh || isBinary) && mapping) Object.assign(fields, {mapping: await mapping.text(), mapping_name: mapping.name});
    if (uploadCancelled) throw Object.assign(new Error("upload cancelled"), {cancelled: true});
    const body = new Blob([JSON.stringify(fields)], {type: "application/json"});
    if (state.maxBody && body.size > state.maxBody) {
      throw new Error(`upload refused before sending: the request would have ${megabytes(body.size)}; this server ` +
                      `takes at most ${megabytes(state.maxBody)} in one request`);
    }
    const res = await sendUpload(body);
    const note = res.warnings && res.warnings.length ? ` — ${res.warnings.join("; ")}` : "";
    setStatus("upload-status", `${res.name}: ${res.n_frames} frames${note}`, note ? "warning" : undefined);
    state.uploads = [res, ...state.uploads.filter((u) => u.id !== res.id)];
    renderUploads();
    await openSource("upload", res.id, true);
  } catch (e) {
    setStatus("upload-status", e.message, !e.cancelled);
  } finally {
    uploading = null;
    uploadBusy(false);
  }
}

function cancelUpload() {
  uploadCancelled = true;  // while the files are read
  if (uploading) uploading.abort();
}

function renderUploads() {
  $("upload-list").replaceChildren(...state.uploads.map((u) => {
    const li = document.createElement("li");
    li.dataset.id = u.id;
    li.dataset.name = u.name;
    const name = document.createElement("span");
    name.className = "name";
    name.textContent = u.name;
    const tag = document.createElement("span");
    tag.className = "tag";
    tag.textContent = "uploaded";
    const desc = document.createElement("span");
    desc.className = "hint";
    desc.textContent = ` ${u.format.toUpperCase()}, ${u.n_frames} frames`;
    li.append(name, tag, desc);
    li.addEventListener("click", () => openSource("upload", u.id, true));
    return li;
  }));
  markSelectedSource();
}

// --- index -------------------------------------------------------------------
let wasBuilding = false;
async function refreshIndex() {
  try {
    const res = await api("/api/index");
    const s = res.stats, b = res.build;
    state.maxBody = res.max_body || null;
    $("upload-limit").textContent = state.maxBody ? `this server takes files up to about ${megabytes(state.maxBody)}` : "";
    $("index-stats").textContent = s ? `${s.motions} motions, ${s.frames} frames, ${s.landmarks} landmarks (generation ${s.generation})`
                                     : "no index yet: build one below";
    $("index-info").textContent = `Builds read only the server's library root and the folders below it ` +
      `(name one relative to it; "." is the root). Start the server with ` +
      `smofinder serve --library DIR for another; by default it is the folder the index was built from.`;
    const running = b.state === "running";
    $("build-button").disabled = running;
    $("build-progress").max = Math.max(1, b.total);
    $("build-progress").value = b.done;
    setStatus("build-status", b.message + (b.failures.length ? ` — ${b.failures.slice(0, 3).join("; ")}` : ""), b.state === "failed");
    if (wasBuilding && !running) {
      positionsCache.clear();
      listMotions();
    }
    wasBuilding = running;
    if (running) setTimeout(refreshIndex, 500);
  } catch (e) {
    unreachable(e, "index", refreshIndex);
    setStatus("build-status", e.message, true);
  }
}

async function build() {
  try {
    await api("/api/index", {folder: $("build-folder").value.trim() || ".", mode: $("build-mode").value});
    wasBuilding = true;
    refreshIndex();
  } catch (e) {
    setStatus("build-status", e.message, true);
  }
}

async function listFolders() {
  try {
    const res = await api("/api/folders");
    $("folder-list").replaceChildren(...res.folders.map((f) => {
      const o = document.createElement("option");
      o.value = f;
      return o;
    }));
  } catch (e) { /* the build form still takes a typed folder */ }
}

// --- the link ------------------------------------------------------------------
// The address of what is shown, the current frame too (also while playing), to the clipboard.
async function copyLink() {
  const p = urlParams();
  if (state.source) p.set("frame", Math.round(state.time));
  const link = `${location.origin}${location.pathname}${p.toString() ? "#" + p : ""}`;
  let copied = false;
  try {
    await navigator.clipboard.writeText(link);
    copied = true;
  } catch (e) {  // no clipboard API (not a secure context): the old way, through a selected text box
    const box = document.createElement("textarea");
    box.value = link;
    document.body.append(box);
    box.select();
    try { copied = document.execCommand("copy"); } catch (e2) { copied = false; }
    box.remove();
  }
  $("copy-link").dataset.link = link;
  $("copy-status").textContent = copied ? "link copied" : `copy this link: ${link}`;
  setTimeout(() => { if ($("copy-link").dataset.link === link) $("copy-status").textContent = ""; }, 4000);
}

// --- keys ----------------------------------------------------------------------
function toggleKeys() {
  const d = $("keys-dialog");
  if (d.open) d.close(); else d.showModal();
}

document.addEventListener("keydown", (e) => {
  if (e.ctrlKey || e.metaKey || e.altKey) return;
  const t = e.target, tag = t.tagName;
  const typing = (tag === "INPUT" && !["checkbox", "button", "range"].includes(t.type)) || tag === "TEXTAREA" || tag === "SELECT";
  if (typing) {
    if (e.key === "Enter" && t.closest("#query-panel")) { e.preventDefault(); runQuery(); }
    return;
  }
  if (document.querySelector("dialog[open]")) {
    if (e.key === "?") { e.preventDefault(); toggleKeys(); }
    return;
  }
  // Enter is a focused button's own; Space is play/pause everywhere outside a dialog (the focus
  // a closed dialog gives back may be left on one of its buttons).
  if ((tag === "BUTTON" || tag === "A") && e.key === "Enter") return;
  switch (e.key) {
    case " ": e.preventDefault(); if (state.source) play(!state.playing); break;
    case "ArrowLeft": case "ArrowRight":
      e.preventDefault(); step((e.key === "ArrowLeft" ? -1 : 1) * (e.shiftKey ? 10 : 1)); break;
    case "i": case "I": case "[": markStart(); break;
    case "o": case "O": case "]": markEnd(); break;
    case "Enter": e.preventDefault(); runQuery(); break;
    case "n": case "N": nextResult(1); break;
    case "p": case "P": nextResult(-1); break;
    case "?": e.preventDefault(); toggleKeys(); break;
    default: return;
  }
});

// A control clicked with the mouse gives the focus back, so that the keys work at once.
document.addEventListener("click", (e) => {
  const c = e.target.closest && e.target.closest("button, input[type=checkbox], input[type=range]");
  if (c && e.detail > 0) c.blur();
});

// --- wiring ------------------------------------------------------------------
$("filter").addEventListener("input", () => { clearTimeout(filterTimer); filterTimer = setTimeout(listMotions, 150); });
$("play").addEventListener("click", () => play(!state.playing));
$("step-back").addEventListener("click", () => step(-1));
$("step-forward").addEventListener("click", () => step(1));
$("scrub").addEventListener("input", () => { play(false); seek(Number($("scrub").value)); });
$("speed").addEventListener("change", () => $("speed").blur());
$("mark-start").addEventListener("click", markStart);
$("mark-end").addEventListener("click", markEnd);
$("range-start").addEventListener("change", () => { if ($("range-end").value) checkRange(); });
$("range-end").addEventListener("change", () => { if ($("range-start").value) checkRange(); });
$("run-query").addEventListener("click", () => runQuery());
$("prev-n").addEventListener("click", () => shiftResult(-1));
$("next-n").addEventListener("click", () => shiftResult(1));
$("sync").addEventListener("change", () => { $("sync").blur(); seek(state.time); });
$("group-results").addEventListener("change", renderResults);
$("own-motion").addEventListener("change", () => {
  if (state.query) runQuery();
  else { renderResults(); writeUrl(false); }
});
$("copy-link").addEventListener("click", copyLink);
$("upload-cancel").addEventListener("click", cancelUpload);
$("retry").addEventListener("click", retryAll);
$("export-button").addEventListener("click", openExport);
$("export-csv").addEventListener("click", exportCsv);
$("export-json").addEventListener("click", exportJson);
$("show-keys").addEventListener("click", toggleKeys);
$("upload-button").addEventListener("click", upload);
$("build-button").addEventListener("click", build);
// A new window size (or a window moved to a screen of another pixel ratio): everything redrawn to fit.
window.addEventListener("resize", () => { drawTimeline(); drawResultTimeline(); queryView.redraw(); resultView.redraw(); });
// Restores one at a time, each of the address of its moment; one that a later
// Back/Forward makes stale is skipped.
let restores = Promise.resolve(), restoreSeq = 0;
function queueRestore() {
  const mine = ++restoreSeq;
  restores = restores.then(() => (mine === restoreSeq ? restoreFromUrl() : null)).catch(() => {});
}
window.addEventListener("popstate", queueRestore);
listMotions();
refreshIndex();
listFolders();
queueRestore();
requestAnimationFrame(tick);
