// zsg-serve demo page: upload or pick an RGB-D scene, type a phrase, see the boxes and the
// object's 3-D points; or stream the webcam over /ws. Everything is served by zsg itself.

import * as THREE from "three";
import { OrbitControls } from "/static/OrbitControls.js";

const $ = (id) => document.getElementById(id);
const state = { image: null, depth: null, bitmap: null, lastPly: null, live: null };
// Exposed for tests and curious people: the last answer and the rectangles drawn for it.
window.zsgDemo = { answer: null, drawn: [], rendered3d: false, orientedBox: null };

const COLOURS = ["#22d3ee", "#f97316", "#a3e635", "#e879f9", "#facc15"];

function showError(message) {
  $("error").textContent = message || "";
}

async function errorText(resp) {
  try {
    const body = await resp.json();
    return `${resp.status} ${body.error_type}: ${body.error}`;
  } catch {
    return `${resp.status} ${resp.statusText}`;
  }
}

// ---------------------------------------------------------------- inputs

// A new image comes with its own depth or none: a depth frame belongs to the image it was
// loaded with, and the teaching buttons to the answer that image got.
async function setImage(blob, depth) {
  state.image = blob;
  state.depth = depth || null;
  state.bitmap = await createImageBitmap(blob);
  window.zsgDemo.answer = null;
  teachReset();
  draw([]);
  $("summary").textContent = depth ? "Image and depth loaded." : "Image loaded.";
  $("cloud-panel").hidden = true;
}

$("image-file").addEventListener("change", async (e) => {
  if (!e.target.files[0]) return;
  $("depth-file").value = "";
  await setImage(e.target.files[0], null);
});
$("depth-file").addEventListener("change", (e) => {
  state.depth = e.target.files[0] || null;
  window.zsgDemo.answer = null;
  teachReset();
  if (state.image) $("summary").textContent = state.depth ? "Image and depth loaded." : "Image loaded.";
});
const drop = $("drop");
drop.addEventListener("dragover", (e) => { e.preventDefault(); drop.classList.add("over"); });
drop.addEventListener("dragleave", () => drop.classList.remove("over"));
drop.addEventListener("drop", async (e) => {
  e.preventDefault();
  drop.classList.remove("over");
  const files = [...e.dataTransfer.files];
  // A 16-bit PNG named like depth goes to depth; the other file is the image.
  const depth = files.find((f) => /depth/i.test(f.name) || f.type === "image/tiff");
  const image = files.find((f) => f !== depth);
  if (image) await setImage(image, depth);
});

async function loadSamples() {
  const resp = await fetch("/samples");
  if (!resp.ok) return showError(await errorText(resp));
  const list = await resp.json();
  for (const s of list) {
    const b = document.createElement("button");
    b.type = "button";
    b.textContent = `${s.id + 1}. ${s.title}`;
    b.dataset.sample = s.id;
    b.addEventListener("click", async () => {
      const [rgb, depth] = await Promise.all([fetch(`/samples/${s.id}/rgb.png`), fetch(`/samples/${s.id}/depth.png`)]);
      await setImage(await rgb.blob(), new File([await depth.blob()], "depth.png", { type: "image/png" }));
      $("query").value = s.queries[0] || "";
      $("query").placeholder = s.queries.join(" · ");
      $("query").focus();
    });
    $("samples").appendChild(b);
  }
}

function recent() {
  try { return JSON.parse(localStorage.getItem("zsg-recent") || "[]"); } catch { return []; }
}
function remember(q) {
  const list = [q, ...recent().filter((x) => x !== q)].slice(0, 12);
  try { localStorage.setItem("zsg-recent", JSON.stringify(list)); } catch { /* private mode */ }
  renderRecent();
}
function renderRecent() {
  $("recent").replaceChildren(...recent().map((q) => Object.assign(document.createElement("option"), { value: q })));
}

// ---------------------------------------------------------------- grounding

function form() {
  const f = new FormData();
  f.append("image", state.image, "image.png");
  f.append("query", $("query").value);
  f.append("top_k", $("top-k").value || "1");
  f.append("min_score", $("min-score").value || "0");
  if ($("clahe").value) f.append("clahe", $("clahe").value);
  if (state.depth) f.append("depth", state.depth, "depth.png");
  return f;
}

// The API key, when the server asks for one: kept for this tab only, sent as a bearer token
// (and, for the stream, as a WebSocket subprotocol: browsers cannot set headers there).
$("api-key").value = sessionStorage.getItem("zsg-api-key") || "";
$("api-key").addEventListener("change", () => sessionStorage.setItem("zsg-api-key", $("api-key").value.trim()));
const apiKey = () => $("api-key").value.trim();
const auth = () => (apiKey() ? { Authorization: `Bearer ${apiKey()}` } : {});

// The latest question's number: a 3-D view that arrives after a newer question was asked is dropped.
let asked = 0;

$("query-form").addEventListener("submit", async (e) => {
  e.preventDefault();
  showError("");
  if (!state.image) return showError("Choose an image first: pick a sample scene, drop a file, or use the file inputs.");
  const query = $("query").value.trim();
  remember(query);
  $("go").disabled = true;
  const ticket = ++asked;
  // One form for the answer and its cloud: a photo loaded meanwhile does not change what the cloud is of.
  const body = form();
  // The buttons that teach from an answer go with it: none while asking, none after a failure.
  window.zsgDemo.answer = null;
  teachReset();
  try {
    const resp = await fetch("/ground", { method: "POST", body, headers: auth() });
    if (!resp.ok) return showError(await errorText(resp));
    const answer = await resp.json();
    window.zsgDemo.answer = answer;
    draw(answer.boxes, answer.query);
    summarise(answer);
    teachReset();
    // The answer is in: the next question may go while this one's 3-D view loads.
    $("go").disabled = false;
    if (state.depth && answer.boxes[0]?.cloud) {
      const plyResp = await fetch("/ground?format=ply", { method: "POST", body, headers: auth() });
      if (ticket !== asked) return;
      if (plyResp.ok) showCloud(await plyResp.arrayBuffer(), answer.boxes[0].cloud.oriented_box);
      else showError(await errorText(plyResp));
    } else {
      $("cloud-panel").hidden = true;
      if (state.depth && answer.boxes[0]?.cloud_error) showError(`No 3-D points for the best box: ${answer.boxes[0].cloud_error}`);
    }
  } catch (err) {
    showError(`The server could not be reached: ${err.message}`);
  } finally {
    if (ticket === asked) $("go").disabled = false;
  }
});

function draw(boxes, phrase) {
  const canvas = $("view");
  const ctx = canvas.getContext("2d");
  const bm = state.bitmap;
  if (!bm) return;
  const scale = Math.min(1, 960 / bm.width);
  canvas.width = Math.round(bm.width * scale);
  canvas.height = Math.round(bm.height * scale);
  ctx.drawImage(bm, 0, 0, canvas.width, canvas.height);
  window.zsgDemo.drawn = [];
  ctx.lineWidth = 3;
  ctx.font = "15px system-ui, sans-serif";
  boxes.forEach((b, i) => {
    const r = { x: b.x1 * scale, y: b.y1 * scale, w: (b.x2 - b.x1) * scale, h: (b.y2 - b.y1) * scale, scale };
    window.zsgDemo.drawn.push(r);
    ctx.strokeStyle = COLOURS[i % COLOURS.length];
    ctx.strokeRect(r.x, r.y, r.w, r.h);
    // A plural answer ("the mugs"): its objects, thin and dashed inside the union box.
    ctx.save();
    ctx.lineWidth = 1.5;
    ctx.setLineDash([6, 4]);
    for (const o of b.objects ?? []) ctx.strokeRect(o.x1 * scale, o.y1 * scale, (o.x2 - o.x1) * scale, (o.y2 - o.y1) * scale);
    ctx.restore();
    const label = `${i === 0 && phrase ? phrase + " " : ""}${b.score.toFixed(2)}`;
    const tw = ctx.measureText(label).width + 8;
    ctx.fillStyle = "rgba(0,0,0,0.65)";
    ctx.fillRect(r.x, Math.max(0, r.y - 20), tw, 20);
    ctx.fillStyle = COLOURS[i % COLOURS.length];
    ctx.fillText(label, r.x + 4, Math.max(15, r.y - 5));
  });
}

function summarise(a) {
  const s = $("summary");
  s.replaceChildren();
  const words = document.createElement("p");
  words.append("Read as: ");
  for (const t of a.tokens) {
    const span = document.createElement("span");
    span.textContent = t + " ";
    if (a.unknown_words.includes(t)) {
      span.className = "unknown";
      span.title = "not in the model's vocabulary (embedded as zeros)";
    }
    words.append(span);
  }
  if (a.unknown_words.length) words.append(`(unknown: ${a.unknown_words.join(", ")})`);
  const boxes = document.createElement("p");
  boxes.textContent = a.boxes.length
    ? a.boxes.map((b, i) => `#${i + 1} score ${b.score.toFixed(3)}${b.confidence !== undefined ? ` (confidence ${b.confidence.toFixed(2)})` : ""} at (${b.x1.toFixed(0)}, ${b.y1.toFixed(0)})–(${b.x2.toFixed(0)}, ${b.y2.toFixed(0)})${b.objects?.length ? `, the union of ${b.objects.length} objects` : ""}${b.cloud ? `, ${b.cloud.points} points at ${b.cloud.centroid.map((v) => v.toFixed(3)).join(", ")} m` : ""}`).join(" · ")
    : a.found === false && a.best_confidence !== undefined
      ? `Not found: nothing here matches the phrase well enough (best candidate's confidence ${a.best_confidence.toFixed(2)}, under the model's threshold).`
      : "No box above the minimum score.";
  const route = document.createElement("p");
  route.id = "route";
  route.textContent = `Found by: ${ROUTES[a.route] ?? a.route}${a.noun ? ` — "${a.noun}" searched as ${a.classes.join(", ")}` : ""}`;
  const warnings = (a.warnings ?? []).map((w) => {
    const p = document.createElement("p");
    p.className = "warning";
    p.textContent = w;
    return p;
  });
  const t = a.timing_ms;
  const timing = document.createElement("p");
  timing.textContent = `Timing: preprocess ${t.preprocess.toFixed(1)} ms · queue ${t.queue.toFixed(1)} ms · inference ${t.inference.toFixed(1)} ms · total ${t.total.toFixed(1)} ms (batch of ${a.batch_size})`;
  s.append(words, route, boxes, ...warnings, timing);
}

// What each route of the answer means, for the summary's "Found by" line.
const ROUTES = {
  detector_class: "the COCO detector, through the noun's class",
  nearest_noun: "the COCO detector, through the class whose name is nearest the noun (a guess)",
  imagenet_class: "the ImageNet classifier, naming the detector's strongest boxes (a noun no COCO class names)",
  prototype: "the examples captures taught for this noun, matched on the frame's DINOv2 patch features",
  zsg_network: "the ZSG network (a rendered scene)",
  unknown_noun: "nothing: no part of the model knows this noun in a photograph",
};

// ---------------------------------------------------------------- 3-D view

function parsePly(buf) {
  const bytes = new Uint8Array(buf);
  const text = new TextDecoder().decode(bytes.subarray(0, Math.min(bytes.length, 1024)));
  const end = text.indexOf("end_header\n") + "end_header\n".length;
  const n = Number(/element vertex (\d+)/.exec(text)[1]);
  const view = new DataView(buf, end);
  const pos = new Float32Array(n * 3);
  const col = new Float32Array(n * 3);
  for (let i = 0; i < n; i++) {
    const o = i * 15;
    // Optical frame (x right, y down, z forward) to three.js (y up, camera looking down -z).
    pos[i * 3] = view.getFloat32(o, true);
    pos[i * 3 + 1] = -view.getFloat32(o + 4, true);
    pos[i * 3 + 2] = -view.getFloat32(o + 8, true);
    for (let k = 0; k < 3; k++) col[i * 3 + k] = view.getUint8(o + 12 + k) / 255;
  }
  return { n, pos, col };
}

// The object's oriented box as a wireframe, in the same flip of the optical frame as the points:
// a half turn about x, which maps a quaternion (x, y, z, w) to (x, -y, -z, w).
function orientedBoxLines(box) {
  const [ex, ey, ez] = box.extents;
  const lines = new THREE.LineSegments(new THREE.EdgesGeometry(new THREE.BoxGeometry(ex, ey, ez)), new THREE.LineBasicMaterial({ color: 0x35d07f }));
  const [cx, cy, cz] = box.centre;
  const [qx, qy, qz, qw] = box.rotation;
  lines.position.set(cx, -cy, -cz);
  lines.quaternion.set(qx, -qy, -qz, qw);
  return lines;
}

let three = null;
function showCloud(buf, box) {
  const { n, pos, col } = parsePly(buf);
  const panel = $("cloud-panel");
  panel.hidden = false;
  const canvas = $("cloud");
  if (!three) {
    const renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
    const camera = new THREE.PerspectiveCamera(50, canvas.width / canvas.height, 0.01, 50);
    const controls = new OrbitControls(camera, canvas);
    const scene = new THREE.Scene();
    scene.background = new THREE.Color(0x111111);
    three = { renderer, camera, controls, scene, points: null, box: null };
    controls.addEventListener("change", () => renderer.render(scene, camera));
  }
  const geom = new THREE.BufferGeometry();
  geom.setAttribute("position", new THREE.BufferAttribute(pos, 3));
  geom.setAttribute("color", new THREE.BufferAttribute(col, 3));
  geom.computeBoundingSphere();
  if (three.points) three.scene.remove(three.points);
  three.points = new THREE.Points(geom, new THREE.PointsMaterial({ size: 0.004, vertexColors: true }));
  three.scene.add(three.points);
  if (three.box) three.scene.remove(three.box);
  three.box = box ? orientedBoxLines(box) : null;
  if (three.box) three.scene.add(three.box);
  window.zsgDemo.orientedBox = box ? { position: three.box.position.toArray(), quaternion: three.box.quaternion.toArray() } : null;
  const { center, radius } = geom.boundingSphere;
  three.controls.target.copy(center);
  three.camera.position.set(center.x, center.y + radius * 0.6, center.z + radius * 3);
  three.controls.update();
  three.renderer.render(three.scene, three.camera);
  window.zsgDemo.rendered3d = n > 0;
  if (state.lastPly) URL.revokeObjectURL(state.lastPly);
  state.lastPly = URL.createObjectURL(new Blob([buf], { type: "application/x-ply" }));
  $("download").href = state.lastPly;
}

// ---------------------------------------------------------------- live webcam over /ws

function frameMessage(id, jpeg) {
  const header = new ArrayBuffer(36);
  const v = new DataView(header);
  [..."ZSGF"].forEach((c, i) => v.setUint8(i, c.charCodeAt(0)));
  v.setUint8(4, 1); // version
  v.setUint8(5, 0); // JPEG
  v.setUint8(6, 0); // no depth
  v.setBigUint64(8, BigInt(id), true);
  v.setBigUint64(16, BigInt(Math.round(performance.timeOrigin * 1000 + performance.now() * 1000)), true);
  v.setUint32(28, jpeg.byteLength, true);
  v.setUint32(32, 0, true);
  const out = new Uint8Array(36 + jpeg.byteLength);
  out.set(new Uint8Array(header), 0);
  out.set(new Uint8Array(jpeg), 36);
  return out;
}

async function startLive() {
  const video = document.createElement("video");
  let stream;
  try {
    stream = await navigator.mediaDevices.getUserMedia({ video: { width: 640, height: 480 } });
  } catch (err) {
    return showError(`No webcam: ${err.message}`);
  }
  video.srcObject = stream;
  await video.play();
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`, apiKey() ? ["zsg", `bearer.${apiKey()}`] : []);
  ws.binaryType = "arraybuffer";
  const grab = document.createElement("canvas");
  grab.width = video.videoWidth || 640;
  grab.height = video.videoHeight || 480;
  let id = 0;
  let inFlight = false;
  const times = [];
  const live = { ws, stream, running: true, captureNext: false };
  state.live = live;
  window.zsgDemo.live = { results: 0, rate: 0, boxes: [], captured: [] };
  $("live").textContent = "Stop live";
  $("live-capture").hidden = false;
  const send = () => {
    if (!live.running || ws.readyState !== WebSocket.OPEN) return;
    if (!inFlight) {
      grab.getContext("2d").drawImage(video, 0, 0, grab.width, grab.height);
      inFlight = true;
      grab.toBlob(async (b) => ws.send(frameMessage(id++, await b.arrayBuffer())), "image/jpeg", 0.8);
    }
    requestAnimationFrame(send);
  };
  ws.onopen = () => {
    ws.send(JSON.stringify({ type: "config", query: $("query").value || "the person", top_k: Number($("top-k").value) || 1 }));
    send();
  };
  ws.onmessage = async (e) => {
    if (typeof e.data !== "string") return;
    const m = JSON.parse(e.data);
    if (m.type === "error") showError(`${m.error_type}: ${m.error}`);
    if (m.type === "captured") {
      window.zsgDemo.live.captured.push(m.sample.id);
      $("live-status").textContent = `Captured frame ${m.frame_id} as ${m.sample.id}.`;
      return loadCaptures();
    }
    if (m.type !== "result") return;
    // The server's newest frame is the one just answered until the next is sent: a capture
    // asked for now records this frame with this box.
    const best = m.boxes[0];
    if (live.captureNext && best) {
      live.captureNext = false;
      ws.send(JSON.stringify({ type: "capture", boxes: [[best.x1, best.y1, best.x2, best.y2]] }));
    }
    inFlight = false;
    state.bitmap = await createImageBitmap(grab);
    draw(m.boxes, m.query);
    const now = performance.now();
    times.push(now);
    while (times.length && now - times[0] > 2000) times.shift();
    const rate = times.length / 2;
    Object.assign(window.zsgDemo.live, { results: window.zsgDemo.live.results + 1, rate, boxes: m.boxes });
    $("summary").textContent = `Live: ${rate.toFixed(1)} results/s · latency ${m.latency_ms.toFixed(0)} ms · frame ${m.frame_id}`;
  };
  $("live-capture").onclick = () => {
    live.captureNext = true;
    $("live-status").textContent = "Capturing the next answer that has a box…";
  };
  ws.onclose = () => stopLive();
  $("query").addEventListener("change", () => ws.readyState === WebSocket.OPEN && ws.send(JSON.stringify({ type: "config", query: $("query").value })));
}

function stopLive() {
  const live = state.live;
  if (!live) return;
  live.running = false;
  live.stream.getTracks().forEach((t) => t.stop());
  if (live.ws.readyState === WebSocket.OPEN) live.ws.close();
  state.live = null;
  $("live").textContent = "Live webcam";
  $("live-capture").hidden = true;
  $("live-status").textContent = "";
}

$("live").addEventListener("click", () => (state.live ? stopLive() : startLive()));

// ---------------------------------------------------------------- start

(async () => {
  renderRecent();
  await loadInfo();
  await loadSamples();
})();

// ---------------------------------------------------------------- teaching: samples and fine-tuning

// After an answer: keep it as a sample when it is right, or drag the right box when it is not.
let dragBox = null;

// Set from /info: a server beyond loopback without an admin key refuses every teaching route.
let teachingOff = false;

function teachReset() {
  $("teach").hidden = !window.zsgDemo.answer || teachingOff;
  $("save-box").hidden = true;
  $("view").classList.remove("drawing");
  $("teach-status").textContent = "";
  dragBox = null;
}

async function saveSample(boxes) {
  const answer = window.zsgDemo.answer;
  if (!answer) return showError("Ask about this image first: a sample is an answered frame and its box.");
  const f = new FormData();
  f.append("image", state.image, "image.png");
  // The phrase that was answered, not whatever the box holds now.
  f.append("query", answer.query);
  f.append("boxes", JSON.stringify(boxes));
  if (state.depth) f.append("depth", state.depth, "depth.png");
  const resp = await fetch("/captures", { method: "POST", body: f, headers: auth() });
  if (!resp.ok) return showError(await errorText(resp));
  const sample = await resp.json();
  $("teach-status").textContent = `Saved as ${sample.id}.`;
  await loadCaptures();
}

$("right").addEventListener("click", () => {
  const b = window.zsgDemo.answer?.boxes?.[0];
  saveSample(b ? [[b.x1, b.y1, b.x2, b.y2]] : []);
});

$("wrong").addEventListener("click", () => {
  $("view").classList.add("drawing");
  $("teach-status").textContent = "Drag the right box on the image, then save it.";
});

// Dragging on the image, in its own pixels (the canvas may be drawn smaller).
function imagePoint(e) {
  const c = $("view");
  const r = c.getBoundingClientRect();
  const scale = state.bitmap.width / r.width;
  return [Math.max(0, Math.min(state.bitmap.width, (e.clientX - r.left) * scale)), Math.max(0, Math.min(state.bitmap.height, (e.clientY - r.top) * scale))];
}

$("view").addEventListener("pointerdown", (e) => {
  if (!$("view").classList.contains("drawing")) return;
  const [x, y] = imagePoint(e);
  dragBox = { x0: x, y0: y, x1: x, y1: y, dragging: true };
});

$("view").addEventListener("pointermove", (e) => {
  if (!dragBox?.dragging) return;
  [dragBox.x1, dragBox.y1] = imagePoint(e);
  const b = [Math.min(dragBox.x0, dragBox.x1), Math.min(dragBox.y0, dragBox.y1), Math.max(dragBox.x0, dragBox.x1), Math.max(dragBox.y0, dragBox.y1)];
  draw([{ x1: b[0], y1: b[1], x2: b[2], y2: b[3], score: 1 }], "right box");
});

$("view").addEventListener("pointerup", () => {
  if (!dragBox?.dragging) return;
  dragBox.dragging = false;
  const b = [Math.min(dragBox.x0, dragBox.x1), Math.min(dragBox.y0, dragBox.y1), Math.max(dragBox.x0, dragBox.x1), Math.max(dragBox.y0, dragBox.y1)].map(Math.round);
  if (b[2] - b[0] < 2 || b[3] - b[1] < 2) return;
  window.zsgDemo.dragged = b;
  $("save-box").hidden = false;
});

$("save-box").addEventListener("click", () => window.zsgDemo.dragged && saveSample([window.zsgDemo.dragged]));

// The capture set: a thumbnail per sample, each deletable.
async function loadCaptures() {
  const resp = await fetch("/captures", { headers: auth() });
  if (!resp.ok) return;
  const list = await resp.json();
  window.zsgDemo.captures = list.count;
  $("capture-count").textContent = `(${list.count})`;
  const thumbs = $("thumbs");
  thumbs.replaceChildren();
  for (const s of list.samples.slice(-24)) {
    const item = document.createElement("div");
    item.className = "thumb";
    item.setAttribute("role", "listitem");
    const img = document.createElement("img");
    img.alt = s.query;
    img.title = `${s.id}: ${s.query}`;
    fetch(`/captures/${s.id}/image`, { headers: auth() }).then((r) => r.ok && r.blob()).then((b) => b && (img.src = URL.createObjectURL(b)));
    const del = document.createElement("button");
    del.textContent = "Delete";
    del.setAttribute("aria-label", `Delete sample ${s.id}`);
    del.disabled = teachingOff;
    del.addEventListener("click", async () => {
      await fetch(`/captures/${s.id}`, { method: "DELETE", headers: auth() });
      await loadCaptures();
    });
    item.append(img, del);
    thumbs.append(item);
  }
}

// Fine-tuning: start a job, follow it with a progress bar, and show the model it leaves serving.
async function followJob() {
  const resp = await fetch("/finetune", { headers: auth() });
  if (!resp.ok) return;
  const job = await resp.json();
  const p = job.progress || {};
  const bar = $("job-progress");
  bar.hidden = false;
  bar.value = p.steps ? (p.stage === "training" ? p.step / p.steps : ["quantizing", "scoring_after", "done"].includes(p.stage) ? 1 : 0) : 0;
  const eta = p.eta_s ? `, about ${Math.ceil(p.eta_s)} s left` : "";
  const loss = p.loss != null ? `, loss ${p.loss.toFixed(3)}` : "";
  window.zsgDemo.job = job;
  if (job.state === "running") {
    $("job-status").textContent = `Fine-tuning: ${p.stage || "starting"}${p.steps ? ` (step ${p.step} of ${p.steps}${loss}${eta})` : ""}`;
    setTimeout(followJob, 1000);
    return;
  }
  const r = p.report;
  const scores = r ? ` Held-out accuracy ${(r.before * 100).toFixed(0)}% → ${(r.after * 100).toFixed(0)}% (${r.n} queries).` : "";
  $("job-status").textContent = `${job.state}: ${job.message}.${scores}`;
  $("finetune").disabled = false;
  loadInfo();
}

$("finetune").addEventListener("click", async () => {
  showError("");
  const resp = await fetch("/finetune", { method: "POST", body: "{}", headers: { "Content-Type": "application/json", ...auth() } });
  if (!resp.ok) return showError(await errorText(resp));
  $("finetune").disabled = true;
  followJob();
});

// The header names the serving model's version (it changes when a fine-tuned one is deployed).
async function loadInfo() {
  try {
    const info = await (await fetch("/info")).json();
    teachingOff = info.administration === "off";
    window.zsgDemo.teachingOff = teachingOff;
    $("teach-off").hidden = !teachingOff;
    $("finetune").disabled = teachingOff;
    $("live-capture").disabled = teachingOff;
    if (teachingOff) teachReset();
    $("model").textContent = `model ${info.model} · ${info.input_size.join("×")} input · CLAHE ${info.clahe ? "on" : "off"}`;
  } catch {
    $("model").textContent = "model info unavailable";
  }
}

loadCaptures();
