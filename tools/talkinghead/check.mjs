#!/usr/bin/env node
// three.js import check in headless Chromium: load GLB_PATH with GLTFLoader (page.html's
// window.importCheck) and report the skin, the morph target names, and how far the eyeball and
// body vertices move when the LeftEye bone turns.  Usage:
//   node check.mjs CHROMIUM BASE_URL GLB_PATH
import puppeteer from "puppeteer-core";

const [chromium, base, glb] = process.argv.slice(2);
const browser = await puppeteer.launch({
  executablePath: chromium, headless: true,
  args: ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"],
});
const log = [];
try {
  const page = await browser.newPage();
  page.on("console", (m) => log.push(`${m.type()}: ${m.text()}`));
  page.on("pageerror", (e) => log.push(`pageerror: ${e.message}`));
  await page.goto(`${base}/page.html`);
  await page.waitForFunction(() => window.pageReady === true, { timeout: 20000 });
  const result = await page.evaluate((u) => window.importCheck(u), `${base}/${glb}`);
  console.log(JSON.stringify({ ...result, console: log }));
} catch (err) {
  console.log(JSON.stringify({ error: String(err && err.stack || err), console: log }));
  process.exitCode = 1;
} finally {
  await browser.close();
}
