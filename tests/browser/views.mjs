// views.mjs: opens the viewer once per view of a JSON list, each in a fresh
// browser context (empty cache), waits until the view is drawn and writes
// the canvas bytes to OUT/<name>.rgba; prints one JSON object per view
// (name, canvas size, level, renderer, the tile requests made).
// Usage: node views.mjs BASE TEXTURE_ID VIEWS.json OUT
// VIEWS.json: [{name, width, height, light, k, zoom, x, y, mode?}]

import { readFileSync, writeFileSync } from "node:fs";
import { countTiles, fail, launch, readPixels, waitReady } from "./lib.mjs";

const [base, id, viewsFile, out] = process.argv.slice(2);
if (!out) fail("usage: node views.mjs BASE TEXTURE_ID VIEWS.json OUT");
const views = JSON.parse(readFileSync(viewsFile, "utf8"));
const browser = await launch();
const results = [];
try {
  for (const v of views) {
    const context = await browser.newContext({ viewport: { width: v.width, height: v.height }, deviceScaleFactor: 1 });
    const page = await context.newPage();
    const errors = [];
    page.on("pageerror", (e) => errors.push(String(e)));
    const tiles = countTiles(page);
    let hash = `#light=${v.light}&k=${v.k}&zoom=${v.zoom}&x=${v.x}&y=${v.y}`;
    if (v.mode) hash += `&mode=${v.mode}`;
    await page.goto(`${base}/view/${id}${hash}`);
    await waitReady(page);
    const px = await readPixels(page);
    writeFileSync(`${out}/${v.name}.rgba`, px);
    const stats = await page.evaluate(() => window.relumeViewer.stats());
    const canvas = await page.evaluate(() => [document.getElementById("view").width, document.getElementById("view").height]);
    if (v.screenshot) await page.screenshot({ path: `${out}/${v.name}.png` });
    results.push({ name: v.name, width: canvas[0], height: canvas[1], level: stats.level, renderer: stats.renderer, tiles, errors });
    await context.close();
  }
} finally {
  await browser.close();
}
console.log(JSON.stringify(results));
