// Shared by check.mjs and speak.mjs: headless Chromium (puppeteer-core, SwiftShader WebGL)
// opened on BASE_URL/page.html once the page says it is ready; `body(page)` returns the result
// object.  Prints one JSON line, the result plus the page's console (or {error, console}).
import puppeteer from "puppeteer-core";

export async function runOnPage(chromium, base, body, { args = [], viewport = null } = {}) {
  const browser = await puppeteer.launch({
    executablePath: chromium,
    headless: true,
    args: ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", ...args],
    ...(viewport ? { defaultViewport: viewport } : {}),
  });
  const log = [];
  try {
    const page = await browser.newPage();
    page.on("console", (m) => log.push(`${m.type()}: ${m.text()}`));
    page.on("pageerror", (e) => log.push(`pageerror: ${e.message}`));
    await page.goto(`${base}/page.html`);
    await page.waitForFunction(() => window.pageReady === true, { timeout: 20000 });
    const result = await body(page);
    console.log(JSON.stringify({ ...result, console: log }));
  } catch (err) {
    console.log(JSON.stringify({ error: String(err && err.stack || err), console: log }));
    process.exitCode = 1;
  } finally {
    await browser.close();
  }
}
