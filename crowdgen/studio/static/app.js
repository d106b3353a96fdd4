// crowdgen studio page: a three.js view of the exported .glb, sliders that send one attribute and
// receive the changed vertex rows, locks, live synthesis (server-sent events), history, save, export.
import { THREE, OrbitControls, GLTFLoader } from "./vendor/three-bundle.js";

const $ = (sel) => document.querySelector(sel);
const state = { project: null, name: null, char: null, version: -1, meshes: {}, mode: "head", lod: 0,
                running: false, source: null, trace: [], best: [] };
// What the browser test and the benchmark read back (docs/studio.md).
const studio = window.studio = { ready: false, latencies: [], parts: [], renderMs: [], events: [], firstView: null, loads: 0 };

// ------------------------------------------------------------------ 3D view
const canvas = $("#three");
// no MSAA: without a GPU the browser draws with SwiftShader on the CPU, where 4× samples cost most of a frame
const renderer = new THREE.WebGLRenderer({ canvas, antialias: false, preserveDrawingBuffer: false });
const fullRatio = Math.min(window.devicePixelRatio, 2);
renderer.setPixelRatio(fullRatio);
// Without a GPU (SwiftShader draws on the CPU, ~150-200 ms a frame at full size on a busy 2-core machine)
// a drag renders at a third of the resolution, full again on release.
const gl = renderer.getContext(), info = gl.getExtension("WEBGL_debug_renderer_info");
const software = /swiftshader|llvmpipe|software/i.test(info ? gl.getParameter(info.UNMASKED_RENDERER_WEBGL) : "");
studio.software = software;
function dragResolution(on) {
  const ratio = on && software ? fullRatio / 3 : fullRatio;
  if (renderer.getPixelRatio() !== ratio) { renderer.setPixelRatio(ratio); requestRender(); }
}
renderer.outputColorSpace = THREE.SRGBColorSpace;
const scene = new THREE.Scene();
scene.background = new THREE.Color(0xd9dde3);
scene.add(new THREE.HemisphereLight(0xffffff, 0x8a8580, 1.6));
const sun = new THREE.DirectionalLight(0xffffff, 2.2);
sun.position.set(0.6, 1.2, 1.5);
scene.add(sun);
const camera = new THREE.PerspectiveCamera(30, 1, 0.01, 200);
const controls = new OrbitControls(camera, canvas);
controls.addEventListener("change", () => requestRender());
let content = new THREE.Group();
scene.add(content);
let pending = false;
const afterFrame = [];

function requestRender(done) {
  if (done) afterFrame.push(done);
  if (pending) return;
  pending = true;
  requestAnimationFrame(() => {
    pending = false;
    resize();
    const t = performance.now();
    renderer.render(scene, camera);
    studio.renderMs.push(performance.now() - t);
    const calls = afterFrame.splice(0);
    // the frame is on screen by the next animation frame
    if (calls.length) requestAnimationFrame(() => calls.forEach((f) => f()));
  });
}

function resize() {
  const w = canvas.clientWidth, h = canvas.clientHeight;
  if (canvas.width !== Math.floor(w * renderer.getPixelRatio()) || canvas.height !== Math.floor(h * renderer.getPixelRatio())) {
    renderer.setSize(w, h, false);
    camera.aspect = w / Math.max(h, 1);
    camera.updateProjectionMatrix();
  }
}
window.addEventListener("resize", () => requestRender());

function frame(object, distance = 2.2) {
  const box = new THREE.Box3().setFromObject(object);
  const centre = box.getCenter(new THREE.Vector3()), size = box.getSize(new THREE.Vector3());
  const r = Math.max(size.x, size.y, size.z);
  controls.target.copy(centre);
  camera.position.set(centre.x + r * 0.35, centre.y + r * 0.1, centre.z + r * distance);
  camera.near = r / 100; camera.far = r * 100;
  camera.updateProjectionMatrix();
  controls.update();
}

function show(object, distance) {
  scene.remove(content);
  content.traverse((o) => { if (o.geometry) o.geometry.dispose(); });
  content = object;
  scene.add(content);
  frame(content, distance);
  requestRender();
}

const loader = new GLTFLoader();
const parse = (buffer) => new Promise((ok, fail) => loader.parse(buffer, "", ok, fail));

// ------------------------------------------------------------------ requests
function message(text, ok = false) {
  const m = $("#message");
  m.textContent = text; m.hidden = !text; m.className = ok ? "ok" : "";
  if (ok) setTimeout(() => { if (m.textContent === text) m.hidden = true; }, 4000);
}

async function call(path, body, { binary = false } = {}) {
  const opts = body === undefined ? {} : { method: "POST", headers: { "Content-Type": "application/json" },
                                             body: JSON.stringify(body) };
  const r = await fetch(path, opts);
  if (!r.ok) {
    let text = `${r.status} ${r.statusText}`;
    try { text = (await r.json()).error || text; } catch (e) { /* not JSON */ }
    const err = new Error(text); err.status = r.status; throw err;
  }
  return binary ? r : r.json();
}
async function checked(pending) {
  const r = await pending;
  if (!r.ok) { let text = `${r.status}`; try { text = (await r.json()).error || text; } catch (e) { /* not JSON */ } throw new Error(text); }
  return r;
}
const charPath = (suffix = "") => `/api/characters/${encodeURIComponent(state.name)}${suffix}`;
const guard = (f) => async (...a) => { try { return await f(...a); } catch (e) { message(e.message); } };

// ------------------------------------------------------------------ mesh updates
// Rows of parts in the server's layout (crowdgen.studio.edit.pack_rows): [{name, index, rows (k × 6)}].
function parseRows(buffer) {
  const view = new DataView(buffer), out = [];
  let at = 0;
  const parts = view.getUint32(at, true); at += 4;
  for (let p = 0; p < parts; p++) {
    const len = view.getUint32(at, true); at += 4;
    const name = new TextDecoder().decode(new Uint8Array(buffer, at, len)); at += len + ((4 - (len % 4)) % 4);
    const count = view.getUint32(at, true); at += 4;
    const index = new Uint32Array(buffer, at, count); at += 4 * count;
    const rows = new Float32Array(buffer, at, count * 6); at += 24 * count;
    out.push({ name, index, rows });
  }
  return out;
}

// The part's position and normal attributes, when its mesh holds every row of `index`.
function partAttributes(name, index) {
  const mesh = state.meshes[name];
  if (!mesh || !index.length) return null;
  const pos = mesh.geometry.attributes.position;
  if (index[index.length - 1] >= pos.count) return null;
  return { mesh, pos, nrm: mesh.geometry.attributes.normal };
}

function applyDelta(buffer) {
  for (const { name, index, rows } of parseRows(buffer)) {
    const a = partAttributes(name, index);
    if (!a) continue;
    const { pos, nrm } = a;
    for (let k = 0; k < index.length; k++) {
      const i = index[k] * 3, r = k * 6;
      pos.array[i] = rows[r]; pos.array[i + 1] = rows[r + 1]; pos.array[i + 2] = rows[r + 2];
      if (nrm) { nrm.array[i] = rows[r + 3]; nrm.array[i + 1] = rows[r + 4]; nrm.array[i + 2] = rows[r + 5]; }
    }
    pos.needsUpdate = true;
    if (nrm) nrm.needsUpdate = true;
    a.mesh.geometry.computeBoundingSphere();
  }
}

// ------------------------------------------------------------------ drag preview
// While a geometry slider is dragged the page moves the head itself: the head is linear in an
// attribute's β, so the server sends once what one unit moves (GET …/direction: position change, and
// the normals' change) and every input event is drawn in the next frame with no request. Releasing
// the slider sends the value, and the server's exact rows (normals, hair) replace the preview.
const directions = new Map();  // attribute → {version, value, parts: [{a, index, rows, base}]} or a pending promise

// The attribute's direction when it was read on the mesh the page holds now (every mesh update
// brings a new version, so an older one is stale), else null.
function readyDirection(name) {
  const d = directions.get(name);
  return d && !(d instanceof Promise) && d.version === state.version && state.mode === "head" ? d : null;
}

function prefetchDirection(name) {
  if (state.mode !== "head" || sliders[name].kind !== "geometry" || readyDirection(name) ||
      directions.get(name) instanceof Promise) return;
  const version = state.version;
  const request = call(charPath(`/direction?attribute=${encodeURIComponent(name)}`), undefined, { binary: true })
    .then(async (r) => {
      const buffer = await r.arrayBuffer();
      if (Number(r.headers.get("X-Mesh-Version")) !== version || state.version !== version) {  // the head moved
        directions.delete(name);
        return dropWaiting(name);
      }
      const parts = [];
      for (const { name: part, index, rows } of parseRows(buffer)) {
        const a = partAttributes(part, index);
        if (!a) continue;
        const base = new Float32Array(index.length * 6);  // position and normal of each row now
        for (let k = 0; k < index.length; k++) {
          const i = index[k] * 3;
          for (let c = 0; c < 3; c++) { base[k * 6 + c] = a.pos.array[i + c]; base[k * 6 + 3 + c] = a.nrm ? a.nrm.array[i + c] : 0; }
        }
        parts.push({ a, index, rows, base });
      }
      directions.set(name, { version, value: Number(r.headers.get("X-Value")), parts });
      if (waiting && waiting.name === name) { const w = waiting; waiting = null; previewDrag(w.name, w.value); }
    })
    .catch(() => { directions.delete(name); dropWaiting(name); });
  directions.set(name, request);
}

// The direction a drag waited for will not come: its last value goes to the server after all.
function dropWaiting(name) {
  if (!waiting || waiting.name !== name) return;
  const w = waiting, times = leavePreview();
  inputs.push(...times);
  queued = { name: w.name, value: w.value, commit: false, t0: times.length ? times[times.length - 1] : performance.now() };
  if (!inFlight) sendDrag();
}

// Ends a wait for a direction; the times of the input events it held.
function leavePreview() {
  waiting = null;
  return previewInputs.splice(0);
}

// Moves the head to the slider's value along the attribute's direction, for the input events in
// previewInputs; false when no direction is ready.
function previewDrag(name, value) {
  const d = readyDirection(name);
  if (!d) return false;
  const step = value - d.value;
  for (const { a, index, rows, base } of d.parts) {
    const { pos, nrm } = a;
    for (let k = 0; k < index.length; k++) {
      const i = index[k] * 3, r = k * 6;
      for (let c = 0; c < 3; c++) pos.array[i + c] = base[r + c] + step * rows[r + c];
      if (nrm) {
        const x = base[r + 3] + step * rows[r + 3], y = base[r + 4] + step * rows[r + 4], z = base[r + 5] + step * rows[r + 5];
        const n = Math.hypot(x, y, z) || 1;
        nrm.array[i] = x / n; nrm.array[i + 1] = y / n; nrm.array[i + 2] = z / n;
      }
    }
    pos.needsUpdate = true;
    if (nrm) nrm.needsUpdate = true;
  }
  if (!previewTimed) {  // one timing per frame, for every input it shows
    previewTimed = true;
    requestRender(() => {
      previewTimed = false;
      const now = performance.now(), shown = previewInputs.splice(0);
      shown.forEach((t) => studio.latencies.push(now - t));
      studio.parts.push({ request: 0, screen: now - shown[shown.length - 1], superseded: shown.length - 1, preview: true });
    });
  } else requestRender();
  return true;
}
const previewInputs = [];  // input events moved by the preview whose frame is not on screen yet
let previewTimed = false;  // a frame that will time them is asked for
let waiting = null;  // {name, value}: the last drag input of a slider whose direction is on its way
studio.previewReady = (name) => readyDirection(name) !== null;

async function fetchMesh(query) {
  if (state.mode !== "head") return;
  const r = await call(charPath(`/mesh?base=${state.version}&${query}`), undefined, { binary: true });
  state.version = Number(r.headers.get("X-Mesh-Version"));
  applyDelta(await r.arrayBuffer());
  requestRender();
}

async function loadHead() {
  const t0 = performance.now();
  const booted = window.boot && window.boot.glb;  // the first face, asked for by the page's inline script
  window.boot.glb = null;
  const r = booted ? await checked(booted) : await call(charPath("/face.glb"), undefined, { binary: true });
  state.version = Number(r.headers.get("X-Mesh-Version"));
  const gltf = await parse(await r.arrayBuffer());
  state.meshes = {};
  gltf.scene.traverse((o) => { if (o.isMesh) state.meshes[o.name] = o; });
  const keep = state.mode === "head" && content.userData.head === state.name;
  const camState = keep ? [camera.position.clone(), controls.target.clone()] : null;
  gltf.scene.userData.head = state.name;
  show(gltf.scene, 2.4);
  if (camState) { camera.position.copy(camState[0]); controls.target.copy(camState[1]); controls.update(); }
  $("#view-note").textContent = "head as exported (.glb); drag to orbit, wheel to zoom";
  $("#rig").hidden = true;
  requestRender(() => {
    studio.loads += 1;
    if (studio.firstView === null) { studio.firstView = performance.now() - t0; studio.readyAt = performance.now(); }
    studio.ready = true;
  });
}

// Sum of a part's vertex positions as the scene holds them (the test reads the mesh back with it).
studio.positionSum = (part = "skin") => {
  const mesh = state.meshes[part];
  if (!mesh) return null;
  const a = mesh.geometry.attributes.position.array;
  let s = 0; for (let i = 0; i < a.length; i++) s += a[i] * ((i % 7) + 1);
  return s;
};
studio.character = () => state.name;
studio.three = { renderer, requestRender, meshes: () => state.meshes };  // for the benchmark's frame timings

// ------------------------------------------------------------------ attributes
const sliders = {};
let inFlight = false, queued = null;
studio.dragging = () => inFlight || queued !== null;
const inputs = [];  // times of slider input events whose mesh is not on screen yet

function buildAttributes(list) {
  const root = $("#attributes");
  root.textContent = "";
  const regions = {};
  for (const a of list) {
    if (!regions[a.region]) {
      const d = document.createElement("details");
      d.innerHTML = `<summary>${a.region.replace("_", " ")}</summary>`;
      d.dataset.region = a.region;
      root.appendChild(d);
      regions[a.region] = d;
    }
    const row = document.createElement("div");
    row.className = "attr";
    row.dataset.search = `${a.name} ${a.label} ${a.region}`.toLowerCase();
    row.innerHTML = `<span class="name" title="${a.name} (${a.kind})">${a.label}</span>
      <input type="range" min="-1" max="1" step="0.01" value="0" data-attr="${a.name}">
      <span class="val">0</span><input type="checkbox" title="lock: the next synthesis keeps this value" data-lock="${a.name}">`;
    const range = row.querySelector("input[type=range]"), lock = row.querySelector("input[type=checkbox]");
    range.addEventListener("input", () => drag(a.name, Number(range.value), false));
    range.addEventListener("change", () => drag(a.name, Number(range.value), true));
    for (const ev of ["pointerenter", "pointerdown", "focus"]) range.addEventListener(ev, () => prefetchDirection(a.name));
    lock.addEventListener("change", guard(async () => {
      state.char = await call(charPath("/lock"), { name: a.name, locked: lock.checked });
      refresh();
    }));
    sliders[a.name] = { row, range, lock, val: row.querySelector(".val"), kind: a.kind };
    regions[a.region].appendChild(row);
  }
  root.querySelector("details").open = true;
}

$("#search").addEventListener("input", (e) => {
  const q = e.target.value.trim().toLowerCase();
  for (const d of document.querySelectorAll("#attributes details")) {
    let any = false;
    for (const row of d.querySelectorAll(".attr")) {
      const hit = !q || row.dataset.search.includes(q);
      row.hidden = !hit; any = any || hit;
    }
    d.hidden = !any; if (q) d.open = any;
  }
});

function drag(name, value, commit) {
  sliders[name].val.textContent = value.toFixed(2);
  dragResolution(!commit);
  const t0 = performance.now();
  if (!commit && !queued && !inFlight && sliders[name].kind === "geometry" && state.mode === "head") {
    // drawn here and sent on release; the first input waits for the slider's direction (one request)
    previewInputs.push(t0);
    if (previewDrag(name, value)) return;
    prefetchDirection(name);
    if (directions.get(name) instanceof Promise) { waiting = { name, value }; return; }
    previewInputs.pop();
  }
  if (commit) inputs.push(...leavePreview());  // a release while the direction was on its way
  else inputs.push(t0);
  queued = { name, value, commit: commit || (queued && queued.commit && queued.name === name), t0 };
  if (!inFlight) sendDrag();
}

async function sendDrag() {
  const q = queued; queued = null;
  if (!q) return;
  inFlight = true;
  try {
    const r = await call(charPath("/attribute"), { name: q.name, value: q.value, commit: q.commit, base: state.version },
                         { binary: true });
    state.version = Number(r.headers.get("X-Mesh-Version"));
    const tReply = performance.now();
    if (state.mode === "head") {
      applyDelta(await r.arrayBuffer());
      // every input event up to this request's is now on screen: its drag → screen latency
      const shown = inputs.filter((t) => t <= q.t0);
      inputs.splice(0, shown.length);
      requestRender(() => {
        const now = performance.now();
        shown.forEach((t) => studio.latencies.push(now - t));
        studio.parts.push({ request: tReply - q.t0, screen: now - tReply, superseded: shown.length - 1 });
      });
    }
    if (q.commit) {
      state.char = await call(charPath());
      refresh();
      if (r.headers.get("X-Reload") === "texture" && state.mode === "head") await loadHead();
    }
  } catch (e) { message(e.message); } finally {
    inFlight = false;
    if (queued) sendDrag();
  }
}

// ------------------------------------------------------------------ characters and state
function buildCharacters() {
  const ul = $("#characters");
  ul.textContent = "";
  for (const c of state.project.characters) {
    const li = document.createElement("li");
    li.dataset.name = c.name;
    li.innerHTML = `${c.name} <span class="tag">${c.role} · ${Object.keys(c.impressions).join("+") || "—"}</span>`;
    li.addEventListener("click", guard(() => select(c.name)));
    ul.appendChild(li);
  }
}

function buildImpressions(types) {
  const root = $("#impressions");
  for (const t of types) {
    const row = document.createElement("div");
    row.className = "imp";
    row.innerHTML = `<span>${t}</span><input type="range" min="0" max="3" step="0.1" value="0" data-impression="${t}"><span class="w">0</span>`;
    const r = row.querySelector("input");
    r.addEventListener("input", () => { row.querySelector(".w").textContent = Number(r.value).toFixed(1); });
    root.appendChild(row);
  }
}

function settings() {
  const impressions = {};
  for (const r of document.querySelectorAll("[data-impression]")) {
    if (Number(r.value) > 0) impressions[r.dataset.impression] = Number(r.value);
  }
  const strength = $("#strength").value;
  return { impressions, strength, lambda: Number($("#lambda").value), expression: $("#expression").checked ? "resting" : "none",
           seed: Number($("#seed-salt").value) };
}

function refresh() {
  const c = state.char;
  if (!c) return;
  for (const li of document.querySelectorAll("#characters li")) li.classList.toggle("on", li.dataset.name === c.name);
  for (const [name, s] of Object.entries(sliders)) {
    const v = c.values[name] || 0;
    if (document.activeElement !== s.range) s.range.value = v;
    s.val.textContent = v.toFixed(2);
    const locked = name in c.locked;
    s.lock.checked = locked;
    s.row.classList.toggle("locked", locked);
  }
  for (const r of document.querySelectorAll("[data-impression]")) {
    const w = c.impressions[r.dataset.impression] || 0;
    r.value = w; r.parentElement.querySelector(".w").textContent = w.toFixed(1);
  }
  const strength = $("#strength");
  if (![...strength.options].some((o) => o.value === String(c.strength))) strength.add(new Option(String(c.strength)));
  strength.value = String(c.strength);
  $("#lambda").value = c.lambda;
  $("#expression").checked = c.expression !== "none";
  $("#seed-salt").value = c.seed_salt;
  $("#seed").textContent = `seed ${c.seed} · ${c.max_iterations} iterations`;
  $("#undo").disabled = state.running || c.history.pos === 0;
  $("#redo").disabled = state.running || c.history.pos >= c.history.labels.length - 1;
  $("#compare").disabled = c.history.pos === 0;
  const ol = $("#history");
  ol.textContent = "";
  c.history.labels.forEach((label, i) => {
    const li = document.createElement("li"); li.textContent = label; li.classList.toggle("on", i === c.history.pos);
    ol.appendChild(li);
  });
  if (!state.running) {
    $("#status").textContent = c.synthesized ? `synthesized: ${c.iterations} iterations` +
      (c.reached === false ? " (level not reached)" : "") : (c.label === "opened" ? "input face: not synthesized yet" :
      "edited since the last synthesis: Synthesize to see what a build makes");
    if (c.cost_trace.length) drawCost(c.cost_trace, bestOf(c.cost_trace));
  }
  scoresTable(c.scores_before, c.scores_after, c.validator);
}

function scoresTable(before, now, validator) {
  const tbody = $("#scores tbody");
  tbody.textContent = "";
  const targets = state.char ? state.char.impressions : {};
  for (const t of state.project.impression_types) {
    const tr = document.createElement("tr");
    tr.className = t in targets ? "target" : "";
    const f = (x) => (x === undefined || x === null ? "—" : Number(x).toFixed(3));
    tr.innerHTML = `<td>${t}</td><td>${f(before && before[t])}</td><td>${f(now && now[t])}</td><td>${f(validator && validator[t])}</td>`;
    tbody.appendChild(tr);
  }
}

const bestOf = (trace) => trace.reduce((out, c) => (out.push(Math.min(c, out.length ? out[out.length - 1] : c)), out), []);

function drawCost(trace, best) {
  const c = $("#cost"), g = c.getContext("2d");
  g.clearRect(0, 0, c.width, c.height);
  if (!trace.length) return;
  const lo = Math.min(...trace), hi = Math.max(...trace), n = Math.max(trace.length - 1, 1);
  const xy = (i, v) => [4 + (i / n) * (c.width - 8), c.height - 6 - ((v - lo) / Math.max(hi - lo, 1e-9)) * (c.height - 12)];
  for (const [line, colour] of [[trace, "#bbb"], [best, "#2f6fd6"]]) {
    g.strokeStyle = colour; g.lineWidth = 1.5; g.beginPath();
    line.forEach((v, i) => { const [x, y] = xy(i, v); if (i) g.lineTo(x, y); else g.moveTo(x, y); });
    g.stroke();
  }
  g.fillStyle = "#555"; g.fillText(`cost ${trace[trace.length - 1].toFixed(3)} (best ${best[best.length - 1].toFixed(3)})`, 6, 12);
}

async function select(name) {
  state.name = name;
  const head = state.mode === "head" ? loadHead() : null;  // the .glb and the state load side by side
  state.char = await call(charPath());
  refresh();
  if (head) await head; else await loadMode();
  // the input face's scores; loads what the first synthesis needs meanwhile
  call(charPath("/warm"), {}).then((r) => {
    studio.warmed = true;
    if (state.char && !state.char.synthesized && state.name === name) scoresTable(r.scores, null, null);
  }).catch(() => {});
}

// ------------------------------------------------------------------ synthesis
$("#synthesize").addEventListener("click", guard(async () => {
  await call(charPath("/synthesize"), settings());
  state.running = true; state.trace = []; state.best = [];
  $("#synthesize").disabled = true; $("#stop").disabled = false;
  $("#status").textContent = "queued";
  follow(state.name);
}));

$("#stop").addEventListener("click", guard(async () => { await call(charPath("/stop"), {}); }));

function follow(name) {
  if (state.source) state.source.close();
  const source = state.source = new EventSource(`/api/characters/${encodeURIComponent(name)}/events`);
  source.onmessage = guard(async (m) => {
    const e = JSON.parse(m.data);
    studio.events.push({ ...e, received: performance.now() });
    if (name !== state.name) return;
    if (e.type === "tick") {
      if (e.phase === "preparing") $("#status").textContent = `preparing the search… ${e.t.toFixed(1)} s`;
    } else if (e.type === "started") {
      $("#status").textContent = `searching: budget ${e.budget} iterations, seed ${e.seed}`;
    } else if (e.type === "progress") {
      state.trace.push(e.cost); state.best.push(e.best_cost);
      drawCost(state.trace, state.best);
      $("#status").textContent = `iteration ${e.iteration + 1} · cost ${e.cost.toFixed(3)} · best ${e.best_cost.toFixed(3)}`;
      if (e.scores) scoresTable(state.char.scores_before, e.scores, null);
      if (e.face) await fetchMesh("source=best");
    } else if (["done", "stopped", "failed"].includes(e.type)) {
      source.close(); state.source = null; state.running = false;
      $("#synthesize").disabled = false; $("#stop").disabled = true;
      state.char = await call(charPath());
      refresh();
      if (state.mode === "head") await loadHead(); else await loadMode();
      if (e.type === "done") message(`synthesized ${name} in ${e.seconds} s (${e.iterations} iterations)`, true);
      else message(e.message, e.type === "stopped");
      $("#status").textContent = e.type === "done" ? $("#status").textContent : e.message;
    }
  });
}

// ------------------------------------------------------------------ history, compare, save, export
async function historyStep(op) {
  state.char = await call(charPath(`/${op}`), {});
  refresh();
  if (state.mode === "head") await loadHead(); else await loadMode();
}
$("#undo").addEventListener("click", guard(() => historyStep("undo")));
$("#redo").addEventListener("click", guard(() => historyStep("redo")));
document.addEventListener("keydown", (e) => {
  if ((e.ctrlKey || e.metaKey) && e.key.toLowerCase() === "z" && e.target.tagName !== "INPUT") {
    e.preventDefault(); guard(() => historyStep(e.shiftKey ? "redo" : "undo"))();
  }
});
const compare = $("#compare");
const before = guard(async () => { compare.classList.add("on"); await fetchMesh(`source=history&index=${state.char.history.pos - 1}`); $("#view-note").textContent = "before: " + state.char.history.labels[state.char.history.pos - 1]; });
const after = guard(async () => { if (!compare.classList.contains("on")) return; compare.classList.remove("on"); await fetchMesh("source=current"); $("#view-note").textContent = "now: " + state.char.label; });
compare.addEventListener("pointerdown", before);
compare.addEventListener("pointerup", after);
compare.addEventListener("pointerleave", after);

$("#save").addEventListener("click", guard(async () => {
  const r = await call("/api/save", {});
  state.project = await call("/api/project");
  state.char = await call(charPath());
  refresh();
  message(r.saved.length ? `saved ${r.saved.join(", ")} into ${r.recipe} (previous version: ${r.backup})` : "nothing edited to save", true);
}));

for (const b of document.querySelectorAll("[data-export]")) {
  b.addEventListener("click", guard(async () => {
    b.disabled = true;
    try {
      const r = await call(charPath(`/export/${b.dataset.export}`), undefined, { binary: true });
      const name = (r.headers.get("Content-Disposition") || "").match(/filename="([^"]+)"/)[1];
      const a = document.createElement("a");
      a.href = URL.createObjectURL(await r.blob()); a.download = name;
      document.body.appendChild(a); a.click(); a.remove();
      message(`exported ${name}`, true);
    } finally { b.disabled = false; }
  }));
}

// ------------------------------------------------------------------ view modes: head, character (LODs, rig), scene
for (const b of document.querySelectorAll("[data-mode]")) {
  b.addEventListener("click", guard(async () => {
    document.querySelectorAll("[data-mode]").forEach((x) => x.classList.toggle("on", x === b));
    state.mode = b.dataset.mode; state.lod = Number(b.dataset.lod || 0);
    if (state.mode === "head") await loadHead(); else await loadMode();
  }));
}

async function loadMode() {
  if (state.mode === "scene") return loadScene();
  $("#view-note").textContent = "building the character as `crowdgen build` does…";
  const r = await call(charPath(`/character.glb?lod=${state.lod}`), undefined, { binary: true });
  const gltf = await parse(await r.arrayBuffer());
  show(gltf.scene, 2.6);
  $("#view-note").textContent = `character ${state.name}, ${state.lod ? "LOD " + state.lod : "full detail"}: glb/${state.char.prim_name}${state.lod ? "_lod" + state.lod : ""}.glb as the build writes it`;
  rig(gltf.scene);
}

function rig(root) {
  const meshes = [];
  root.traverse((o) => { if (o.isMesh && o.morphTargetDictionary && Object.keys(o.morphTargetDictionary).length) meshes.push(o); });
  const select = $("#rig-shape"), weight = $("#rig-weight");
  $("#rig").hidden = !meshes.length;
  if (!meshes.length) return;
  select.textContent = "";
  for (const n of Object.keys(meshes[0].morphTargetDictionary)) select.add(new Option(n));
  const apply = () => {
    for (const m of meshes) {
      m.morphTargetInfluences.fill(0);
      const k = m.morphTargetDictionary[select.value];
      if (k !== undefined) m.morphTargetInfluences[k] = Number(weight.value);
    }
    requestRender();
  };
  select.onchange = apply; weight.oninput = apply;
}

function loadScene() {
  const g = new THREE.Group();
  $("#rig").hidden = true;
  for (const b of state.project.boxes) {
    const m = new THREE.Mesh(new THREE.BoxGeometry(...b.size), new THREE.MeshStandardMaterial({ color: new THREE.Color(...b.colour) }));
    m.position.set(...b.center); m.rotation.y = (b.yaw || 0) * Math.PI / 180; g.add(m);
  }
  const pickable = [];
  for (const c of state.project.characters) {
    const on = c.name === state.name;
    const m = new THREE.Mesh(new THREE.CapsuleGeometry(0.22, 1.2, 4, 12),
                             new THREE.MeshStandardMaterial({ color: on ? 0x2f6fd6 : 0x8b8f99 }));
    m.position.set(c.position[0], 0.82, c.position[2]); m.userData.name = c.name;
    g.add(m); pickable.push(m);
  }
  show(g, 1.2);  // framed on the furniture and the characters, seen from above the camera's side
  const box = new THREE.Box3().setFromObject(g), centre = box.getCenter(new THREE.Vector3());
  const r = box.getSize(new THREE.Vector3()).length();
  camera.position.set(centre.x, centre.y + r * 0.9, centre.z + r * 0.55); controls.target.copy(centre); controls.update();
  const floor = new THREE.Mesh(new THREE.PlaneGeometry(r * 3, r * 3), new THREE.MeshStandardMaterial({ color: 0xb8b4ac }));
  floor.rotation.x = -Math.PI / 2; floor.position.set(centre.x, -0.002, centre.z); g.add(floor);  // under the scene's own
  $("#view-note").textContent = "scene: click a character to pick it";
  canvas.onclick = guard(async (ev) => {
    if (state.mode !== "scene") return;
    const rect = canvas.getBoundingClientRect();
    const ray = new THREE.Raycaster();
    ray.setFromCamera(new THREE.Vector2(((ev.clientX - rect.left) / rect.width) * 2 - 1, -((ev.clientY - rect.top) / rect.height) * 2 + 1), camera);
    const hit = ray.intersectObjects(pickable)[0];
    if (hit) { await select(hit.object.userData.name); loadScene(); }
  });
  requestRender();
}

// ------------------------------------------------------------------ start
guard(async () => {
  state.project = await (await checked(window.boot.project)).json();
  $("#recipe-name").textContent = `${state.project.recipe} — scene ${state.project.scene}` + (state.project.file ? ` (${state.project.file})` : " (no recipe file: save is off)");
  $("#save").disabled = !state.project.can_save;
  buildCharacters();
  buildImpressions(state.project.impression_types);
  const first = select(state.project.characters[0].name);  // requests out while the sliders are built
  buildAttributes(state.project.attributes);
  await first;
  refresh();
})();
