// The toonface page: make an avatar through the server's API (POST /api/avatars, then poll its
// status), or open a .glb from disk; view it, set its morph targets by hand, with presets, from a
// weights file, or live from the webcam.  window.toonface exposes the state to tests and scripts.
import * as THREE from "three";
import { Viewer } from "./viewer.js";
import { Live } from "./live.js";
import { parseWeights, HEAD_COLUMNS } from "./weights.js";

const BASE = window.TOONFACE_STATIC || "./";
const $ = (id) => document.getElementById(id);
const POLL_MS = 400;

// the morph-target groups of the slider panel, in order; the first matching rule wins
const GROUPS = [
  ["Eyes", (n) => n.startsWith("eye")],
  ["Brows", (n) => n.startsWith("brow")],
  ["Jaw", (n) => n.startsWith("jaw")],
  ["Mouth", (n) => n.startsWith("mouth")],
  ["Cheeks and nose", (n) => n.startsWith("cheek") || n.startsWith("nose")],
  ["Tongue", (n) => n.startsWith("tongue")],
  ["Visemes", (n) => n.startsWith("viseme_")],
  ["Other", () => true],
];

const LR = (name, v) => ({ [name + "Left"]: v, [name + "Right"]: v });
export const PRESETS = {
  smile: { ...LR("mouthSmile", 0.85), ...LR("cheekSquint", 0.45), ...LR("eyeSquint", 0.25), ...LR("mouthDimple", 0.3) },
  surprise: { browInnerUp: 0.9, ...LR("browOuterUp", 0.8), ...LR("eyeWide", 0.8), jawOpen: 0.45, mouthFunnel: 0.2 },
  angry: { ...LR("browDown", 0.9), ...LR("noseSneer", 0.6), ...LR("eyeSquint", 0.5), ...LR("mouthPress", 0.5), ...LR("mouthFrown", 0.4) },
  sad: { browInnerUp: 0.8, ...LR("mouthFrown", 0.8), ...LR("eyeSquint", 0.2), mouthShrugLower: 0.4, mouthPucker: 0.15 },
  kiss: { mouthPucker: 0.9, mouthFunnel: 0.3, ...LR("eyeBlink", 0.5) },
  tongue: { jawOpen: 0.4, tongueOut: 1.0 },
  blink: "blink",
  neutral: {},
};

const state = {
  viewer: null, live: null, sliders: new Map(), server: false, job: null, avatarURL: null,
  player: null, ready: false, loaded: 0, error: null, timings: {},
  blocked: [],   // requests the page's Content-Security-Policy refused (tasks-vision's usage logging)
};
window.toonface = state;
state.timings.modules = performance.now();   // the page's modules fetched and run
document.addEventListener("securitypolicyviolation", (e) => state.blocked.push(e.blockedURI));

function setStatus(text, error = false) {
  const el = $("status");
  el.textContent = text;
  el.classList.toggle("error", error);
  state.error = error ? text : null;
}

// ---------------------------------------------------------------- sliders
function buildSliders() {
  const box = $("sliders");
  box.textContent = "";
  state.sliders.clear();
  const names = state.viewer.morphNames();
  if (!names.length) {
    box.innerHTML = '<p class="note">This avatar has no morph targets.</p>';
    return;
  }
  const grouped = new Map(GROUPS.map(([g]) => [g, []]));
  for (const n of names) grouped.get(GROUPS.find(([, test]) => test(n))[0]).push(n);
  for (const [group, members] of grouped) {
    if (!members.length) continue;
    const det = document.createElement("details");
    det.open = group === "Mouth" || group === "Jaw";
    det.dataset.group = group;
    const sum = document.createElement("summary");
    sum.textContent = `${group} (${members.length})`;
    det.appendChild(sum);
    for (const n of members) {
      const row = document.createElement("label");
      row.className = "slider";
      const label = document.createElement("span");
      label.textContent = n;
      const input = document.createElement("input");
      Object.assign(input, { type: "range", min: 0, max: 1, step: 0.01, value: 0 });
      input.dataset.morph = n;
      const val = document.createElement("span");
      val.textContent = "0.00";
      input.addEventListener("input", () => {
        stopDrivers();
        state.viewer.setWeight(n, Number(input.value));
        val.textContent = Number(input.value).toFixed(2);
      });
      row.append(label, input, val);
      det.appendChild(row);
      state.sliders.set(n, { input, val });
    }
    box.appendChild(det);
  }
}

// reflect weights set by presets, files or the camera in the sliders (cheaply, a few times a second)
function syncSliders() {
  for (const [n, { input, val }] of state.sliders) {
    const w = state.viewer.getWeight(n) ?? 0;
    if (Math.abs(Number(input.value) - w) > 0.005) {
      input.value = w;
      val.textContent = w.toFixed(2);
    }
  }
}

function applyWeights(weights) {
  state.viewer.resetWeights();
  for (const [n, v] of Object.entries(weights)) state.viewer.setWeight(n, v);
  syncSliders();
}

// ---------------------------------------------------------------- drivers: presets, weights files, live
let blinkTimer = null;
function stopDrivers() {
  if (blinkTimer) cancelAnimationFrame(blinkTimer), blinkTimer = null;
  stopWeights();
}

function preset(name) {
  stopDrivers();
  if (state.live && state.live.running) toggleLive();
  const p = PRESETS[name];
  if (p !== "blink") return applyWeights(p);
  const t0 = performance.now();
  const step = () => {
    const t = (performance.now() - t0) / 1000;
    const v = t < 0.12 ? t / 0.12 : t < 0.2 ? 1 : Math.max(0, 1 - (t - 0.2) / 0.15);
    state.viewer.setWeight("eyeBlinkLeft", v);
    state.viewer.setWeight("eyeBlinkRight", v);
    syncSliders();
    blinkTimer = t < 0.36 ? requestAnimationFrame(step) : null;
  };
  step();
}

function stopWeights() {
  state.player = null;
  $("stopweights").disabled = true;
}

async function playWeightsFile(file) {
  let parsed;
  try {
    parsed = parseWeights(await file.text(), file.name);
  } catch (e) {
    $("weightsinfo").textContent = "";
    return setStatus(`${file.name}: ${e.message}`, true);
  }
  if (!state.viewer.root) return setStatus("open or make an avatar first", true);
  stopDrivers();
  if (state.live && state.live.running) toggleLive();
  const known = parsed.names.filter((n) => state.viewer.morphs.has(n) || HEAD_COLUMNS.includes(n));
  state.player = { ...parsed, t0: performance.now() };
  $("stopweights").disabled = false;
  $("weightsinfo").textContent = `${parsed.frames.length} frames at ${parsed.fps.toFixed(1)} fps, ` +
    `${known.length} of ${parsed.names.length} channels on this avatar`;
  setStatus(`playing ${file.name}`);
}

function stepWeights(now) {
  const p = state.player;
  if (!p) return;
  // rAF times can precede the performance.now() of the start; the take loops
  const i = Math.floor((Math.max(0, now - p.t0) / 1000) * p.fps) % p.frames.length;
  const f = p.frames[i];
  for (const n of p.names) if (!HEAD_COLUMNS.includes(n)) state.viewer.setWeight(n, Math.min(1, Math.max(0, f[n] ?? 0)));
  if (HEAD_COLUMNS.some((n) => n in f)) {
    // R = Ry(yaw) Rx(pitch) Rz(roll), degrees, as in apps/animate.py
    const r = THREE.MathUtils.degToRad;
    const e = new THREE.Euler(r(f.headPitch ?? 0), r(f.headYaw ?? 0), r(f.headRoll ?? 0), "YXZ");
    state.viewer.setHeadRotation(new THREE.Quaternion().setFromEuler(e));
  }
}

async function toggleLive() {
  const button = $("live");
  if (state.live.running) {
    state.live.stop();
    button.classList.remove("on");
    button.textContent = "Live (webcam)";
    $("video").hidden = true;
    $("fps").textContent = "";
    state.viewer.setHeadRotation(new THREE.Quaternion());
    setStatus("live mode off");
    return;
  }
  if (!state.viewer.root) return setStatus("open or make an avatar first", true);
  stopDrivers();
  button.disabled = true;
  setStatus("starting the camera and the face landmarker…");
  try {
    state.live.mirror = $("mirror").checked;
    await state.live.start();
    button.classList.add("on");
    button.textContent = "Stop live";
    $("video").hidden = false;
    $("video").style.transform = state.live.mirror ? "scaleX(-1)" : "";
    setStatus("live: the webcam drives the avatar (nothing leaves this machine)");
  } catch (e) {
    state.live.stop();
    setStatus(`live mode: ${e.message || e}`, true);
  } finally {
    button.disabled = false;
  }
}

// ---------------------------------------------------------------- avatars: open, make
async function showAvatar(load, label) {
  setStatus(`loading ${label}…`);
  const t0 = performance.now();
  try {
    await load();
  } catch (e) {
    return setStatus(`${label}: not a readable glTF binary (${e.message || e})`, true);
  }
  buildSliders();
  state.loaded += 1;
  state.timings.load = performance.now() - t0;
  const n = state.viewer.morphNames().length;
  setStatus(`${label}: ${n} morph targets${state.viewer.headBone ? `, head bone ${state.viewer.headBone.bone.name}` : ""}`);
}

function setDownloads(files) {
  const box = $("downloads");
  box.textContent = "";
  // avatar_obj.zip: the OBJ with its .mtl and textures, when the server offers it
  const names = ["avatar.glb", files && files["avatar_obj.zip"] ? "avatar_obj.zip" : "avatar.obj", "preview.png", "report.json"];
  for (const name of names) {
    if (!files || !files[name]) continue;
    const a = document.createElement("a");
    a.href = files[name];
    a.download = name;
    a.textContent = name;
    box.appendChild(a);
  }
}

async function errorText(response) {
  try {
    const body = await response.json();
    if (body && body.error) return body.error;
    if (body && body.detail) return typeof body.detail === "string" ? body.detail : JSON.stringify(body.detail);
  } catch (e) { /* not JSON */ }
  return `HTTP ${response.status}`;
}

let chosen = null;
function choosePhoto(file) {
  if (!file) return;
  if (!file.type.startsWith("image/") && file.type) return setStatus(`${file.name}: not an image`, true);
  chosen = file;
  const img = $("thumb");
  img.src = URL.createObjectURL(file);
  img.hidden = false;
  $("upload").disabled = !state.server;
  setStatus(`${file.name} (${(file.size / 1024).toFixed(0)} KiB)` + (state.server ? ": press Make avatar" : ""));
}

async function makeAvatar(event) {
  event.preventDefault();
  if (!chosen || !state.server) return;
  const form = new FormData();
  form.append("image", chosen, chosen.name);
  for (const el of $("options").elements) if (el.name && el.value !== "") form.append(el.name, el.value);
  if (!$("rig").checked) form.append("rig", "false");
  $("upload").disabled = true;
  $("job").hidden = false;
  $("progress").value = 0;
  $("stage").textContent = "uploading";
  try {
    const r = await fetch("/api/avatars", { method: "POST", body: form });
    if (r.status !== 202 && !r.ok) throw new Error(await errorText(r));
    const { id, status_url } = await r.json();
    state.job = { id, status: "queued" };
    setStatus(`avatar ${id}: queued`);
    for (;;) {
      await new Promise((ok) => setTimeout(ok, POLL_MS));
      const s = await fetch(status_url || `/api/avatars/${id}`);
      if (!s.ok) throw new Error(await errorText(s));
      const job = await s.json();
      state.job = { id, ...job };
      $("progress").value = job.progress ?? 0;
      $("stage").textContent = job.stage && job.stage !== job.status ? `${job.status}: ${job.stage}` : job.status;
      if (job.status === "failed") throw new Error(job.error || "the job failed");
      if (job.status === "done") {
        setDownloads(job.files);
        const url = job.files && job.files["avatar.glb"];
        if (!url) throw new Error("the job finished without an avatar.glb");
        state.avatarURL = url;
        $("progress").value = 1;
        await showAvatar(() => state.viewer.loadURL(url), `avatar ${id}`);
        break;
      }
    }
  } catch (e) {
    setStatus(`making the avatar failed: ${e.message || e}`, true);
    $("stage").textContent = "failed";
  } finally {
    $("upload").disabled = !chosen;
  }
}

async function detectServer() {
  try {
    const r = await fetch("/healthz", { cache: "no-store" });
    state.server = r.ok;
  } catch (e) {
    state.server = false;
  }
  $("noserver").hidden = state.server;
  $("upload").disabled = !(state.server && chosen);
}

// ---------------------------------------------------------------- wiring
function wire() {
  const drop = $("drop");
  drop.addEventListener("dragover", (e) => { e.preventDefault(); drop.classList.add("over"); });
  drop.addEventListener("dragleave", () => drop.classList.remove("over"));
  drop.addEventListener("drop", (e) => {
    e.preventDefault();
    drop.classList.remove("over");
    const file = e.dataTransfer.files[0];
    if (file && file.name.toLowerCase().endsWith(".glb")) openGLB(file);
    else choosePhoto(file);
  });
  $("photo").addEventListener("change", (e) => choosePhoto(e.target.files[0]));
  $("options").addEventListener("submit", makeAvatar);
  $("openglb").addEventListener("change", (e) => e.target.files[0] && openGLB(e.target.files[0]));
  $("weights").addEventListener("change", (e) => { if (e.target.files[0]) playWeightsFile(e.target.files[0]); e.target.value = ""; });
  $("stopweights").addEventListener("click", () => { stopWeights(); setStatus("stopped"); });
  $("live").addEventListener("click", toggleLive);
  $("reset").addEventListener("click", () => { stopDrivers(); applyWeights({}); state.viewer.setHeadRotation(new THREE.Quaternion()); });
  $("keylight").addEventListener("input", (e) => state.viewer.setKeyLight(Number(e.target.value)));
  $("keyangle").addEventListener("input", (e) => state.viewer.setKeyAngle(Number(e.target.value)));
  $("ambient").addEventListener("input", (e) => state.viewer.setAmbient(Number(e.target.value)));
  $("envlight").addEventListener("change", (e) => state.viewer.setEnvironment(e.target.checked));
  const presets = $("presets");
  for (const name of Object.keys(PRESETS)) {
    const b = document.createElement("button");
    b.type = "button";
    b.textContent = name;
    b.dataset.preset = name;
    b.addEventListener("click", () => preset(name));
    presets.appendChild(b);
  }
}

function openGLB(file) {
  setDownloads(null);
  return showAvatar(async () => state.viewer.loadBuffer(await file.arrayBuffer()), file.name);
}

async function main() {
  const t0 = performance.now();
  state.viewer = new Viewer($("view"));
  state.timings.viewer = performance.now() - t0;
  state.live = new Live(state.viewer, $("video"), BASE);
  let lastSync = 0;
  state.viewer.onFrame((t) => {
    stepWeights(t);
    if (state.live.running) $("fps").textContent = `${state.live.fps} fps`;
    if (t - lastSync > 150) { syncSliders(); lastSync = t; }
  });
  $("envlight").checked = Boolean(state.viewer.scene.environment);
  wire();
  state.timings.wired = performance.now();
  await detectServer();
  state.timings.server = performance.now();
  // ?avatar=URL opens an avatar at start (a same-origin path: bench/ and scripts use it)
  const url = new URLSearchParams(location.search).get("avatar");
  if (url) await showAvatar(() => state.viewer.loadURL(url), url.split("/").pop());
  else setStatus(state.server ? "drop a portrait to make an avatar, or open a .glb" : "open a .glb from disk");
  state.timings.ready = performance.now();
  state.ready = true;
}

main().catch((e) => setStatus(`the page failed to start: ${e.message || e}`, true));
