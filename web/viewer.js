// viewer.js: the viewer page: reads the texture's manifest, keeps the view
// (light, k, zoom, centre, mode) in the address, turns pointer, wheel and
// keyboard input into view changes, and draws each frame with the WebGL2
// renderer from streamed raw tiles (or server-relit tiles without WebGL2).
// Test hook: document.documentElement.dataset.relumeReady is "1" once every
// tile of the current view is drawn ("0" while loading), and
// window.relumeViewer has setView({light, k, zoom, x, y, mode}) and
// readPixels() (the canvas's RGBA bytes, row 0 at the top).

import { followJob, texture } from "./api.js";
import { ServerTiles } from "./fallback.js";
import { evaluatorUniforms, Renderer } from "./gl.js";
import { azimuthElevation, basis, LightDisc, lightFromDisc, parseLight, snapLight } from "./light.js";
import { chooseLevel, levelMapping, TileCache, viewerPlanes, visibleTiles } from "./tiles.js";
import { formatHash, MODES, parseHash } from "./view_state.js";

const CACHE_BYTES = 384 * 1024 * 1024;
const root = document.documentElement;
const canvas = document.getElementById("view");
const fallbackBox = document.getElementById("fallback");
const panel = document.getElementById("panel");
const loading = document.getElementById("loading");
const notice = document.getElementById("notice");
const kInput = document.getElementById("k");
const modeInput = document.getElementById("mode");

const textureId = decodeURIComponent(location.pathname.split("/").filter(Boolean)[1] || "");
let manifest = null;
let renderer = null;
let cache = null;
let server = null;
let disc = null;
let coefParams = null;
let view = { light: [0, 0, 1], k: 1, zoom: 1, x: 0, y: 0, mode: "relit" };
let frameQueued = false;
let hashTimer = null;
const stats = { frames: 0, cpuMs: [], firstCompleteMs: null, level: null, tilesInView: 0 };

function setReady(ready) {
  const v = ready ? "1" : "0";
  if (root.dataset.relumeReady !== v) root.dataset.relumeReady = v;
}

function showMessage(title, text, waiting = false) {
  document.getElementById("message-title").textContent = title;
  document.getElementById("message-text").textContent = text;
  const box = document.getElementById("message");
  box.classList.toggle("waiting", waiting);
  box.hidden = false;
  root.dataset.relumeError = waiting ? "" : title;
}

function showNotice(text) {
  notice.textContent = text;
  notice.hidden = !text;
}

function cssSize() {
  return [canvas.clientWidth || window.innerWidth, canvas.clientHeight || window.innerHeight];
}

/** The view that shows the whole texture. */
function fitView() {
  const [w, h] = cssSize();
  const zoom = Math.min(w / manifest.width, h / manifest.height) * 0.96;
  return { ...view, zoom, x: manifest.width / 2, y: manifest.height / 2 };
}

function clampView(v) {
  const [w, h] = cssSize();
  const minZoom = Math.min(w / manifest.width, h / manifest.height) / 8;
  const zoom = Math.min(64, Math.max(minZoom, v.zoom));
  return {
    ...v,
    zoom,
    x: Math.min(manifest.width, Math.max(0, v.x)),
    y: Math.min(manifest.height, Math.max(0, v.y)),
  };
}

function requestFrame() {
  if (!frameQueued) {
    frameQueued = true;
    requestAnimationFrame(frame);
  }
}

/** Changes the view (any subset of its fields) and schedules a frame. */
function setView(change, { updateHash = true } = {}) {
  const next = { ...view, ...change };
  if (typeof change.light === "string") next.light = parseLight(change.light);
  else if (change.light) next.light = parseLight(change.light.join(","));
  if (!MODES.includes(next.mode)) throw new Error(`mode ${next.mode} is not one of ${MODES.join(", ")}`);
  if (!(next.k >= 0)) throw new Error(`k ${next.k} must be a number ≥ 0`);
  view = clampView(next);
  setReady(false);
  updatePanel();
  if (updateHash) {
    clearTimeout(hashTimer);
    hashTimer = setTimeout(() => history.replaceState(null, "", formatHash(view)), 150);
  }
  requestFrame();
}

function updatePanel() {
  const [az, el] = azimuthElevation(view.light);
  document.getElementById("light-readout").textContent = `az ${az.toFixed(1)}° el ${el.toFixed(1)}°`;
  document.getElementById("k-readout").textContent = view.k.toFixed(2);
  if (Number(kInput.value) !== view.k) kInput.value = String(view.k);
  modeInput.value = view.mode;
  if (disc) disc.draw(view.light);
}

function frame() {
  frameQueued = false;
  const started = performance.now();
  const dpr = window.devicePixelRatio || 1;
  const [cw, ch] = cssSize();
  if (server) {
    const r = server.render(view, cw, ch);
    finishFrame(r.ready, r.inFlight, r.level, started);
    return;
  }
  const width = Math.max(1, Math.round(cw * dpr));
  const height = Math.max(1, Math.round(ch * dpr));
  if (canvas.width !== width || canvas.height !== height) {
    canvas.width = width;
    canvas.height = height;
  }
  const level = chooseLevel(manifest.levels.length, view.zoom * dpr);
  const needed = visibleTiles(manifest, level, view, width, height, dpr);
  cache.want(needed);
  const draws = [];
  // placeholders: coarser tiles already here, coarsest first, under the view's own
  for (let l = manifest.levels.length - 1; l > level; l -= 1) {
    const m = levelMapping(view, l, width, height, dpr);
    for (const tile of cache.ofLevel(l)) draws.push({ tile, ...m });
  }
  const own = levelMapping(view, level, width, height, dpr);
  let missing = 0;
  for (const t of needed) {
    const tile = cache.get(t);
    if (tile) draws.push({ tile, ...own });
    else missing += 1;
  }
  const mode = MODES.indexOf(view.mode);
  renderer.draw({
    width,
    height,
    draws,
    mode,
    maxCode: 2 ** manifest.bits - 1,
    linear: manifest.value_space === "linear",
    eval: evaluatorUniforms(coefParams, basis(snapLight(view.light)), view.k, 2 ** manifest.bits - 1),
    // version-2 and ladder tiles compute their own weights from these
    basisRow: basis(snapLight(view.light)),
    light: snapLight(view.light),
    k: view.k,
  });
  stats.tilesInView = needed.length;
  finishFrame(missing === 0, cache.inFlight, level, started);
}

function finishFrame(ready, inFlight, level, started) {
  stats.frames += 1;
  stats.cpuMs.push(performance.now() - started);
  if (stats.cpuMs.length > 600) stats.cpuMs.shift();
  stats.level = level;
  document.getElementById("level-readout").textContent = String(level);
  loading.hidden = inFlight === 0;
  if (cache && cache.errors.length > 0) {
    showNotice(`${cache.errors.length} tile(s) failed: ${cache.errors[cache.errors.length - 1].message}`);
  }
  if (ready && stats.firstCompleteMs === null) stats.firstCompleteMs = performance.now();
  setReady(ready);
}

// --- input ---

const pointers = new Map();
let gesture = null;

function canvasPoint(e) {
  const r = canvas.getBoundingClientRect();
  return [e.clientX - r.left, e.clientY - r.top];
}

/** The level-0 texel under a CSS point. */
function texelAt([px, py]) {
  const [w, h] = cssSize();
  return [view.x + (px - w / 2) / view.zoom, view.y + (py - h / 2) / view.zoom];
}

/** Zooms by `factor` keeping the texel under the CSS point `at` in place. */
function zoomAt(factor, at) {
  const [w, h] = cssSize();
  const [tx, ty] = texelAt(at);
  const zoom = clampView({ ...view, zoom: view.zoom * factor }).zoom;
  setView({ zoom, x: tx - (at[0] - w / 2) / zoom, y: ty - (at[1] - h / 2) / zoom });
}

function lightFromCanvas([px, py]) {
  const [w, h] = cssSize();
  return lightFromDisc((px / w) * 2 - 1, 1 - (py / h) * 2);
}

function interactive(target) {
  target.addEventListener("contextmenu", (e) => e.preventDefault());
  target.addEventListener("pointerdown", (e) => {
    target.setPointerCapture(e.pointerId);
    target.focus();
    pointers.set(e.pointerId, canvasPoint(e));
    const lightDrag = e.shiftKey || e.altKey || e.button === 2;
    if (pointers.size === 1) gesture = { kind: lightDrag ? "light" : "pan", last: canvasPoint(e) };
    if (pointers.size === 2) {
      const [a, b] = [...pointers.values()];
      gesture = { kind: "pinch", distance: Math.hypot(a[0] - b[0], a[1] - b[1]) };
    }
    if (gesture.kind === "light") setView({ light: lightFromCanvas(canvasPoint(e)) });
    target.classList.add("dragging");
  });
  target.addEventListener("pointermove", (e) => {
    if (!pointers.has(e.pointerId) || !gesture) return;
    const p = canvasPoint(e);
    pointers.set(e.pointerId, p);
    if (gesture.kind === "pan") {
      const [dx, dy] = [p[0] - gesture.last[0], p[1] - gesture.last[1]];
      gesture.last = p;
      setView({ x: view.x - dx / view.zoom, y: view.y - dy / view.zoom });
    } else if (gesture.kind === "light") {
      setView({ light: lightFromCanvas(p) });
    } else if (gesture.kind === "pinch" && pointers.size === 2) {
      const [a, b] = [...pointers.values()];
      const d = Math.hypot(a[0] - b[0], a[1] - b[1]);
      if (gesture.distance > 0) zoomAt(d / gesture.distance, [(a[0] + b[0]) / 2, (a[1] + b[1]) / 2]);
      gesture.distance = d;
    }
  });
  const end = (e) => {
    pointers.delete(e.pointerId);
    if (pointers.size === 0) {
      gesture = null;
      target.classList.remove("dragging");
    } else if (pointers.size === 1) {
      gesture = { kind: "pan", last: [...pointers.values()][0] };
    }
  };
  target.addEventListener("pointerup", end);
  target.addEventListener("pointercancel", end);
  target.addEventListener(
    "wheel",
    (e) => {
      e.preventDefault();
      const lines = e.deltaMode === 1 ? 16 : e.deltaMode === 2 ? 400 : 1;
      zoomAt(Math.exp((-e.deltaY * lines) / 500), canvasPoint(e));
    },
    { passive: false },
  );
  target.addEventListener("dblclick", (e) => zoomAt(e.shiftKey ? 0.5 : 2, canvasPoint(e)));
}

window.addEventListener("keydown", (e) => {
  if (!manifest || e.target instanceof HTMLInputElement || e.target instanceof HTMLSelectElement) return;
  const [w, h] = cssSize();
  const step = (0.1 * Math.min(w, h)) / view.zoom;
  const moves = {
    ArrowLeft: [-step, 0],
    ArrowRight: [step, 0],
    ArrowUp: [0, -step],
    ArrowDown: [0, step],
  };
  if (moves[e.key]) setView({ x: view.x + moves[e.key][0], y: view.y + moves[e.key][1] });
  else if (e.key === "+" || e.key === "=") zoomAt(1.25, [w / 2, h / 2]);
  else if (e.key === "-" || e.key === "_") zoomAt(0.8, [w / 2, h / 2]);
  else if (e.key === "0") setView(fitView());
  else return;
  e.preventDefault();
});

window.addEventListener("resize", requestFrame);
window.addEventListener("hashchange", () => {
  const { view: v, problems } = parseHash(location.hash);
  if (problems.length) showNotice(problems.join("; "));
  setView(v, { updateHash: false });
});
kInput.addEventListener("input", () => setView({ k: Number(kInput.value) }));
modeInput.addEventListener("change", () => setView({ mode: modeInput.value }));

// --- start ---

window.relumeViewer = {
  setView(v) {
    setView(v);
  },
  getView() {
    return { ...view, light: [...view.light] };
  },
  readPixels() {
    return renderer ? renderer.readPixels() : null;
  },
  stats() {
    return {
      ...stats,
      cpuMs: [...stats.cpuMs],
      tileRequests: cache ? cache.requests : server ? server.requests : 0,
      cacheBytes: cache ? cache.bytes : 0,
      renderer: renderer ? "webgl2" : "server",
    };
  },
};

async function start() {
  setReady(false);
  if (!textureId) {
    showMessage("No texture", "The address names no texture: open one from the home page.");
    return;
  }
  let t;
  try {
    t = await texture(textureId);
  } catch (e) {
    if (e.code === "not_ready") {
      showMessage("Still fitting", e.message, true);
      // wait for the fit, then load the texture
      try {
        const jobs = await fetch(`/v1/jobs?state=running&limit=100`).then((r) => r.json());
        const queued = await fetch(`/v1/jobs?state=queued&limit=100`).then((r) => r.json());
        const job = [...jobs.jobs, ...queued.jobs].find((j) => j.texture_id === textureId);
        if (job) {
          await followJob(job.id, (j) => {
            document.getElementById("message-text").textContent = `${j.stage || j.state} ${Math.round((j.progress || 0) * 100)}%`;
          });
        }
      } catch (_) {
        // fall through to the reload
      }
      location.reload();
      return;
    }
    const titles = { not_found: "Texture not found", fit_failed: "The fit of this texture failed" };
    showMessage(titles[e.code] || "The texture could not be opened", `${e.message} (${e.code})`);
    return;
  }
  manifest = t;
  document.title = `${t.name || t.title || t.id} · relume`;
  document.getElementById("title").textContent = t.name || t.title || t.id;
  const byName = Object.fromEntries(t.planes.map((p) => [p.name, p]));
  // scale and bias are f32 in the archive: round what JSON gave to them
  coefParams = ["k0", "k1", "k2", "k3", "k4", "k5"].map((n) => ({
    scale: Math.fround(byName[n].scale),
    bias: Math.fround(byName[n].bias),
  }));
  if (!byName.residual) modeInput.querySelector('option[value="residual"]').disabled = true;

  const { view: fromHash, problems } = parseHash(location.hash);
  const forceServer = new URLSearchParams(location.search).get("renderer") === "server";
  // a model-ladder texture (docs/FORMAT.md §9) takes the same path: the
  // shader evaluates each tile's rung from its raw form (§8.1) as the
  // server does (§9.4)
  try {
    if (forceServer) throw new Error("server rendering asked for");
    renderer = new Renderer(canvas);
    cache = new TileCache({
      textureId: t.id,
      tileSize: t.tile_size,
      planes: viewerPlanes(t),
      upload: (raw) => renderer.upload(raw),
      release: (gpu) => renderer.release(gpu),
      limitBytes: CACHE_BYTES,
      onChange: requestFrame,
    });
    interactive(canvas);
  } catch (e) {
    renderer = null;
    canvas.hidden = true;
    fallbackBox.hidden = false;
    server = new ServerTiles(fallbackBox, t.id, t, requestFrame);
    interactive(fallbackBox);
    showNotice(
      `WebGL2 is unavailable (${e.message}): the server relights the tiles, which is slower.`,
    );
  }
  if (problems.length) showNotice(problems.join("; "));
  panel.hidden = false;
  disc = new LightDisc(document.getElementById("light-disc"), (light) => setView({ light }));
  view = fitView();
  setView(fromHash, { updateHash: Object.keys(fromHash).length === 0 });
}

start();
