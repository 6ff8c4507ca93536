#!/usr/bin/env node
// three.js import check in headless Chromium: load GLB_PATH with GLTFLoader (page.html's
// window.importCheck) and report the skin, the morph target names, and how far the eyeball and
// body vertices move when the LeftEye bone turns.  Usage:
//   node check.mjs CHROMIUM BASE_URL GLB_PATH
import { runOnPage } from "./browser.mjs";

const [chromium, base, glb] = process.argv.slice(2);
await runOnPage(chromium, base, (page) => page.evaluate((u) => window.importCheck(u), `${base}/${glb}`));
