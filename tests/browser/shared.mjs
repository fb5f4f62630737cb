// shared.mjs: a private texture in the viewer: without credentials the page
// shows "not found"; opened from a signed link (`exp`, `sig` in the address,
// no header) it draws the texture with WebGL2 and with server-relit tiles,
// every tile request carrying the link. Prints one JSON object of what it
// saw (the Rust test asserts on it).
// Usage: node shared.mjs BASE TEXTURE_ID LINK_QUERY

import { fail, launch, waitReady } from "./lib.mjs";

const [base, id, query] = process.argv.slice(2);
if (!query) fail("usage: node shared.mjs BASE TEXTURE_ID LINK_QUERY");

const browser = await launch();
const seen = {};
try {
  const context = await browser.newContext({ viewport: { width: 800, height: 600 }, deviceScaleFactor: 1 });
  const page = await context.newPage();
  const errors = [];
  page.on("pageerror", (e) => errors.push(String(e)));
  const requests = [];
  page.on("request", (r) => {
    const u = new URL(r.url());
    if (u.pathname.startsWith("/v1/textures/")) requests.push({ path: u.pathname, signed: u.searchParams.has("sig") });
  });

  // no link: the private texture is "not found"
  await page.goto(`${base}/view/${id}`);
  await page.waitForSelector("#message:not([hidden])", { timeout: 30000 });
  seen.withoutLink = { title: await page.textContent("#message-title"), error: await page.evaluate(() => document.documentElement.dataset.relumeError) };

  // the shared link, GPU renderer
  requests.length = 0;
  await page.goto(`${base}/view/${id}?${query}`);
  await waitReady(page);
  seen.webgl = {
    renderer: await page.evaluate(() => window.relumeViewer.stats().renderer),
    tilesInView: await page.evaluate(() => window.relumeViewer.stats().tilesInView),
    requests: requests.length,
    unsigned: requests.filter((r) => !r.signed).map((r) => r.path),
  };

  // the shared link, server-relit tiles
  requests.length = 0;
  await page.goto(`${base}/view/${id}?renderer=server&${query}`);
  await waitReady(page);
  seen.server = {
    renderer: await page.evaluate(() => window.relumeViewer.stats().renderer),
    images: await page.$$eval("#fallback img", (imgs) => imgs.filter((i) => i.complete && i.naturalWidth > 0).length),
    requests: requests.length,
    unsigned: requests.filter((r) => !r.signed).map((r) => r.path),
  };
  seen.errors = errors;
  await context.close();
} finally {
  await browser.close();
}
console.log(JSON.stringify(seen));
