#!/usr/bin/env node
// Drive headless Chromium (puppeteer-core) through page.html: load one avatar in TalkingHead,
// lip-sync for SECONDS, screenshot mid-speech.  Usage:
//   node speak.mjs CHROMIUM BASE_URL GLB_PATH VIEW SECONDS SCREENSHOT.png
// Prints one JSON object: {missing, frames: [{t, v: {viseme: influence}}], bones, console}.
import { runOnPage } from "./browser.mjs";

const [chromium, base, glb, view, seconds, shot] = process.argv.slice(2);
await runOnPage(chromium, base, async (page) => {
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
  return { ...started, frames, bones: end.bones, axes: end.axes, deform: end.deform, screen: end.screen, debug: end.debug };
}, { args: ["--autoplay-policy=no-user-gesture-required", "--window-size=480,480"],
     viewport: { width: 480, height: 480 } });
