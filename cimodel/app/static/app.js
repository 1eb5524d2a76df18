// cimodel teach: the page. Plain JavaScript, no dependencies, served by the package (works offline).
"use strict";

const $ = (id) => document.getElementById(id);
const SVGNS = "http://www.w3.org/2000/svg";
const MAX_POINTS = 10000;
const MAX_AUDIO_S = 10;
const AUDIO_RATE = 16000;

let state = null;          // last /api/state
let demo = null;           // pending demonstration id
let stroke = null;         // [[u, v, t_ms], ...] of the current stroke
let wavBase64 = null;      // the recorded word (WAV, base64)
let armMotion = null;      // {times, points, hand_xy, ...} being animated
let animation = null;
let lastCommitted = null;  // the concept of the last committed step (for naming)

// ------------------------------------------------------------------ HTTP
async function api(path, body) {
  const init = body === undefined ? {} : {method: "POST", headers: {"Content-Type": "application/json"},
                                          body: JSON.stringify(body)};
  const res = await fetch(path, init);
  let data = null;
  try { data = await res.json(); } catch (e) { data = null; }
  if (!res.ok) {
    const msg = data && data.error ? data.error.message : `${res.status} ${res.statusText}`;
    throw new Error(msg);
  }
  return data;
}

function say(text, isError) {
  const m = $("message");
  m.textContent = text || "";
  m.className = isError ? "error" : "";
}

const conceptLabel = (id, name) => (name ? `“${name}”` : `concept #${id}`);
const modalities = () => (state ? state.modalities : ["visual"]);
const needs = (m) => modalities().includes(m);

// ------------------------------------------------------------------ drawing
const canvas = $("canvas");

function toImage(ev) {
  const pt = canvas.createSVGPoint();
  pt.x = ev.clientX; pt.y = ev.clientY;
  const p = pt.matrixTransform(canvas.getScreenCTM().inverse());
  return [p.x, p.y];
}

function polyPoints(points) {
  return points.map((p) => `${p[0].toFixed(1)},${p[1].toFixed(1)}`).join(" ");
}

function addSample(ev, t0) {
  if (stroke.length >= MAX_POINTS) return;
  const [u, v] = toImage(ev);
  const t = ev.timeStamp - t0;
  const last = stroke[stroke.length - 1];
  if (last && t <= last[2]) return;  // the server needs strictly increasing timestamps
  stroke.push([u, v, t]);
}

let strokeT0 = 0;
canvas.addEventListener("pointerdown", (ev) => {
  if (ev.button !== 0) return;
  canvas.setPointerCapture(ev.pointerId);
  stopAnimation();
  stroke = [];
  strokeT0 = ev.timeStamp;
  addSample(ev, strokeT0);
  $("regen-path").setAttribute("points", "");
  hide($("regen-start"));
  $("stroke-path").setAttribute("points", polyPoints(stroke));
  ev.preventDefault();
});
canvas.addEventListener("pointermove", (ev) => {
  if (!stroke || !canvas.hasPointerCapture(ev.pointerId)) return;
  const events = ev.getCoalescedEvents ? ev.getCoalescedEvents() : [ev];
  for (const e of (events.length ? events : [ev])) addSample(e, strokeT0);
  $("stroke-path").setAttribute("points", polyPoints(stroke));
});
canvas.addEventListener("pointerup", (ev) => {
  if (!stroke) return;
  addSample(ev, strokeT0);
  $("stroke-path").setAttribute("points", polyPoints(stroke));
  if (stroke.length < 3) { say("Draw a longer gesture.", true); stroke = null; return; }
  if (!needs("auditory")) send();
  else updateSendButton();
});

$("clear").addEventListener("click", () => {
  stroke = null; wavBase64 = null;
  $("stroke-path").setAttribute("points", "");
  $("regen-path").setAttribute("points", "");
  hide($("regen-start")); hide($("hand-dot"));
  $("audio-status").textContent = "";
  stopAnimation();
  updateSendButton();
});

function hide(circle) { circle.setAttribute("cx", -20); circle.setAttribute("cy", -20); }

// ------------------------------------------------------------------ audio (WebAudio -> 16 kHz WAV)
let recorder = null;

async function startRecording() {
  const stream = await navigator.mediaDevices.getUserMedia({audio: true});
  const ctx = new (window.AudioContext || window.webkitAudioContext)();
  const source = ctx.createMediaStreamSource(stream);
  const node = ctx.createScriptProcessor(4096, 1, 1);
  const chunks = [];
  node.onaudioprocess = (e) => {
    chunks.push(new Float32Array(e.inputBuffer.getChannelData(0)));
    const seconds = chunks.length * 4096 / ctx.sampleRate;
    $("audio-status").textContent = `recording ${seconds.toFixed(1)} s`;
    if (seconds >= MAX_AUDIO_S - 0.3) stopRecording();
  };
  source.connect(node); node.connect(ctx.destination);
  recorder = {stream, ctx, node, source, chunks};
  $("record").textContent = "Stop";
}

function stopRecording() {
  if (!recorder) return;
  const {stream, ctx, node, source, chunks} = recorder;
  recorder = null;
  node.disconnect(); source.disconnect();
  stream.getTracks().forEach((t) => t.stop());
  const rate = ctx.sampleRate;
  ctx.close();
  const samples = resample(concat(chunks), rate, AUDIO_RATE);
  wavBase64 = toBase64(encodeWav(samples, AUDIO_RATE));
  $("audio-status").textContent = `${(samples.length / AUDIO_RATE).toFixed(1)} s recorded`;
  $("record").textContent = "Record a word";
  if (!needs("visual")) send();
  else updateSendButton();
}

function concat(chunks) {
  const out = new Float32Array(chunks.reduce((n, c) => n + c.length, 0));
  let k = 0;
  for (const c of chunks) { out.set(c, k); k += c.length; }
  return out;
}

function resample(x, from, to) {
  if (from === to) return x;
  const n = Math.floor(x.length * to / from);
  const out = new Float32Array(n);
  const ratio = from / to;
  for (let i = 0; i < n; i++) {  // average over each output sample's span (a simple anti-alias filter)
    const a = Math.floor(i * ratio), b = Math.max(a + 1, Math.floor((i + 1) * ratio));
    let s = 0;
    for (let j = a; j < b && j < x.length; j++) s += x[j];
    out[i] = s / (b - a);
  }
  return out;
}

function encodeWav(samples, rate) {
  const buf = new ArrayBuffer(44 + samples.length * 2);
  const v = new DataView(buf);
  const str = (o, s) => { for (let i = 0; i < s.length; i++) v.setUint8(o + i, s.charCodeAt(i)); };
  str(0, "RIFF"); v.setUint32(4, 36 + samples.length * 2, true); str(8, "WAVE");
  str(12, "fmt "); v.setUint32(16, 16, true); v.setUint16(20, 1, true); v.setUint16(22, 1, true);
  v.setUint32(24, rate, true); v.setUint32(28, rate * 2, true); v.setUint16(32, 2, true); v.setUint16(34, 16, true);
  str(36, "data"); v.setUint32(40, samples.length * 2, true);
  for (let i = 0; i < samples.length; i++) {
    const s = Math.max(-1, Math.min(1, samples[i]));
    v.setInt16(44 + 2 * i, s < 0 ? s * 0x8000 : s * 0x7fff, true);
  }
  return new Uint8Array(buf);
}

function toBase64(bytes) {
  let s = "";
  for (let i = 0; i < bytes.length; i += 0x8000) s += String.fromCharCode.apply(null, bytes.subarray(i, i + 0x8000));
  return btoa(s);
}

$("record").addEventListener("click", async () => {
  try { if (recorder) stopRecording(); else await startRecording(); }
  catch (e) { say(`Cannot record: ${e.message}`, true); }
});

function updateSendButton() {
  const ready = (!needs("visual") || stroke) && (!needs("auditory") || wavBase64);
  $("send").hidden = !(needs("visual") && needs("auditory"));
  $("send").disabled = !ready;
}
$("send").addEventListener("click", () => send());

// ------------------------------------------------------------------ Algorithm 1 across requests
function demonstration() {
  const body = {};
  if (needs("visual")) body.stroke = stroke;
  if (needs("auditory")) body.audio_wav_base64 = wavBase64;
  return body;
}

async function send() {
  const body = demonstration();
  $("name-form").hidden = true;
  stroke = null; wavBase64 = null; updateSendButton();
  try {
    if ($("recognise-only").checked) {
      const r = await api("/api/recognise", body);
      showRecognition(r);
    } else {
      handle(await api("/api/demonstrate", body));
    }
  } catch (e) { say(e.message, true); }
}

function handle(r) {
  if (r.state) render(r.state);
  if (r.committed) {
    demo = null;
    const c = r.committed;
    lastCommitted = c.concept;
    setAnswerButtons(false);
    $("try").textContent = "";
    if (c.created) {
      $("performs").textContent = "New concept";
      say(`Founded a new concept (#${c.concept}) with this demonstration${c.tries ? ` after ${c.tries} punished tr${c.tries === 1 ? "y" : "ies"}` : ""}. Name it below.`);
    } else {
      $("performs").textContent = `Learned: ${conceptLabel(c.concept, c.name)}`;
      say(`Rewarded ${conceptLabel(c.concept, c.name)} on try ${c.tries}: ${branchText(c.branch)}.`);
    }
    showNameForm(c.concept, c.name);
    return;
  }
  const p = r.proposal;
  demo = r.demo;
  $("performs").textContent = `I perform: ${conceptLabel(p.concept, p.name)}`;
  $("try").textContent = `try ${p.index + 1} of ${p.of}` + (p.performance ? ` · ${p.performance.kind.replace("_", " ")}` : "");
  say("Is this your concept? Reward or punish.");
  setAnswerButtons(true);
  $("name-form").hidden = true;
  showPerformance(p.performance);
}

function branchText(b) {
  return {absorbed: "absorbed into its perceptual prototype (line 8)", exemplar: "stored as a new exemplar (lines 10-12)",
          new_concept: "new concept (lines 22-24)"}[b] || b;
}

function setAnswerButtons(on) {
  for (const id of ["reward", "punish", "new-concept"]) $(id).disabled = !on;
}

async function answer(reward) {
  if (demo === null) return;
  setAnswerButtons(false);
  try { handle(await api("/api/answer", {demo, reward})); }
  catch (e) { say(e.message, true); }
}
$("reward").addEventListener("click", () => answer(1));
$("punish").addEventListener("click", () => answer(-1));
$("new-concept").addEventListener("click", async () => {
  if (demo === null) return;
  setAnswerButtons(false);
  try { handle(await api("/api/new-concept", {demo})); }
  catch (e) { say(e.message, true); }
});

function showRecognition(r) {
  setAnswerButtons(false);
  $("try").textContent = "recognise only: the memory is not changed";
  if (r.concept === null) { $("performs").textContent = "Nothing to recognise yet"; return; }
  $("performs").textContent = `Recognised: ${conceptLabel(r.concept, r.name)}`;
  say(`Recognised ${conceptLabel(r.concept, r.name)} (log-likelihood ${r.score.toFixed(1)}).`);
  showPerformance(r.performance);
}

// ------------------------------------------------------------------ naming
function showNameForm(concept, name) {
  $("name-form").hidden = false;
  $("name-concept").textContent = `#${concept}`;
  $("name-input").value = name || "";
  $("name-form").dataset.concept = concept;
}

$("name-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const concept = Number($("name-form").dataset.concept);
  try {
    render(await api("/api/name", {concept, name: $("name-input").value}));
    say(`Concept #${concept} is now “${$("name-input").value.trim()}”.`);
  } catch (e) { say(e.message, true); }
});

// ------------------------------------------------------------------ the performance: path + arm
function showPerformance(perf) {
  stopAnimation();
  if (!perf) return;
  if (perf.path) {
    $("regen-path").setAttribute("points", polyPoints(perf.path));
    $("regen-start").setAttribute("cx", perf.path[0][0]);
    $("regen-start").setAttribute("cy", perf.path[0][1]);
  } else if (perf.mfcc) {
    $("regen-path").setAttribute("points", polyPoints(mfccCurve(perf.mfcc)));
  }
  armMotion = perf.arm || null;
  $("replay").disabled = !armMotion;
  if (armMotion) {
    $("arm-info").textContent = `${armMotion.points.length} frames, ${armMotion.times[armMotion.times.length - 1].toFixed(1)} s`
      + (armMotion.scale < 0.999 ? `, drawn at ${armMotion.scale.toFixed(2)}×` : "")
      + (armMotion.converged < 1 ? `, IK reached ${(100 * armMotion.converged).toFixed(0)} %` : "");
    animate();
  }
}

function mfccCurve(mfcc) {  // c0 over time, scaled into the canvas (auditory-only mode)
  const c0 = mfcc.map((f) => f[0]);
  const lo = Math.min(...c0), hi = Math.max(...c0), span = Math.max(hi - lo, 1e-9);
  return c0.map((v, i) => [40 + 560 * i / Math.max(1, c0.length - 1), 400 - 320 * (v - lo) / span]);
}

// Two views of the torso-frame points (x forward, y left, z up; metres):
// an oblique 3-D view of the whole arm, and the front view of the drawing as the robot sees it
// (image right = -y, image down = -z), zoomed on the drawing region around (0.17, -0.11, 0.09).
const AZ = 0.95, EL = 0.35;
const VIEW3D = {s: 700, cx: 40, cy: 125,
  u: (p) => p[0] * Math.sin(AZ) - p[1] * Math.cos(AZ),
  v: (p) => -(p[2] * Math.cos(EL) - (p[0] * Math.cos(AZ) + p[1] * Math.sin(AZ)) * Math.sin(EL))};
const VIEWFRONT = {s: 1700, cx: 110, cy: 120, u: (p) => -(p[1] + 0.11), v: (p) => -(p[2] - 0.09)};
const project = (view, p) => [view.cx + view.s * view.u(p), view.cy + view.s * view.v(p)];

function drawArm(svg, view, frame, trace, showTorso) {
  const group = svg.querySelector(".view");
  group.textContent = "";
  const add = (tag, attrs) => {
    const el = document.createElementNS(SVGNS, tag);
    for (const k in attrs) el.setAttribute(k, attrs[k]);
    group.appendChild(el);
    return el;
  };
  const line = (a, b, cls) => add("line", {x1: a[0], y1: a[1], x2: b[0], y2: b[1], class: cls});
  if (showTorso) {
    const [neck, hip, shoulder] = [[0, 0, 0.1], [0, 0, -0.1], [0, -0.098, 0.1]].map((p) => project(view, p));
    line(neck, hip, "torso"); line(neck, shoulder, "torso");
  } else {  // the drawing region: +-4.8 x 3.6 cm around the plane's centre
    const c = [[0.17, -0.062, 0.126], [0.17, -0.158, 0.054]].map((p) => project(view, p));
    add("rect", {x: c[0][0], y: c[0][1], width: c[1][0] - c[0][0], height: c[1][1] - c[0][1], class: "region"});
  }
  add("polyline", {points: polyPoints(trace.map((p) => project(view, p))), class: "trace"});
  const pts = frame.map((p) => project(view, p));
  for (let i = 0; i + 1 < pts.length; i++) line(pts[i], pts[i + 1], "bone");
  for (const p of pts) add("circle", {cx: p[0], cy: p[1], r: 4, class: "joint"});
}

const lerp = (a, b, w) => a.map((v, i) => (Array.isArray(v) ? lerp(v, b[i], w) : v + (b[i] - v) * w));

function renderArmFrame(k, w) {  // frame k, a fraction w of the way to frame k + 1
  const frames = armMotion.points, last = frames.length - 1;
  const next = Math.min(k + 1, last);
  const frame = lerp(frames[k], frames[next], w);
  const trace = frames.slice(0, k + 1).map((f) => f[3]).concat([frame[3]]);
  drawArm($("arm-3d"), VIEW3D, frame, trace, true);
  drawArm($("arm-front"), VIEWFRONT, frame, trace, false);
  const h = lerp(armMotion.hand_xy[k], armMotion.hand_xy[next], w);
  $("hand-dot").setAttribute("cx", h[0]); $("hand-dot").setAttribute("cy", h[1]);
}

function animate() {
  stopAnimation();
  const times = armMotion.times, start = performance.now();
  const step = (now) => {
    const t = (now - start) / 1000;
    let k = 0;
    while (k + 1 < times.length && times[k + 1] <= t) k++;
    const done = k + 1 >= times.length;
    const w = done ? 0 : (t - times[k]) / Math.max(times[k + 1] - times[k], 1e-9);
    renderArmFrame(k, Math.min(Math.max(w, 0), 1));
    animation = done ? null : requestAnimationFrame(step);
  };
  animation = requestAnimationFrame(step);
}

function stopAnimation() { if (animation) cancelAnimationFrame(animation); animation = null; }
$("replay").addEventListener("click", () => { if (armMotion) animate(); });

// ------------------------------------------------------------------ concepts, chart, history
function thumbSvg(points, kind) {
  const svg = document.createElementNS(SVGNS, "svg");
  svg.setAttribute("class", `thumb ${kind}`);
  const xs = points.map((p) => p[0]), ys = points.map((p) => p.length > 1 ? p[1] : 0);
  const x0 = Math.min(...xs), x1 = Math.max(...xs), y0 = Math.min(...ys), y1 = Math.max(...ys);
  const pad = 4, w = Math.max(x1 - x0, 1e-6), h = Math.max(y1 - y0, 1e-6);
  svg.setAttribute("viewBox", `${x0 - pad * w / 64} ${y0 - pad * h / 46} ${w * (1 + 2 * pad / 64)} ${h * (1 + 2 * pad / 46)}`);
  svg.setAttribute("preserveAspectRatio", "xMidYMid meet");
  const line = document.createElementNS(SVGNS, "polyline");
  line.setAttribute("points", polyPoints(points.map((p) => [p[0], p.length > 1 ? p[1] : 0])));
  svg.appendChild(line);
  const title = document.createElementNS(SVGNS, "title");
  title.textContent = `${kind} prototype`;
  svg.appendChild(title);
  return svg;
}

function renderConcepts(concepts) {
  const ul = $("concepts");
  ul.textContent = "";
  $("n-concepts").textContent = `(${concepts.length})`;
  for (const c of concepts) {
    const li = document.createElement("li");
    li.className = "concept";
    li.dataset.concept = c.id;
    const title = document.createElement("div");
    title.className = "title";
    title.textContent = conceptLabel(c.id, c.name);
    title.title = "click to rename";
    title.addEventListener("click", () => showNameForm(c.id, c.name));
    const meta = document.createElement("div");
    meta.className = "meta";
    meta.textContent = `#${c.id} · ${c.n_exemplars} exemplar${c.n_exemplars === 1 ? "" : "s"} in WM · ` +
      `${c.n_perceptual} perceptual prototype${c.n_perceptual === 1 ? "" : "s"}`;
    const thumbs = document.createElement("div");
    thumbs.className = "thumbs";
    for (const p of c.prototypes) if (p.thumbnail && p.thumbnail.length > 1) thumbs.appendChild(thumbSvg(p.thumbnail, p.kind));
    li.append(title, meta, thumbs);
    ul.appendChild(li);
  }
}

function renderChart(sizes) {
  const svg = $("chart");
  svg.textContent = "";
  const series = sizes[modalities()[0]] || [];
  const W = 320, H = 160, L = 28, B = 20, T = 8, R = 8;
  const n = Math.max(1, series.length);
  const top = Math.max(1, ...series.map((r) => Math.max(r[1], r[2])));
  const x = (i) => L + (W - L - R) * (n === 1 ? 0.5 : i / (n - 1));
  const y = (v) => H - B - (H - B - T) * v / top;
  const el = (tag, attrs, text) => {
    const e = document.createElementNS(SVGNS, tag);
    for (const k in attrs) e.setAttribute(k, attrs[k]);
    if (text !== undefined) e.textContent = text;
    svg.appendChild(e);
  };
  el("line", {x1: L, y1: H - B, x2: W - R, y2: H - B, class: "axis"});
  el("line", {x1: L, y1: T, x2: L, y2: H - B, class: "axis"});
  el("text", {x: 4, y: T + 8}, String(top));
  el("text", {x: 4, y: H - B}, "0");
  el("text", {x: W - 60, y: H - 4}, `step ${series.length ? series[series.length - 1][0] : 0}`);
  el("polyline", {class: "wm", points: series.map((r, i) => `${x(i)},${y(r[1])}`).join(" ")});
  el("polyline", {class: "ltm", points: series.map((r, i) => `${x(i)},${y(r[2])}`).join(" ")});
}

function renderHistory(history) {
  const body = $("history").querySelector("tbody");
  body.textContent = "";
  for (const r of history.slice().reverse()) {
    const tr = document.createElement("tr");
    for (const v of [r.step, conceptLabel(r.concept, r.name), r.created ? "yes" : "", r.first_reward > 0 ? "+1" : "−1",
                     r.tries, branchText(r.branch)]) {
      const td = document.createElement("td");
      td.textContent = v;
      tr.appendChild(td);
    }
    body.appendChild(tr);
  }
}

function render(s) {
  state = s;
  $("mode").textContent = s.modalities.join(" + ");
  $("memory").textContent = s.memory_file ? `memory: ${s.memory_file} (autosave)` : "memory not saved (no --memory)";
  $("save").disabled = $("load").disabled = !s.memory_file;
  $("record").hidden = !needs("auditory");
  updateSendButton();
  renderConcepts(s.concepts);
  renderChart(s.sizes);
  renderHistory(s.history);
}

$("save").addEventListener("click", async () => {
  try { render(await api("/api/save", {})); say("Saved."); } catch (e) { say(e.message, true); }
});
$("load").addEventListener("click", async () => {
  try { render(await api("/api/load", {})); demo = null; setAnswerButtons(false); say("Loaded."); }
  catch (e) { say(e.message, true); }
});

api("/api/state").then((s) => {
  render(s);
  if (s.pending) handle(s.pending);
  say(s.steps ? `Resumed after ${s.steps} steps.` : "Draw a gesture to begin.");
}).catch((e) => say(e.message, true));
