// pages.mjs: the home page and the viewer's pages as a person meets them:
// the list shows a texture already on the server; the upload widget uploads
// a capture archive and follows its fit until ready; the viewer of a missing
// texture shows its error; the viewer of a ready texture draws a picture
// that is not blank. Screenshots go to OUT; prints one JSON object of what
// it saw (the Rust test asserts on it).
// Usage: node pages.mjs BASE TEXTURE_ID CAPTURE.zip MISSING_ID OUT

import { countTiles, fail, launch, waitReady } from "./lib.mjs";

const [base, id, capture, missing, out] = process.argv.slice(2);
if (!out) fail("usage: node pages.mjs BASE TEXTURE_ID CAPTURE.zip MISSING_ID OUT");

/** Distinct colours and the standard deviation of luma of a PNG, decoded by the browser. */
async function pictureStats(page, png) {
  return page.evaluate(async (b64) => {
    const img = new Image();
    img.src = `data:image/png;base64,${b64}`;
    await img.decode();
    const c = new OffscreenCanvas(img.width, img.height);
    const g = c.getContext("2d");
    g.drawImage(img, 0, 0);
    const d = g.getImageData(0, 0, img.width, img.height).data;
    const colours = new Set();
    let sum = 0;
    let sum2 = 0;
    const n = d.length / 4;
    for (let i = 0; i < d.length; i += 4) {
      colours.add((d[i] << 16) | (d[i + 1] << 8) | d[i + 2]);
      const y = 0.299 * d[i] + 0.587 * d[i + 1] + 0.114 * d[i + 2];
      sum += y;
      sum2 += y * y;
    }
    return { width: img.width, height: img.height, colours: colours.size, lumaStd: Math.sqrt(Math.max(0, sum2 / n - (sum / n) ** 2)) };
  }, png.toString("base64"));
}

const browser = await launch();
const seen = {};
try {
  const context = await browser.newContext({ viewport: { width: 1100, height: 760 }, deviceScaleFactor: 1 });
  const page = await context.newPage();
  const errors = [];
  page.on("pageerror", (e) => errors.push(String(e)));

  // the home page lists the texture already there
  await page.goto(`${base}/`);
  await page.waitForSelector(`a.card[data-texture="${id}"]`, { timeout: 30000 });
  seen.listed = await page.$eval(`a.card[data-texture="${id}"]`, (a) => ({
    state: a.dataset.state,
    href: a.getAttribute("href"),
    text: a.textContent,
  }));
  // its thumbnail loaded
  await page.waitForFunction((i) => {
    const img = document.querySelector(`a.card[data-texture="${i}"] img`);
    return img && img.complete && img.naturalWidth > 0;
  }, id, { timeout: 30000 });

  // the upload widget: choose the file, wait for the fit to finish
  await page.setInputFiles("#file", capture);
  await page.waitForSelector(".upload[data-state=ready], .upload[data-state=failed]", { timeout: 180000 });
  seen.upload = await page.$eval(".upload", (u) => ({ state: u.dataset.state, texture: u.dataset.texture, text: u.textContent }));
  if (seen.upload.texture) {
    await page.waitForSelector(`a.card[data-texture="${seen.upload.texture}"][data-state=ready]`, { timeout: 30000 });
    seen.uploadListed = true;
  }
  await page.waitForTimeout(300); // let the new thumbnail paint
  await page.screenshot({ path: `${out}/home.png` });

  // the viewer of a missing texture shows the error, not a blank canvas
  await page.goto(`${base}/view/${missing}`);
  await page.waitForSelector("#message:not([hidden])", { timeout: 30000 });
  seen.missing = {
    title: await page.textContent("#message-title"),
    text: await page.textContent("#message-text"),
    error: await page.evaluate(() => document.documentElement.dataset.relumeError),
  };
  await page.screenshot({ path: `${out}/missing.png` });

  // the viewer of a ready texture, as opened from the list
  const tiles = countTiles(page);
  await page.goto(`${base}/view/${id}`);
  await waitReady(page);
  const shot = await page.screenshot({ path: `${out}/viewer.png` });
  seen.viewer = { ...(await pictureStats(page, shot)), hash: await page.evaluate(() => location.hash), tiles: tiles.length };
  seen.viewer.stats = await page.evaluate(() => {
    const s = window.relumeViewer.stats();
    return { renderer: s.renderer, level: s.level, tilesInView: s.tilesInView };
  });
  // drag the light with shift held: the view changes and is drawn again
  const before = await page.evaluate(() => window.relumeViewer.getView().light);
  await page.keyboard.down("Shift");
  await page.mouse.move(700, 300);
  await page.mouse.down();
  await page.mouse.move(900, 200, { steps: 5 });
  await page.mouse.up();
  await page.keyboard.up("Shift");
  await waitReady(page);
  const after = await page.evaluate(() => window.relumeViewer.getView().light);
  await page.waitForTimeout(300); // the address follows the view after a pause
  seen.lightDrag = { before, after, hash: await page.evaluate(() => location.hash) };
  await page.screenshot({ path: `${out}/viewer-dragged.png` });

  // without WebGL2 (forced here with ?renderer=server): server-relit tiles and a notice
  const relit = countTiles(page);
  await page.goto(`${base}/view/${id}?renderer=server#light=0.3,0.2,0.9&k=1&zoom=1&x=64&y=64`);
  await waitReady(page);
  seen.fallback = {
    renderer: await page.evaluate(() => window.relumeViewer.stats().renderer),
    notice: await page.textContent("#notice"),
    images: await page.$$eval("#fallback img", (imgs) => imgs.filter((i) => i.complete && i.naturalWidth > 0).length),
    tiles: relit.filter((u) => u.split("?")[0].endsWith("/relit.jpg")).length,
  };
  await page.screenshot({ path: `${out}/fallback.png` });
  seen.errors = errors;
  await context.close();
} finally {
  await browser.close();
}
console.log(JSON.stringify(seen));
