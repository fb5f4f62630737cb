// lib.mjs: what the browser scripts share: launching Debian's chromium
// headless through playwright-core (no browser download) with SwiftShader
// WebGL, and waiting for the viewer's test hook.

import { chromium } from "playwright-core";

export const CHROMIUM = process.env.RELUME_CHROMIUM || "/usr/bin/chromium";

export const ARGS = [
  "--headless",
  "--no-sandbox",
  "--use-angle=swiftshader",
  "--enable-unsafe-swiftshader",
  "--disable-gpu-sandbox",
  "--disable-background-networking",
  "--disable-component-update",
  "--disable-sync",
  "--no-first-run",
];

export function launch() {
  return chromium.launch({ executablePath: CHROMIUM, args: ARGS, headless: true });
}

/** Waits until the viewer says every tile of the view is drawn. */
export async function waitReady(page, timeout = 60000) {
  await page.waitForFunction(() => document.documentElement.dataset.relumeReady === "1", null, { timeout, polling: 20 });
}

/** The viewer's canvas bytes (RGBA, row 0 at the top) as a Buffer. */
export async function readPixels(page) {
  const b64 = await page.evaluate(() => {
    const px = window.relumeViewer.readPixels();
    let s = "";
    for (let i = 0; i < px.length; i += 0x8000) s += String.fromCharCode.apply(null, px.subarray(i, i + 0x8000));
    return btoa(s);
  });
  return Buffer.from(b64, "base64");
}

/** Collects the paths and queries of the tile requests (raw or relit) a page makes. */
export function countTiles(page) {
  const urls = [];
  page.on("request", (r) => {
    if (/\/tiles\/\d+\/\d+\/\d+\/(raw|relit\.\w+)/.test(r.url())) {
      const u = new URL(r.url());
      urls.push(u.pathname + u.search);
    }
  });
  return urls;
}

/** Fails the script with a message on stderr. */
export function fail(message) {
  console.error(message);
  process.exit(1);
}
