// osd.mjs: OpenSeadragon (from npm) opening a relume IIIF info.json in
// headless chromium. For each view of a JSON list (a fresh context each:
// empty cache) it builds a page of the view's size holding only
// OpenSeadragon (the WebGL drawer, which draws tiles at their size where
// the canvas drawer stretches each by a pixel to hide seams; no animation,
// no smoothing), shows the level-0 region {x, y, w, h} of the image filling
// the page, waits until every tile is drawn and writes the canvas bytes to
// OUT/<name>.rgba.
// Prints one JSON list: per view its name, canvas size, the IIIF requests
// made and everything that failed (failed requests, HTTP errors, tile-load
// failures, page errors).
// Usage: node osd.mjs BASE INFO_URL VIEWS.json OUT
// VIEWS.json: [{name, width, height, x, y, w, h}]

import { readFileSync, writeFileSync } from "node:fs";
import { createRequire } from "node:module";
import { fail, launch } from "./lib.mjs";

const [base, infoUrl, viewsFile, out] = process.argv.slice(2);
if (!out) fail("usage: node osd.mjs BASE INFO_URL VIEWS.json OUT");
const osd = createRequire(import.meta.url).resolve("openseadragon/build/openseadragon/openseadragon.min.js");
const views = JSON.parse(readFileSync(viewsFile, "utf8"));
const browser = await launch();
const results = [];
try {
  for (const v of views) {
    const context = await browser.newContext({ viewport: { width: v.width, height: v.height }, deviceScaleFactor: 1 });
    const page = await context.newPage();
    const errors = [];
    const requests = [];
    page.on("pageerror", (e) => errors.push(`page error: ${e}`));
    page.on("requestfailed", (r) => errors.push(`failed: ${r.url()} ${r.failure()?.errorText}`));
    page.on("response", (r) => {
      if (r.url().includes("/iiif/3/")) {
        requests.push(r.url());
        if (r.status() >= 400) errors.push(`HTTP ${r.status()}: ${r.url()}`);
      }
    });
    // the server's origin, so the canvas is readable whatever CORS says
    await page.goto(`${base}/healthz`);
    await page.setContent(
      `<!doctype html><html><body style="margin:0;overflow:hidden;background:#000">` +
        `<div id="osd" style="width:${v.width}px;height:${v.height}px"></div></body></html>`,
    );
    await page.addScriptTag({ path: osd });
    await page.evaluate(
      ({ infoUrl, v }) =>
        new Promise((resolve, reject) => {
          const viewer = OpenSeadragon({
            id: "osd",
            tileSources: infoUrl,
            drawer: "webgl",
            crossOriginPolicy: "Anonymous",
            showNavigationControl: false,
            immediateRender: true,
            blendTime: 0,
            animationTime: 0,
            springStiffness: 100,
            imageSmoothingEnabled: false,
            // draw the level with one texel per screen pixel, not a finer one shrunk
            minPixelRatio: 0.9,
            visibilityRatio: 0,
            constrainDuringPan: false,
            placeholderFillStyle: "#000",
          });
          window.osdViewer = viewer;
          viewer.addHandler("tile-load-failed", (e) => reject(new Error(`tile-load-failed: ${e.message}`)));
          viewer.addHandler("open-failed", (e) => reject(new Error(`open-failed: ${e.message}`)));
          viewer.addOnceHandler("open", () => {
            const item = viewer.world.getItemAt(0);
            viewer.viewport.fitBounds(item.imageToViewportRectangle(v.x, v.y, v.w, v.h), true);
            const done = () => {
              // two frames after the last tile, so it is on the canvas
              requestAnimationFrame(() => requestAnimationFrame(resolve));
            };
            const check = () => {
              viewer.forceRedraw();
              if (item.getFullyLoaded()) done();
              else item.addOnceHandler("fully-loaded-change", check);
            };
            setTimeout(check, 50);
          });
        }),
      { infoUrl, v },
    ).catch((e) => errors.push(String(e)));
    const b64 = await page.evaluate(() => {
      const c = window.osdViewer.drawer.canvas;
      const px = c.getContext("2d").getImageData(0, 0, c.width, c.height).data;
      let s = "";
      for (let i = 0; i < px.length; i += 0x8000) s += String.fromCharCode.apply(null, px.subarray(i, i + 0x8000));
      return [c.width, c.height, btoa(s)];
    });
    writeFileSync(`${out}/${v.name}.rgba`, Buffer.from(b64[2], "base64"));
    const drawer = await page.evaluate(() => window.osdViewer.drawer.getType());
    results.push({ name: v.name, width: b64[0], height: b64[1], drawer, requests, errors });
    await context.close();
  }
} finally {
  await browser.close();
}
console.log(JSON.stringify(results));
