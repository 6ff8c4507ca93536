// The three.js viewer: one avatar (a glb) lit and orbited, its morph targets set by name across
// every mesh that carries them, and a head rotation applied to the Head (or Neck) bone of a
// skinned avatar, or to the whole avatar when it has none.
import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";
import { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";
import { RoomEnvironment } from "three/addons/environments/RoomEnvironment.js";

export function softwareGL() {
  try {
    const gl = document.createElement("canvas").getContext("webgl2");
    const info = gl && gl.getExtension("WEBGL_debug_renderer_info");
    const name = info ? gl.getParameter(info.UNMASKED_RENDERER_WEBGL) : "";
    gl && gl.getExtension("WEBGL_lose_context")?.loseContext();
    return /swiftshader|llvmpipe|software/i.test(name);
  } catch (e) {
    return false;
  }
}

export class Viewer {
  constructor(canvas) {
    this.canvas = canvas;
    // preserveDrawingBuffer: screenshots and the tests read the canvas back between frames
    // on a software rasteriser (SwiftShader, llvmpipe: headless browsers, VMs) multisampling and
    // high-dpi pixels cost most of the frame, so they are left off there
    this.software = softwareGL();
    this.renderer = new THREE.WebGLRenderer({ canvas, antialias: !this.software, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(this.software ? 1 : Math.min(window.devicePixelRatio || 1, 2));
    this.renderer.outputColorSpace = THREE.SRGBColorSpace;
    this.renderer.toneMapping = THREE.ACESFilmicToneMapping;
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(0x2a2d35);
    this.camera = new THREE.PerspectiveCamera(30, 1, 0.01, 100);
    this.camera.position.set(0, 0, 1);
    this.controls = new OrbitControls(this.camera, canvas);
    this.controls.enableDamping = true;
    this.controls.dampingFactor = 0.12;

    this.ambient = new THREE.HemisphereLight(0xffffff, 0x404050, 0.6);
    this.ambientLevel = 0.6;
    this.key = new THREE.DirectionalLight(0xffffff, 2.0);
    this.fill = new THREE.DirectionalLight(0xc8d8ff, 0.5);
    this.fill.position.set(-1, 0.2, 0.8);
    this.scene.add(this.ambient, this.key, this.fill);
    this.setKeyAngle(35);
    // image-based light from a generated room; its prefiltering costs a software rasteriser
    // about 15 s of the first frame, so there it waits until asked for (the "room" checkbox)
    this.envMap = null;
    this.scene.environmentIntensity = 0.5;
    this.setEnvironment(!this.software);

    this.root = null;          // the loaded glTF scene
    this.morphs = new Map();   // name -> [{mesh, index}]
    this.headBone = null;      // {bone, rest (local quaternion), world (rest world quaternion)}
    this.pivot = null;
    this.frameListeners = [];
    this.frames = 0;
    this.resize();
    new ResizeObserver(() => this.resize()).observe(canvas);
    this.renderer.setAnimationLoop((t) => this.tick(t));
  }

  resize() {
    const w = Math.max(1, this.canvas.clientWidth), h = Math.max(1, this.canvas.clientHeight);
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
  }

  tick(t) {
    for (const f of this.frameListeners) f(t);
    this.controls.update();
    this.renderer.render(this.scene, this.camera);
    this.frames += 1;
  }

  onFrame(f) { this.frameListeners.push(f); }

  setKeyLight(v) { this.key.intensity = v; }
  setAmbient(v) {
    this.ambientLevel = v;
    this.ambient.intensity = v * (this.scene.environment ? 1 : 1.6);
  }
  setEnvironment(on) {
    if (on && !this.envMap) {
      const pmrem = new THREE.PMREMGenerator(this.renderer);
      this.envMap = pmrem.fromScene(new RoomEnvironment(), 0.04).texture;
      pmrem.dispose();
    }
    this.scene.environment = on ? this.envMap : null;
    this.ambient.intensity = this.ambientLevel * (on ? 1 : 1.6);   // brighter without the room
  }
  setKeyAngle(deg) {
    const a = THREE.MathUtils.degToRad(deg);
    this.key.position.set(Math.sin(a), 0.6, Math.cos(a));
  }

  async loadURL(url) {
    const gltf = await new GLTFLoader().loadAsync(url);
    this.setAvatar(gltf.scene);
  }

  async loadBuffer(buffer) {
    const gltf = await new GLTFLoader().parseAsync(buffer, "");
    this.setAvatar(gltf.scene);
  }

  setAvatar(root) {
    if (this.root) {
      this.scene.remove(this.pivot);
      this.root.traverse((o) => {
        if (o.geometry) o.geometry.dispose();
        if (o.material) [].concat(o.material).forEach((m) => m.dispose());
      });
    }
    this.root = root;
    this.morphs = new Map();
    this.headBone = null;
    let head = null, neck = null;
    root.traverse((o) => {
      if (o.isMesh && o.morphTargetDictionary) {
        o.frustumCulled = false;   // morphs and skinning move vertices outside the rest bounds
        for (const [name, index] of Object.entries(o.morphTargetDictionary)) {
          if (!this.morphs.has(name)) this.morphs.set(name, []);
          this.morphs.get(name).push({ mesh: o, index });
        }
      }
      if (o.isBone || o.type === "Bone") {
        if (o.name === "Head" || /(^|:)Head$/.test(o.name)) head = head || o;
        if (o.name === "Neck" || /(^|:)Neck$/.test(o.name)) neck = neck || o;
      }
    });
    // a pivot at the bounding-box centre: an avatar without a head bone turns about it
    root.updateMatrixWorld(true);
    const centre = new THREE.Box3().setFromObject(root).getCenter(new THREE.Vector3());
    this.pivot = new THREE.Group();
    this.pivot.position.copy(centre);
    root.position.sub(centre);
    this.pivot.add(root);
    this.scene.add(this.pivot);
    this.pivot.updateMatrixWorld(true);
    const bone = head || neck;
    if (bone) {
      this.headBone = { bone, rest: bone.quaternion.clone(), world: bone.getWorldQuaternion(new THREE.Quaternion()) };
    }
    this.frame(bone);
  }

  // point the camera at the face: a skinned body is framed on its head bone, anything else whole
  frame(bone) {
    const box = new THREE.Box3().setFromObject(this.root);
    const size = box.getSize(new THREE.Vector3());
    let centre = box.getCenter(new THREE.Vector3()), radius = 0.5 * size.length();
    if (bone) {
      const p = bone.getWorldPosition(new THREE.Vector3());
      const height = size.y;
      radius = Math.min(radius, Math.max(0.16, 0.11 * height));
      centre = p.add(new THREE.Vector3(0, 0.5 * radius, 0));
    }
    const dist = radius / Math.sin(THREE.MathUtils.degToRad(this.camera.fov / 2)) * 0.9;
    this.camera.near = dist / 100;
    this.camera.far = dist * 100;
    this.camera.position.set(centre.x, centre.y, centre.z + dist);
    this.camera.updateProjectionMatrix();
    this.controls.target.copy(centre);
    this.controls.update();
  }

  morphNames() { return [...this.morphs.keys()]; }

  setWeight(name, value) {
    const targets = this.morphs.get(name);
    if (!targets) return false;
    for (const { mesh, index } of targets) mesh.morphTargetInfluences[index] = value;
    return true;
  }

  getWeight(name) {
    const targets = this.morphs.get(name);
    return targets ? targets[0].mesh.morphTargetInfluences[targets[0].index] : undefined;
  }

  resetWeights() {
    for (const name of this.morphs.keys()) this.setWeight(name, 0);
  }

  // q: a rotation in the avatar's model frame (+y up, +z out of the face), applied about the head
  setHeadRotation(q) {
    if (!this.root) return;
    if (this.headBone) {
      // local' = rest * (W^-1 q W): the bone turns by q in world terms from its rest pose
      const { bone, rest, world } = this.headBone;
      const delta = world.clone().invert().multiply(q).multiply(world);
      bone.quaternion.copy(rest).multiply(delta);
    } else {
      this.pivot.quaternion.copy(q);
    }
  }
}
