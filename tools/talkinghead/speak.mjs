#!/usr/bin/env node
// Drive headless Chromium (puppeteer-core) through page.html: load one avatar in TalkingHead,
// lip-sync for SECONDS, screenshot mid-speech.  Usage:
//   node speak.mjs CHROMIUM BASE_URL GLB_PATH VIEW SECONDS SCREENSHOT.png
// Prints one JSON object: {missing, frames: [{t, v: {viseme: influence}}], bones, console}.
import puppeteer from "puppeteer-core";

const [chromium, base, glb, view, seconds, shot] = process.argv.slice(2);
const browser = await puppeteer.launch({
  executablePath: chromium,
  headless: true,
  args: ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
         "--autoplay-policy=no-user-gesture-required", "--window-size=480,480"],
  defaultViewport: { width: 480, height: 480 },
});
const log = [];
try {
  const page = await browser.newPage();
  page.on("console", (m) => log.push(`${m.type()}: ${m.text()}`));
  page.on("pageerror", (e) => log.push(`pageerror: ${e.message}`));
  await page.goto(`${base}/page.html`);
  await page.waitForFunction(() => window.pageReady === true, { timeout: 20000 });
  const started = await page.evaluate((u, v, s) => window.speakTest(u, v, s), `${base}/${glb}`, view, Number(seconds));
  const ms = Number(seconds) * 1000;
  // wait (in page time) until the speech is half way, screenshot, then until it is over
  await page.waitForFunction((t0, ms) => performance.now() > t0 + 0.45 * ms, { timeout: 60000, polling: 100 },
                             started.t0, ms);
  await page.screenshot({ path: shot });
  await page.waitForFunction((t0, ms) => performance.now() > t0 + ms + 400, { timeout: 60000, polling: 100 },
                             started.t0, ms);
  const frames = await page.evaluate(() => window.speakFrames());
  const end = await page.evaluate(() => window.stopTest());
  console.log(JSON.stringify({ ...started, frames, bones: end.bones, axes: end.axes, deform: end.deform, screen: end.screen, debug: end.debug, console: log }));
} catch (err) {
  console.log(JSON.stringify({ error: String(err && err.stack || err), console: log }));
  process.exitCode = 1;
} finally {
  await browser.close();
}
