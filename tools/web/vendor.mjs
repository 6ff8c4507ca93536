// Copies the browser libraries the `toonface serve` page imports (three.js with the few example
// modules it uses, MediaPipe tasks-vision with its wasm) from node_modules into the page's
// static/vendor/ folder; `make web` runs it after `npm ci`.  Usage: node vendor.mjs DEST
import { cpSync, mkdirSync, rmSync } from "node:fs";
import { dirname, join } from "node:path";
import { fileURLToPath } from "node:url";

const here = dirname(fileURLToPath(import.meta.url));
const dest = process.argv[2];
if (!dest) throw new Error("usage: node vendor.mjs DEST");
const files = {
  "three/build/three.module.js": "three/build/three.module.js",
  "three/build/three.core.js": "three/build/three.core.js",
  "three/examples/jsm/controls/OrbitControls.js": "three/examples/jsm/controls/OrbitControls.js",
  "three/examples/jsm/loaders/GLTFLoader.js": "three/examples/jsm/loaders/GLTFLoader.js",
  "three/examples/jsm/utils/BufferGeometryUtils.js": "three/examples/jsm/utils/BufferGeometryUtils.js",
  "three/examples/jsm/environments/RoomEnvironment.js": "three/examples/jsm/environments/RoomEnvironment.js",
  "three/LICENSE": "three/LICENSE",
  "@mediapipe/tasks-vision/vision_bundle.mjs": "tasks-vision/vision_bundle.mjs",
  "@mediapipe/tasks-vision/wasm/vision_wasm_internal.js": "tasks-vision/wasm/vision_wasm_internal.js",
  "@mediapipe/tasks-vision/wasm/vision_wasm_internal.wasm": "tasks-vision/wasm/vision_wasm_internal.wasm",
  "@mediapipe/tasks-vision/package.json": "tasks-vision/package.json",
};
rmSync(join(dest, "three"), { recursive: true, force: true });
rmSync(join(dest, "tasks-vision"), { recursive: true, force: true });
for (const [from, to] of Object.entries(files)) {
  mkdirSync(dirname(join(dest, to)), { recursive: true });
  cpSync(join(here, "node_modules", from), join(dest, to));
}
