// Live mode: the webcam through MediaPipe's FaceLandmarker (tasks-vision, VIDEO mode, on this
// machine) drives the avatar: each blendshape score sets the morph target of the same ARKit name,
// the facial transformation matrix turns the head; both smoothed over time.
import * as THREE from "three";
import { FaceLandmarker, FilesetResolver } from "@mediapipe/tasks-vision";

const TAU_WEIGHTS = 0.05;   // seconds: time constant of the exponential smoothing of the scores
const TAU_HEAD = 0.08;      // and of the head rotation (a slerp towards the measured one)

// the model is served by `toonface serve` at /models/; `make web` also copies it into vendor/
async function modelURL(base) {
  for (const url of ["/models/face_landmarker.task", base + "vendor/face_landmarker.task"]) {
    try {
      const r = await fetch(url, { method: "HEAD" });
      if (r.ok) return url;
    } catch (e) { /* try the next */ }
  }
  throw new Error("face_landmarker.task is not served here (run `make web` or `toonface serve`)");
}

const mirrorName = (n) => n.replace(/Left$/, "\u0000").replace(/Right$/, "Left").replace("\u0000", "Right");

export class Live {
  constructor(viewer, video, base) {
    this.viewer = viewer;
    this.video = video;
    this.base = base;
    this.landmarker = null;
    this.stream = null;
    this.running = false;
    this.mirror = true;
    // the camera picture asked for: ?camera=WxH, default 640x480
    const ask = /^(\d{2,4})x(\d{2,4})$/.exec(new URLSearchParams(location.search).get("camera") || "");
    this.cameraSize = ask ? [Number(ask[1]), Number(ask[2])] : [640, 480];
    // where the landmarker runs: ?delegate=GPU (WebGL) or CPU (wasm, the default)
    this.delegate = new URLSearchParams(location.search).get("delegate") === "GPU" ? "GPU" : "CPU";
    this.smoothed = new Map();
    this.head = new THREE.Quaternion();
    this.lastVideoTime = -1;
    this.lastT = null;
    this.detections = [];   // times (ms) of the detections in the last second
    this.fps = 0;
    this.frames = 0;        // video frames run through the landmarker
    this.faces = 0;         // of which had a face
    this.detectMs = 0;      // median time of one detectForVideo call over the last 30
    this.spent = [];
    this.history = [];      // per detection: {t, scores: raw {name: score}, weights: applied after smoothing}
    this.lastScores = {};
    viewer.onFrame((t) => this.step(t));
  }

  async start() {
    if (!this.landmarker) {
      const fileset = await FilesetResolver.forVisionTasks(this.base + "vendor/tasks-vision/wasm");
      this.landmarker = await FaceLandmarker.createFromOptions(fileset, {
        baseOptions: { modelAssetPath: await modelURL(this.base), delegate: this.delegate },
        runningMode: "VIDEO",
        numFaces: 1,
        outputFaceBlendshapes: true,
        outputFacialTransformationMatrixes: true,
      });
    }
    const [width, height] = this.cameraSize;
    this.stream = await navigator.mediaDevices.getUserMedia({ video: { width, height }, audio: false });
    this.video.srcObject = this.stream;
    await this.video.play();
    this.running = true;
    this.lastT = null;
  }

  stop() {
    this.running = false;
    if (this.stream) this.stream.getTracks().forEach((t) => t.stop());
    this.stream = null;
    this.video.srcObject = null;
    this.fps = 0;
    this.detections = [];
  }

  step(now) {
    if (!this.running || this.video.readyState < 2) return;
    const dt = this.lastT === null ? 1 / 30 : Math.max(1e-3, (now - this.lastT) / 1000);
    this.lastT = now;
    if (this.video.currentTime !== this.lastVideoTime) {
      this.lastVideoTime = this.video.currentTime;
      this.videoSize = [this.video.videoWidth, this.video.videoHeight];
      const t0 = performance.now();
      const result = this.landmarker.detectForVideo(this.video, t0);
      const spent = performance.now() - t0;
      this.spent.push(spent);
      if (this.spent.length > 30) this.spent.shift();
      this.detectMs = [...this.spent].sort((a, b) => a - b)[this.spent.length >> 1];
      this.frames += 1;
      this.detections.push(now);
      this.measure(result);
    }
    while (this.detections.length && this.detections[0] < now - 1000) this.detections.shift();
    this.fps = this.detections.length;
    this.apply(dt);
    if (this.fresh) {
      this.fresh = false;
      this.history.push({ t: now, scores: this.lastScores, weights: Object.fromEntries(this.smoothed) });
      if (this.history.length > 600) this.history.shift();
    }
  }

  measure(result) {
    const shapes = result.faceBlendshapes && result.faceBlendshapes[0];
    if (!shapes) return;
    this.faces += 1;
    const scores = {};
    for (const c of shapes.categories) {
      if (c.categoryName === "_neutral") continue;
      scores[this.mirror ? mirrorName(c.categoryName) : c.categoryName] = c.score;
    }
    this.lastScores = scores;
    this.fresh = true;
    const m = result.facialTransformationMatrixes && result.facialTransformationMatrixes[0];
    if (m) {
      const d = m.data;
      // the translation (centimetres, z far from 0) tells a column-major array from a row-major one
      const colMajor = Math.abs(d[14]) > Math.abs(d[11]);
      const mat = colMajor ? new THREE.Matrix4().fromArray(d) : new THREE.Matrix4().set(...d);
      const q = new THREE.Quaternion().setFromRotationMatrix(new THREE.Matrix4().extractRotation(mat));
      // a mirror turns the head the other way about y and z: reflect the rotation in x
      this.target = this.mirror ? new THREE.Quaternion(q.x, -q.y, -q.z, q.w) : q;
    }
  }

  apply(dt) {
    const a = 1 - Math.exp(-dt / TAU_WEIGHTS);
    for (const [name, score] of Object.entries(this.lastScores)) {
      const prev = this.smoothed.get(name) ?? 0;
      const v = prev + a * (score - prev);
      this.smoothed.set(name, v);
      this.viewer.setWeight(name, v);
    }
    if (this.target) {
      this.head.slerp(this.target, 1 - Math.exp(-dt / TAU_HEAD));
      this.viewer.setHeadRotation(this.head);
    }
  }
}
