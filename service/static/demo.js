// The demo page's logic: pick a frame (file, drop, sample or camera), post it to the service's /predict
// with the intrinsics, draw each pose over the frame, list the poses and the timings.
//
// Every request asks for score_threshold=0, so the score slider filters the last answer without posting
// again. Geometry follows the API: R maps model to camera (OpenCV frame), t in metres, and the box corners
// are projected with the same K that went with the frame. Pixels are continuous (pixel i covers [i, i+1)),
// which is also how a canvas addresses them, so a projected point is drawn where it falls.

const STORE_KEY = "tinypose.demo.v1"; // localStorage: preset, custom intrinsics, score threshold
const KEY_STORE = "tinypose.demo.apiKey"; // sessionStorage: the API key lives as long as the tab
const FIELDS = ["fx", "fy", "cx", "cy"];

// Overlay colours (CSS); the legend under the tables shows the same.
const COLOURS = {
  box: "#ffd400",
  estimated: "#ff9f1a",
  axes: ["#ff2a2a", "#22dd44", "#2f6bff"],
  centre: "#ff00ff",
  box2d: "rgba(220, 220, 220, 0.7)",
};

// Corner i of a model box takes the max x if i & 4, the max y if i & 2, the max z if i & 1.
const BOX_EDGES = [
  [0, 1], [1, 3], [3, 2], [2, 0], [4, 5], [5, 7], [7, 6], [6, 4], [0, 4], [1, 5], [2, 6], [3, 7],
];

// Intrinsics presets. A camera with a native size is scaled to the frame's size (the same sensor mode,
// resized); a field-of-view preset computes K for whatever size the frame has, principal point centred.
const FIXED_PRESETS = [
  {
    id: "ycbv",
    name: "YCB-Video camera (640×480)",
    width: 640, height: 480, fx: 1066.778, fy: 1067.487, cx: 312.9869, cy: 241.3109,
  },
];
const FOV_PRESETS = [
  { id: "webcam-60h", name: "Webcam, 60° horizontal field of view", horizontalDeg: 60 },
  { id: "webcam-78d", name: "Webcam, 78° diagonal field of view", diagonalDeg: 78 },
  { id: "phone-26mm", name: "Phone main camera (26 mm equivalent)", equivalentMm: 26 },
];
const CUSTOM = { id: "custom", name: "Custom (as typed)" };

const $ = (id) => document.getElementById(id);
const ui = {
  body: document.body,
  modelLine: $("model-line"),
  dropZone: $("drop-zone"),
  fileInput: $("file-input"),
  sampleButton: $("sample-button"),
  liveButton: $("live-button"),
  preset: $("preset"),
  presetHint: $("preset-hint"),
  score: $("score"),
  scoreValue: $("score-value"),
  apiKey: $("api-key"),
  error: $("error"),
  stage: $("stage"),
  canvas: $("canvas"),
  placeholder: $("placeholder"),
  status: $("status"),
  timings: document.querySelector("#timings tbody"),
  poses: document.querySelector("#poses tbody"),
  video: $("video"),
};
const context = ui.canvas.getContext("2d");

const state = {
  presets: [...FIXED_PRESETS, ...FOV_PRESETS, CUSTOM],
  presetId: "ycbv",
  custom: null, // {fx, fy, cx, cy} as typed, strings
  threshold: 0.15,
  objects: new Map(), // class_id -> the model's object entry from /v1/model
  frame: null, // {bitmap, blob, name, width, height}
  size: null, // {width, height} the intrinsics fields were filled for
  answer: null, // {response, K, roundTripMs} of the frame shown
  stillToken: 0, // a newer still request makes the older answer stale
  live: null, // {stopped, frames, stamps, stream}
};

// ---------------------------------------------------------------------------------------------------------
// Remembered settings

function loadStored() {
  try {
    const stored = JSON.parse(localStorage.getItem(STORE_KEY) || "{}");
    if (typeof stored.presetId === "string") state.presetId = stored.presetId;
    if (stored.custom && typeof stored.custom === "object") state.custom = stored.custom;
    if (Number.isFinite(stored.threshold)) state.threshold = stored.threshold;
  } catch {
    // unreadable or blocked storage: the defaults
  }
  ui.apiKey.value = sessionStorage.getItem(KEY_STORE) || "";
}

function store() {
  const remembered = { presetId: state.presetId, custom: state.custom, threshold: state.threshold };
  try {
    localStorage.setItem(STORE_KEY, JSON.stringify(remembered));
  } catch {
    // private mode or full storage: nothing is remembered
  }
}

// ---------------------------------------------------------------------------------------------------------
// Intrinsics

function presetById(id) {
  return state.presets.find((preset) => preset.id === id) || state.presets[0];
}

function fillPresetList() {
  ui.preset.replaceChildren(
    ...state.presets.map((preset) => new Option(preset.name, preset.id, false, preset.id === state.presetId)),
  );
  ui.preset.value = presetById(state.presetId).id;
}

// K of a preset for a frame of width x height (strings of plain numbers, as the form fields carry them).
function presetIntrinsics(preset, width, height) {
  let fx;
  let fy;
  let cx;
  let cy;
  let note = "";
  if (preset.fx !== undefined) {
    const sx = width / preset.width;
    const sy = height / preset.height;
    [fx, fy, cx, cy] = [preset.fx * sx, preset.fy * sy, preset.cx * sx, preset.cy * sy];
    if (sx !== 1 || sy !== 1) {
      note = `Scaled from ${preset.width}×${preset.height} to this ${width}×${height} frame.`;
      if (Math.abs(sx - sy) > 0.01 * sx) note += " The aspect ratio differs: calibrate this camera.";
    } else {
      note = `For ${width}×${height} frames.`;
    }
  } else {
    const diagonal = Math.hypot(width, height);
    let focal;
    if (preset.horizontalDeg) focal = width / 2 / Math.tan((preset.horizontalDeg * Math.PI) / 360);
    else if (preset.diagonalDeg) focal = diagonal / 2 / Math.tan((preset.diagonalDeg * Math.PI) / 360);
    else focal = (diagonal * preset.equivalentMm) / Math.hypot(36, 24);
    [fx, fy, cx, cy] = [focal, focal, width / 2, height / 2];
    note = `Approximate, for ${width}×${height} frames; a calibration gives better depth.`;
  }
  const spell = (value) => String(Math.round(value * 1e4) / 1e4);
  return { values: { fx: spell(fx), fy: spell(fy), cx: spell(cx), cy: spell(cy) }, note };
}

// Fill the fields from the chosen preset for the latest frame's size (the preset's own before any frame).
function applyPreset() {
  const preset = presetById(state.presetId);
  if (preset.id === CUSTOM.id) {
    if (state.custom) for (const name of FIELDS) $(name).value = state.custom[name] ?? "";
    ui.presetHint.textContent = "Your values, remembered in this browser.";
    return;
  }
  const width = state.size ? state.size.width : preset.width || 640;
  const height = state.size ? state.size.height : preset.height || 480;
  const { values, note } = presetIntrinsics(preset, width, height);
  for (const name of FIELDS) $(name).value = values[name];
  ui.presetHint.textContent = note;
}

// What is posted: the fields' text; what is drawn with: the same numbers.
function currentIntrinsics() {
  const text = Object.fromEntries(FIELDS.map((name) => [name, $(name).value.trim()]));
  const K = Object.fromEntries(FIELDS.map((name) => [name, Number(text[name])]));
  return { text, K };
}

// ---------------------------------------------------------------------------------------------------------
// Talking to the service (relative URLs: the page works behind a path prefix too)

class ServiceError extends Error {
  constructor(status, body, retryAfter) {
    const detail = body && typeof body.error === "string" ? body.error : `HTTP ${status}`;
    super(detail);
    this.status = status;
    this.field = body && body.field ? body.field : null;
    this.requestId = body && body.request_id ? body.request_id : null;
    this.retryAfterS = Number(retryAfter) || 1;
  }

  describe() {
    let text = `The service answered ${this.status}: ${this.message}`;
    if (this.field) text += ` (field: ${this.field})`;
    if (this.requestId) text += `\nrequest id ${this.requestId}`;
    return text;
  }
}

function authHeaders() {
  const key = ui.apiKey.value.trim();
  return key ? { "X-API-Key": key } : {};
}

async function readAnswer(response) {
  let body = null;
  try {
    body = await response.json();
  } catch {
    body = null;
  }
  if (!response.ok) throw new ServiceError(response.status, body, response.headers.get("Retry-After"));
  return body;
}

async function fetchModel() {
  try {
    const model = await readAnswer(await fetch("v1/model", { headers: authHeaders(), cache: "no-store" }));
    state.objects = new Map((model.objects || []).map((entry) => [entry.class_id, entry]));
    const input = `${model.input_width}×${model.input_height}`;
    const boxes = (model.objects || []).some((entry) => entry.box_size_m) ? "model boxes known" : "no model boxes";
    ui.modelLine.textContent = `${model.model_name} ${model.model_version} · input ${input} · `
      + `${model.class_names.length} classes · ${boxes} · ${(model.providers || []).join(", ")}`;
    clearError();
  } catch (error) {
    state.objects = new Map();
    ui.modelLine.textContent = "model details unavailable";
    showError(error);
  }
}

async function predict(blob, name, intrinsics) {
  const form = new FormData();
  form.append("image", blob, name);
  for (const field of FIELDS) if (intrinsics.text[field] !== "") form.append(field, intrinsics.text[field]);
  form.append("score_threshold", "0");
  const started = performance.now();
  const response = await fetch("predict", { method: "POST", body: form, headers: authHeaders() });
  const answer = await readAnswer(response);
  return { response: answer, K: intrinsics.K, roundTripMs: performance.now() - started };
}

// ---------------------------------------------------------------------------------------------------------
// Messages

function showError(error) {
  let text;
  if (error instanceof ServiceError) text = error.describe();
  else if (error instanceof TypeError) text = `Could not reach the service: ${error.message}`;
  else text = String(error && error.message ? error.message : error);
  ui.error.textContent = text;
  ui.error.hidden = false;
  ui.body.dataset.status = "error";
}

function clearError() {
  ui.error.hidden = true;
  ui.error.textContent = "";
}

// ---------------------------------------------------------------------------------------------------------
// Drawing

function project(point, K) {
  if (!(point[2] > 1e-6)) return null;
  return [(K.fx * point[0]) / point[2] + K.cx, (K.fy * point[1]) / point[2] + K.cy];
}

function toCamera(R, t, point) {
  return [0, 1, 2].map((row) => R[row][0] * point[0] + R[row][1] * point[1] + R[row][2] * point[2] + t[row]);
}

// The box to draw (model frame, metres) and the axis length: the model's own box when /v1/model gives it;
// else axes half the diameter long and no box; else a cube that would fill the 2D box at the object's depth.
function overlayGeometry(detection, K) {
  const entry = state.objects.get(detection.class_id);
  if (entry && entry.box_min_m && entry.box_size_m) {
    return { min: entry.box_min_m, size: entry.box_size_m, axis: 0.5 * Math.max(...entry.box_size_m), kind: "box" };
  }
  if (entry && entry.diameter_m) return { min: null, size: null, axis: 0.5 * entry.diameter_m, kind: "axes" };
  const [x0, y0, x1, y1] = detection.box_xyxy;
  const edge = (Math.max(1, 0.5 * (x1 - x0 + (y1 - y0))) * detection.depth_m) / Math.sqrt(K.fx * K.fy);
  return { min: [-edge / 2, -edge / 2, -edge / 2], size: [edge, edge, edge], axis: edge, kind: "estimated" };
}

function line(a, b, colour, width) {
  context.strokeStyle = colour;
  context.lineWidth = width;
  context.beginPath();
  context.moveTo(a[0], a[1]);
  context.lineTo(b[0], b[1]);
  context.stroke();
}

function drawPose(detection, K, width) {
  const R = detection.rotation;
  const t = detection.translation_m;
  const geometry = overlayGeometry(detection, K);
  const [x0, y0, x1, y1] = detection.box_xyxy;
  context.save();
  context.setLineDash([4 * width, 3 * width]);
  context.strokeStyle = COLOURS.box2d;
  context.lineWidth = 1;
  context.strokeRect(x0, y0, x1 - x0, y1 - y0);
  context.restore();
  if (geometry.min) {
    const corners = [];
    for (let i = 0; i < 8; i += 1) {
      const point = [0, 1, 2].map((axis) => geometry.min[axis] + (i & (4 >> axis) ? geometry.size[axis] : 0));
      corners.push(project(toCamera(R, t, point), K));
    }
    if (corners.every(Boolean)) {
      const colour = geometry.kind === "box" ? COLOURS.box : COLOURS.estimated;
      for (const [a, b] of BOX_EDGES) line(corners[a], corners[b], colour, width);
    }
  }
  const origin = project(t, K);
  if (!origin) return;
  for (let axis = 0; axis < 3; axis += 1) {
    const tip = project(toCamera(R, t, [0, 1, 2].map((i) => (i === axis ? geometry.axis : 0))), K);
    if (tip) line(origin, tip, COLOURS.axes[axis], width + 1);
  }
}

// The projected object origin, drawn after every box, axis and label so that none hides it.
function drawCentre(detection, K, width) {
  const origin = project(detection.translation_m, K);
  if (!origin) return;
  context.fillStyle = COLOURS.centre;
  context.strokeStyle = "#000";
  context.lineWidth = 1;
  context.beginPath();
  context.arc(origin[0], origin[1], 2.5 * width + 1.5, 0, 2 * Math.PI);
  context.fill();
  context.stroke();
}

// A label above its 2D box, moved down past the labels already placed so that none covers another.
function drawLabel(detection, index, width, placed) {
  const [x0, y0] = detection.box_xyxy;
  const text = `${index + 1} ${detection.label} ${detection.score.toFixed(2)}`;
  context.font = `${11 + 2 * width}px system-ui, sans-serif`;
  const labelWidth = context.measureText(text).width + 6;
  const height = 14 + 2 * width;
  const x = Math.max(0, Math.min(x0, ui.canvas.width - labelWidth));
  let y = Math.max(0, y0 - height);
  const overlaps = (other) => x < other.x + other.w && other.x < x + labelWidth
    && y < other.y + other.h && other.y < y + height;
  for (let tries = 0; tries < placed.length + 1; tries += 1) {
    const hit = placed.find(overlaps);
    if (!hit) break;
    y = hit.y + hit.h + 1;
  }
  y = Math.min(y, ui.canvas.height - height);
  placed.push({ x, y, w: labelWidth, h: height });
  context.fillStyle = "rgba(0, 0, 0, 0.65)";
  context.fillRect(x, y, labelWidth, height);
  context.fillStyle = "#fff";
  context.textBaseline = "middle";
  context.fillText(text, x + 3, y + height / 2);
}

function shownDetections() {
  if (!state.answer) return [];
  return state.answer.response.detections.filter((detection) => detection.score >= state.threshold);
}

function render() {
  const frame = state.frame;
  if (!frame) return;
  ui.canvas.width = frame.width;
  ui.canvas.height = frame.height;
  context.drawImage(frame.bitmap, 0, 0);
  ui.canvas.classList.remove("empty");
  ui.placeholder.hidden = true;
  const shown = shownDetections();
  const width = Math.max(1, Math.round(Math.max(frame.width, frame.height) / 400));
  if (state.answer) {
    for (const detection of shown) drawPose(detection, state.answer.K, width);
    const placed = [];
    shown.forEach((detection, index) => drawLabel(detection, index, width, placed));
    for (const detection of shown) drawCentre(detection, state.answer.K, width);
  }
  fillPoseTable(shown);
  ui.body.dataset.drawn = String(shown.length);
}

function cell(text, className) {
  const element = document.createElement("td");
  element.textContent = text;
  if (className) element.className = className;
  return element;
}

function fillPoseTable(shown) {
  const rows = shown.map((detection, index) => {
    const row = document.createElement("tr");
    const label = detection.obj_id == null ? detection.label : `${detection.label} (${detection.obj_id})`;
    row.append(cell(String(index + 1)), cell(label), cell(detection.score.toFixed(3)));
    for (const value of detection.translation_m) row.append(cell(value.toFixed(4)));
    for (const value of detection.quaternion_xyzw) row.append(cell(value.toFixed(4)));
    return row;
  });
  ui.poses.replaceChildren(...rows);
}

function fillTimings(answer, live) {
  const timings = answer.response.timings;
  const rows = [
    ["decode", timings.decode_ms],
    ["preprocess", timings.preprocess_ms],
    ["queue", timings.queue_ms],
    ["inference", timings.inference_ms],
    ["postprocess", timings.postprocess_ms],
    ["server total", timings.total_ms],
    ["round trip (browser)", answer.roundTripMs],
  ].map(([name, value]) => {
    const row = document.createElement("tr");
    const head = document.createElement("th");
    head.textContent = name;
    head.scope = "row";
    row.append(head, cell(value.toFixed(1)));
    return row;
  });
  ui.timings.replaceChildren(...rows);
  const total = answer.response.detections.length;
  const size = `${answer.response.image.width}×${answer.response.image.height}`;
  let text = `${shownDetections().length} of ${total} detections shown · ${size} · request ${answer.response.request_id}`;
  if (live) text = `live: ${live.frames} frames, ${live.fps.toFixed(1)} fps · ${text}`;
  ui.status.textContent = text;
}

// ---------------------------------------------------------------------------------------------------------
// Still frames: a file, a drop, the sample

// A new frame size refills the intrinsics from the preset (a custom K stays as typed).
function useSize(width, height) {
  if (state.size && state.size.width === width && state.size.height === height) return;
  state.size = { width, height };
  applyPreset();
}

function setFrame(bitmap, blob, name) {
  if (state.frame && state.frame.bitmap !== bitmap) state.frame.bitmap.close();
  state.frame = { bitmap, blob, name, width: bitmap.width, height: bitmap.height };
}

async function useStill(blob, name) {
  stopLive();
  let bitmap;
  try {
    bitmap = await createImageBitmap(blob);
  } catch {
    // The browser cannot show it; the service may still read it (and says why not if it cannot).
    bitmap = null;
  }
  state.answer = null;
  if (bitmap) {
    useSize(bitmap.width, bitmap.height);
    setFrame(bitmap, blob, name);
    render();
  }
  await postStill(blob, name);
}

async function postStill(blob, name) {
  const token = ++state.stillToken;
  ui.body.dataset.status = "posting";
  ui.status.textContent = "posting…";
  try {
    const answer = await predict(blob, name, currentIntrinsics());
    if (token !== state.stillToken) return;
    state.answer = answer;
    clearError();
    render();
    fillTimings(answer, null);
    ui.body.dataset.status = "drawn";
  } catch (error) {
    if (token !== state.stillToken) return;
    state.answer = null;
    render();
    ui.status.textContent = "";
    showError(error);
  }
}

async function useSample() {
  try {
    const sample = await readAnswer(await fetch("demo/sample.json", { cache: "no-store" }));
    const blob = await (await fetch(sample.image, { cache: "no-store" })).blob();
    selectPreset("sample");
    await useStill(blob, "sample_frame.jpg");
  } catch (error) {
    showError(error);
  }
}

async function offerSample() {
  try {
    const sample = await readAnswer(await fetch("demo/sample.json", { cache: "no-store" }));
    state.presets.splice(FIXED_PRESETS.length, 0, {
      id: "sample",
      name: `Sample frame (${sample.width}×${sample.height})`,
      width: sample.width, height: sample.height, fx: sample.fx, fy: sample.fy, cx: sample.cx, cy: sample.cy,
    });
    fillPresetList();
    ui.sampleButton.hidden = false;
  } catch {
    // not shipped with this installation: no sample button
  }
}

function selectPreset(id) {
  state.presetId = presetById(id).id;
  ui.preset.value = state.presetId;
  store();
  applyPreset();
}

// ---------------------------------------------------------------------------------------------------------
// Live mode: one frame in flight at a time, the next captured as soon as the answer is drawn

const sleep = (ms) => new Promise((resolve) => setTimeout(resolve, ms));

async function encodeJpeg(bitmap) {
  if (typeof OffscreenCanvas !== "undefined") {
    const canvas = new OffscreenCanvas(bitmap.width, bitmap.height);
    canvas.getContext("2d").drawImage(bitmap, 0, 0);
    return canvas.convertToBlob({ type: "image/jpeg", quality: 0.85 });
  }
  const canvas = document.createElement("canvas");
  canvas.width = bitmap.width;
  canvas.height = bitmap.height;
  canvas.getContext("2d").drawImage(bitmap, 0, 0);
  return new Promise((resolve) => canvas.toBlob(resolve, "image/jpeg", 0.85));
}

async function startLive() {
  if (!navigator.mediaDevices || !navigator.mediaDevices.getUserMedia) {
    showError("This page cannot use a camera here: browsers allow it on https:// or on http://localhost only.");
    return;
  }
  let stream;
  try {
    stream = await navigator.mediaDevices.getUserMedia({
      video: { width: { ideal: 640 }, height: { ideal: 480 } },
      audio: false,
    });
  } catch (error) {
    showError(`The camera is not available: ${error.message || error.name}`);
    return;
  }
  state.stillToken += 1; // a still answer still on its way is no longer wanted
  const live = { stopped: false, frames: 0, stamps: [], fps: 0, stream };
  state.live = live;
  ui.video.srcObject = stream;
  await ui.video.play();
  ui.liveButton.textContent = "Stop camera";
  ui.liveButton.classList.add("active");
  ui.body.dataset.status = "live";
  ui.body.dataset.frames = "0";
  clearError();
  liveLoop(live);
}

function stopLive() {
  const live = state.live;
  if (!live) return;
  live.stopped = true;
  for (const track of live.stream.getTracks()) track.stop();
  ui.video.srcObject = null;
  state.live = null;
  ui.liveButton.textContent = "Start camera";
  ui.liveButton.classList.remove("active");
  if (ui.body.dataset.status === "live") ui.body.dataset.status = "stopped";
}

async function liveLoop(live) {
  while (!live.stopped) {
    if (!ui.video.videoWidth) {
      await sleep(30);
      continue;
    }
    const bitmap = await createImageBitmap(ui.video);
    const blob = await encodeJpeg(bitmap);
    useSize(bitmap.width, bitmap.height);
    let answer;
    try {
      answer = await predict(blob, "camera.jpg", currentIntrinsics());
    } catch (error) {
      bitmap.close();
      if (live.stopped) return;
      if (error instanceof ServiceError && error.status === 503) {
        await sleep(1000 * error.retryAfterS); // overloaded or draining: try again when told
        continue;
      }
      stopLive();
      showError(error);
      return;
    }
    if (live.stopped) {
      bitmap.close();
      return;
    }
    setFrame(bitmap, blob, "camera.jpg");
    state.answer = answer;
    live.frames += 1;
    live.stamps.push(performance.now());
    if (live.stamps.length > 11) live.stamps.shift();
    const span = live.stamps[live.stamps.length - 1] - live.stamps[0];
    live.fps = live.stamps.length > 1 ? ((live.stamps.length - 1) * 1000) / span : 0;
    render();
    fillTimings(answer, live);
    ui.body.dataset.frames = String(live.frames);
  }
}

// ---------------------------------------------------------------------------------------------------------
// Wiring

function showThreshold() {
  ui.score.value = String(state.threshold);
  ui.scoreValue.textContent = state.threshold.toFixed(2);
}

function wire() {
  ui.fileInput.addEventListener("change", () => {
    const file = ui.fileInput.files && ui.fileInput.files[0];
    if (file) useStill(file, file.name);
    ui.fileInput.value = "";
  });
  for (const zone of [ui.dropZone, ui.stage]) {
    zone.addEventListener("dragover", (event) => {
      event.preventDefault();
      zone.classList.add("over");
    });
    zone.addEventListener("dragleave", () => zone.classList.remove("over"));
    zone.addEventListener("drop", (event) => {
      event.preventDefault();
      zone.classList.remove("over");
      const file = event.dataTransfer && event.dataTransfer.files[0];
      if (file) useStill(file, file.name);
    });
  }
  ui.sampleButton.addEventListener("click", useSample);
  ui.liveButton.addEventListener("click", () => (state.live ? stopLive() : startLive()));
  ui.preset.addEventListener("change", () => {
    selectPreset(ui.preset.value);
    if (!state.live && state.frame) postStill(state.frame.blob, state.frame.name);
  });
  for (const name of FIELDS) {
    $(name).addEventListener("input", () => {
      state.custom = currentIntrinsics().text;
      if (state.presetId !== CUSTOM.id) {
        state.presetId = CUSTOM.id;
        ui.preset.value = CUSTOM.id;
        ui.presetHint.textContent = "Your values, remembered in this browser.";
      }
      store();
    });
    $(name).addEventListener("change", () => {
      if (!state.live && state.frame) postStill(state.frame.blob, state.frame.name);
    });
  }
  ui.score.addEventListener("input", () => {
    state.threshold = Number(ui.score.value);
    showThreshold();
    store();
    render();
    if (state.answer) fillTimings(state.answer, state.live);
  });
  ui.apiKey.addEventListener("change", () => {
    const key = ui.apiKey.value.trim();
    if (key) sessionStorage.setItem(KEY_STORE, key);
    else sessionStorage.removeItem(KEY_STORE);
    fetchModel();
  });
}

async function main() {
  loadStored();
  fillPresetList();
  showThreshold();
  ui.canvas.classList.add("empty");
  wire();
  await offerSample();
  fillPresetList();
  applyPreset();
  await fetchModel();
  if (ui.body.dataset.status === "loading") ui.body.dataset.status = "idle";
}

main();
