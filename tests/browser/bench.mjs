// bench.mjs: the viewer's speed in headless chromium (see benches/viewer.sh):
// for a 1920×1080 canvas at two zooms (the whole texture, and 1:1 at level
// 0), the time from navigation to the first complete frame (cold browser
// cache), then frames per second while the light moves every frame (tiles
// cached), and the page's JavaScript time per frame. Prints JSON.
// Usage: node bench.mjs BASE TEXTURE_ID [FRAMES=120]

import { fail, launch, waitReady } from "./lib.mjs";

const [base, id, framesArg] = process.argv.slice(2);
if (!id) fail("usage: node bench.mjs BASE TEXTURE_ID [FRAMES]");
const frames = Number(framesArg || 120);

function summary(xs) {
  const s = [...xs].sort((a, b) => a - b);
  const mean = s.reduce((a, b) => a + b, 0) / s.length;
  return { mean: +mean.toFixed(3), median: +s[Math.floor(s.length / 2)].toFixed(3), p95: +s[Math.floor(s.length * 0.95)].toFixed(3) };
}

const browser = await launch();
const results = [];
try {
  const t = await (await fetch(`${base}/v1/textures/${id}`)).json();
  const views = [
    { name: "whole texture", hash: "" },
    { name: "1:1 at level 0", hash: `#light=0,0,1&k=1&zoom=1&x=${t.width / 2}&y=${t.height / 2}` },
  ];
  for (const v of views) {
    const context = await browser.newContext({ viewport: { width: 1920, height: 1080 }, deviceScaleFactor: 1 });
    const page = await context.newPage();
    const started = Date.now();
    await page.goto(`${base}/view/${id}${v.hash}`);
    await waitReady(page, 300000);
    const wall = Date.now() - started;
    const first = await page.evaluate(() => window.relumeViewer.stats());
    // light moving every frame: each animation frame sets a new light, the
    // viewer draws it in the next; a 1-pixel read at the end waits for the GPU
    const run = await page.evaluate(
      (n) =>
        new Promise((resolve) => {
          const v = window.relumeViewer;
          const before = v.stats().frames;
          let i = 0;
          const t0 = performance.now();
          const step = () => {
            const a = (i / 60) * 2 * Math.PI;
            v.setView({ light: [0.7 * Math.cos(a), 0.7 * Math.sin(a), 0.714] });
            i += 1;
            if (i <= n) requestAnimationFrame(step);
            else {
              v.readPixels();
              const ms = performance.now() - t0;
              const s = v.stats();
              resolve({ ms, frames: s.frames - before, cpuMs: s.cpuMs.slice(-n) });
            }
          };
          requestAnimationFrame(step);
        }),
      frames,
    );
    results.push({
      view: v.name,
      canvas: "1920x1080",
      level: first.level,
      tilesInView: first.tilesInView,
      tileRequests: first.tileRequests,
      gpuCacheMiB: +(first.cacheBytes / 1048576).toFixed(1),
      firstCompleteFrameMs: Math.round(first.firstCompleteMs),
      firstCompleteWallMs: wall,
      fps: +((run.frames * 1000) / run.ms).toFixed(2),
      framesDrawn: run.frames,
      jsMsPerFrame: summary(run.cpuMs),
    });
    await context.close();
  }
} finally {
  await browser.close();
}
console.log(JSON.stringify(results, null, 1));
