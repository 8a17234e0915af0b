// SMoFinder's page: a thin client of the JSON API under /api (see docs/web-api.md).
// Plain JavaScript, no libraries: stick figures are drawn on 2-D canvases
// through a small perspective camera that orbits the figure.
"use strict";

const $ = (id) => document.getElementById(id);

async function api(path, body) {
  const options = body === undefined ? {} : {
    method: "POST", headers: {"Content-Type": "application/json"}, body: JSON.stringify(body),
  };
  const response = await fetch(path, options);
  const payload = await response.json();
  if (!response.ok) throw new Error(payload.error || response.statusText);
  return payload;
}

const COLOURS = {l: "#2864cd", r: "#d23c32", c: "#3c3c3c"};
const FOV = 40 * Math.PI / 180;

// One canvas showing one motion's stick figure at any of its frames.
class Viewer {
  constructor(canvas) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.data = null;
    this.turn = 0;
    this.elevation = 0.22;
    this.zoom = 1;
    let drag = null;
    canvas.addEventListener("mousedown", (e) => { drag = {x: e.clientX, y: e.clientY}; });
    window.addEventListener("mouseup", () => { drag = null; });
    window.addEventListener("mousemove", (e) => {
      if (!drag) return;
      this.turn += (e.clientX - drag.x) * 0.01;
      this.elevation = Math.max(-0.2, Math.min(1.4, this.elevation + (e.clientY - drag.y) * 0.01));
      drag = {x: e.clientX, y: e.clientY};
      this.redraw();
    });
    canvas.addEventListener("wheel", (e) => {
      e.preventDefault();
      this.zoom = Math.max(0.3, Math.min(5, this.zoom * Math.exp(-e.deltaY * 0.001)));
      this.redraw();
    }, {passive: false});
    canvas.addEventListener("dblclick", () => { this.turn = 0; this.elevation = 0.22; this.zoom = 1; this.redraw(); });
  }

  setData(data) {
    this.data = data;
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
    this.row = 0;
    this.frame = data.frames[0];
    this.redraw();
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

  camera() {
    const d = this.data, az = d.azimuth + this.turn, el = this.elevation;
    const tx = this.track[2 * this.row], tz = this.track[2 * this.row + 1], ty = d.ground + this.height / 2;
    const dist = this.radius / Math.sin(FOV / 2) / this.zoom;
    const f = [Math.sin(az) * Math.cos(el), -Math.sin(el), Math.cos(az) * Math.cos(el)];
    const eye = [tx - dist * f[0], ty - dist * f[1], tz - dist * f[2]];
    const right = [-Math.cos(az), 0, Math.sin(az)];
    const up = [right[1] * f[2] - right[2] * f[1], right[2] * f[0] - right[0] * f[2], right[0] * f[1] - right[1] * f[0]];
    const focal = this.canvas.height / (2 * Math.tan(FOV / 2));
    return {eye, f, right, up, focal, near: dist * 0.05, cx: this.canvas.width / 2, cy: this.canvas.height / 2, tx, tz};
  }

  // A world segment to the screen, cut at the near plane; null if behind the camera.
  segment(cam, a, b) {
    const view = (p) => {
      const v = [p[0] - cam.eye[0], p[1] - cam.eye[1], p[2] - cam.eye[2]];
      return [v[0] * cam.right[0] + v[1] * cam.right[1] + v[2] * cam.right[2],
              v[0] * cam.up[0] + v[1] * cam.up[1] + v[2] * cam.up[2],
              v[0] * cam.f[0] + v[1] * cam.f[1] + v[2] * cam.f[2]];
    };
    let p = view(a), q = view(b);
    if (p[2] < cam.near && q[2] < cam.near) return null;
    const cut = (u, w) => {
      const t = (cam.near - u[2]) / (w[2] - u[2]);
      return [u[0] + t * (w[0] - u[0]), u[1] + t * (w[1] - u[1]), cam.near];
    };
    if (p[2] < cam.near) p = cut(p, q);
    if (q[2] < cam.near) q = cut(q, p);
    const s = (u) => [cam.cx + cam.focal * u[0] / u[2], cam.cy - cam.focal * u[1] / u[2]];
    return [s(p), s(q)];
  }

  redraw() {
    const ctx = this.ctx, w = this.canvas.width, h = this.canvas.height;
    ctx.fillStyle = "#fafaf7";
    ctx.fillRect(0, 0, w, h);
    if (!this.data) return;
    const d = this.data, cam = this.camera(), J = this.joints, base = this.row * J * 3, p = this.pos;
    // The floor: a grid at the lowest point the figure reaches, fixed in the world.
    const reach = this.radius * 3, step = Math.pow(10, Math.floor(Math.log10(this.radius * 2 / 3)));
    ctx.strokeStyle = "#cdcdc6";
    ctx.lineWidth = 1;
    ctx.beginPath();
    for (let k = Math.floor((cam.tx - reach) / step); k <= Math.ceil((cam.tx + reach) / step); k++) {
      this.line(ctx, this.segment(cam, [k * step, d.ground, cam.tz - reach], [k * step, d.ground, cam.tz + reach]));
    }
    for (let k = Math.floor((cam.tz - reach) / step); k <= Math.ceil((cam.tz + reach) / step); k++) {
      this.line(ctx, this.segment(cam, [cam.tx - reach, d.ground, k * step], [cam.tx + reach, d.ground, k * step]));
    }
    ctx.stroke();
    ctx.lineWidth = 3;
    ctx.lineCap = "round";
    d.edges.forEach(([a, b], i) => {
      ctx.strokeStyle = COLOURS[d.sides[i]];
      ctx.beginPath();
      this.line(ctx, this.segment(cam, [p[base + 3 * a], p[base + 3 * a + 1], p[base + 3 * a + 2]],
                                       [p[base + 3 * b], p[base + 3 * b + 1], p[base + 3 * b + 2]]));
      ctx.stroke();
    });
    ctx.fillStyle = "#333";
    ctx.font = "13px system-ui, sans-serif";
    ctx.fillText(`${d.name}  frame ${this.frame}`, 8, 18);
  }

  line(ctx, seg) {
    if (!seg) return;
    ctx.moveTo(seg[0][0], seg[0][1]);
    ctx.lineTo(seg[1][0], seg[1][1]);
  }
}

// --- state ---------------------------------------------------------------
const state = {
  source: null,      // {kind: "motion"|"upload", id, name, data}
  time: 0,           // current frame (file number, fractional) of the query motion
  range: null,       // [start, end] file frames of the query clip
  playing: false,
  results: [],
  result: null,      // {match, data, window: [start, end], alignment: frames or null}
  lastTick: null,
};
const queryView = new Viewer($("query-view"));
const resultView = new Viewer($("result-view"));
const positionsCache = new Map();

function first() { return state.source.data.start; }
function last() { return state.source.data.end; }

function setStatus(id, text, isError) {
  $(id).textContent = text;
  $(id).classList.toggle("error", !!isError);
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
      const name = document.createElement("span");
      name.className = "name";
      name.textContent = m.name;
      const desc = document.createElement("span");
      desc.className = "desc";
      desc.textContent = `${m.description || ""} (${m.format === "bvh" ? "BVH, " : ""}${m.seconds.toFixed(1)} s)`;
      li.append(name, desc);
      li.addEventListener("click", () => openSource("motion", m.id));
      if (state.source && state.source.kind === "motion" && state.source.id === m.id) li.classList.add("selected");
      return li;
    }));
    $("motion-count").textContent = `${res.total} motion${res.total === 1 ? "" : "s"}`;
  } catch (e) {
    $("motion-list").replaceChildren();
    setStatus("motion-count", e.message, true);
  }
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

async function openSource(kind, id) {
  try {
    setStatus("query-status", "loading…");
    const data = await positionsOf(kind, id);
    state.source = {kind, id, name: data.name, data};
    state.range = null;
    state.result = null;
    state.results = [];
    renderResults();
    resultView.data = null;
    resultView.redraw();
    delete $("result-view").dataset.motion;
    delete $("result-view").dataset.frame;
    $("prev-n").disabled = $("next-n").disabled = true;
    $("result-title").textContent = "Run a query, then click a result";
    queryView.setData(data);
    $("query-view").dataset.motion = data.name;
    $("query-title").textContent = `${data.name}${data.description ? " — " + data.description : ""} ` +
      `(frames ${data.start}–${data.end}, ${(data.n_frames / data.fps).toFixed(1)} s)`;
    document.querySelectorAll("#motion-list li").forEach((li) =>
      li.classList.toggle("selected", kind === "motion" && Number(li.dataset.id) === id));
    $("scrub").min = data.start;
    $("scrub").max = data.end;
    $("scrub").disabled = false;
    $("play").disabled = false;
    $("run-query").disabled = false;
    $("range-start").value = "";
    $("range-end").value = "";
    seek(data.start);
    setStatus("query-status", "mark a range on the timeline");
    play(true);
  } catch (e) {
    setStatus("query-status", e.message, true);
  }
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
  $("frame-label").textContent = `frame ${Math.round(state.time)}`;
  if (comparing() && resultView.data) resultView.show(resultFrame(state.time));
  drawTimeline();
}

function play(on) {
  state.playing = on;
  $("play").textContent = on ? "Pause" : "Play";
  state.lastTick = null;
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
  requestAnimationFrame(tick);
}

// --- timeline: drag to mark the query range, click to jump ----------------
function timelineFrame(x) {
  const c = $("timeline"), rect = c.getBoundingClientRect();
  const u = Math.max(0, Math.min(1, (x - rect.left) / rect.width));
  return Math.round(first() + u * (last() - first()));
}

function drawTimeline() {
  const c = $("timeline"), ctx = c.getContext("2d");
  c.width = c.clientWidth || c.width;
  ctx.clearRect(0, 0, c.width, c.height);
  if (!state.source) return;
  const x = (f) => (f - first()) / Math.max(1, last() - first()) * c.width;
  ctx.fillStyle = "#e8e8e3";
  ctx.fillRect(0, 10, c.width, 14);
  if (state.range) {
    ctx.fillStyle = "#7fb0e0";
    ctx.fillRect(x(state.range[0]), 4, Math.max(2, x(state.range[1]) - x(state.range[0])), 26);
  }
  ctx.fillStyle = "#b00020";
  ctx.fillRect(x(state.time) - 1, 0, 2, c.height);
}

function setRange(a, b) {
  if (!state.source) return;
  const s = Math.max(first(), Math.min(a, b)), e = Math.min(last(), Math.max(a, b));
  state.range = [s, e];
  $("range-start").value = s;
  $("range-end").value = e;
  setStatus("query-status", `query: frames ${s}–${e} (${((e - s + 1) / state.source.data.fps).toFixed(2)} s)`);
  drawTimeline();
}

(function timelineEvents() {
  const c = $("timeline");
  let down = null;
  c.addEventListener("mousedown", (e) => { if (state.source) down = {x: e.clientX, frame: timelineFrame(e.clientX)}; });
  window.addEventListener("mousemove", (e) => {
    if (down && Math.abs(e.clientX - down.x) > 3) setRange(down.frame, timelineFrame(e.clientX));
  });
  window.addEventListener("mouseup", (e) => {
    if (!down) return;
    if (Math.abs(e.clientX - down.x) <= 3) seek(down.frame);
    else { setRange(down.frame, timelineFrame(e.clientX)); seek(state.range[0]); }
    down = null;
  });
})();

// --- query and results -----------------------------------------------------
async function runQuery() {
  if (!state.source) return;
  const s = Number($("range-start").value), e = Number($("range-end").value);
  if (!$("range-start").value || !$("range-end").value) {
    setStatus("query-status", "mark a range first (drag on the timeline)", true);
    return;
  }
  setRange(s, e);
  const body = {start: state.range[0], end: state.range[1], k: Number($("k").value), epsilon: Number($("epsilon").value)};
  body[state.source.kind === "motion" ? "motion_id" : "upload_id"] = state.source.id;
  setStatus("query-status", "searching…");
  $("run-query").disabled = true;
  try {
    const res = await api("/api/query", body);
    state.results = res.results;
    renderResults();
    setStatus("query-status", `${res.results.length} passage${res.results.length === 1 ? "" : "s"} in ${res.elapsed.toFixed(2)} s`);
    if (res.results.length) await selectResult(0);
  } catch (err) {
    setStatus("query-status", err.message, true);
  } finally {
    $("run-query").disabled = false;
  }
}

function renderResults() {
  $("results").tBodies[0].replaceChildren(...state.results.map((r, i) => {
    const tr = document.createElement("tr");
    tr.dataset.rank = r.rank;
    tr.dataset.motion = r.motion;
    const cells = [r.rank, r.motion, r.description || "", `${r.start}–${r.end}`,
                   `${r.seconds[0].toFixed(2)}–${r.seconds[1].toFixed(2)}`, r.distance.toFixed(4)];
    cells.forEach((v, k) => {
      const td = document.createElement("td");
      td.textContent = v;
      if (k === 0 || k === 5) td.className = "num";
      tr.append(td);
    });
    tr.addEventListener("click", () => selectResult(i));
    return tr;
  }));
}

async function selectResult(i) {
  const match = state.results[i];
  const query = {start: state.range[0], end: state.range[1]};
  query[state.source.kind === "motion" ? "motion_id" : "upload_id"] = state.source.id;
  try {
    const [data, aligned] = await Promise.all([
      positionsOf("motion", match.motion_id),
      api("/api/align", {...query, result: {motion_id: match.motion_id, start: match.start, end: match.end}}),
    ]);
    state.result = {match, data, window: [match.start, match.end], alignment: aligned.result_frames};
    resultView.setData(data);
    $("result-view").dataset.motion = match.motion;
    [...$("results").tBodies[0].rows].forEach((tr, k) => tr.classList.toggle("selected", k === i));
    $("prev-n").disabled = $("next-n").disabled = false;
    showResultTitle();
    seek(state.range[0]);
    play(true);
  } catch (e) {
    setStatus("query-status", e.message, true);
  }
}

function showResultTitle() {
  const r = state.result, [w0, w1] = r.window, m = r.match;
  const offset = w0 - m.start;
  $("result-title").textContent = `#${m.rank} ${m.motion}${m.description ? " — " + m.description : ""}: ` +
    `frames ${w0}–${w1}${offset ? ` (${offset > 0 ? "+" : ""}${offset})` : ""}, distance ${m.distance.toFixed(4)}`;
}

function shiftResult(direction) {
  const r = state.result;
  if (!r) return;
  const n = Math.max(1, Math.round(Number($("nav-n").value) || 200));
  const lo = r.data.start, hi = r.data.end, length = r.window[1] - r.window[0];
  const w0 = Math.max(lo, Math.min(hi - length, r.window[0] + direction * n));
  r.window = [w0, w0 + length];
  showResultTitle();
  seek(state.range[0]);
}

// --- uploads -----------------------------------------------------------------
async function upload() {
  const file = $("upload-motion").files[0], asf = $("upload-asf").files[0];
  const isBvh = !!file && file.name.toLowerCase().endsWith(".bvh");
  if (!file || (!isBvh && !asf)) {
    setStatus("upload-status", "choose a BVH file, or an AMC file and its ASF skeleton", true);
    return;
  }
  setStatus("upload-status", "uploading…");
  try {
    const body = isBvh ? {name: file.name, bvh: await file.text()}
                       : {name: file.name, amc: await file.text(), asf: await asf.text()};
    const res = await api("/api/uploads", body);
    setStatus("upload-status", `${res.name}: ${res.n_frames} frames`);
    await openSource("upload", res.id);
  } catch (e) {
    setStatus("upload-status", e.message, true);
  }
}

// --- index -------------------------------------------------------------------
let wasBuilding = false;
async function refreshIndex() {
  try {
    const res = await api("/api/index");
    const s = res.stats, b = res.build;
    $("index-stats").textContent = s ? `${s.motions} motions, ${s.frames} frames, ${s.landmarks} landmarks (generation ${s.generation})`
                                     : "no index yet: build one below";
    $("index-info").textContent = `index folder ${res.shards}; library root ${res.root}`;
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
    setStatus("build-status", e.message, true);
  }
}

async function build() {
  try {
    await api("/api/index", {folder: $("build-folder").value.trim(), mode: $("build-mode").value});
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

// --- wiring ------------------------------------------------------------------
$("filter").addEventListener("input", () => { clearTimeout(filterTimer); filterTimer = setTimeout(listMotions, 150); });
$("play").addEventListener("click", () => play(!state.playing));
$("scrub").addEventListener("input", () => { play(false); seek(Number($("scrub").value)); });
$("mark-start").addEventListener("click", () => {
  if (state.source) setRange(Math.round(state.time), state.range ? state.range[1] : last());
});
$("mark-end").addEventListener("click", () => {
  if (state.source) setRange(state.range ? state.range[0] : first(), Math.round(state.time));
});
$("range-start").addEventListener("change", () => { if ($("range-end").value) setRange(Number($("range-start").value), Number($("range-end").value)); });
$("range-end").addEventListener("change", () => { if ($("range-start").value) setRange(Number($("range-start").value), Number($("range-end").value)); });
$("run-query").addEventListener("click", runQuery);
$("prev-n").addEventListener("click", () => shiftResult(-1));
$("next-n").addEventListener("click", () => shiftResult(1));
$("sync").addEventListener("change", () => seek(state.time));
$("upload-button").addEventListener("click", upload);
$("build-button").addEventListener("click", build);
window.addEventListener("resize", drawTimeline);
listMotions();
refreshIndex();
listFolders();
requestAnimationFrame(tick);
