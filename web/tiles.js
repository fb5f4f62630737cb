// tiles.js: which tiles a view needs and getting them: the mip level for a
// zoom (never more than twice the texels the screen shows), the tiles of that
// level under the canvas, the raw tile form (docs/FORMAT.md §8) fetched and
// parsed (only the plane groups the viewer draws: `viewerPlanes`), and a
// bounded LRU cache of uploaded tiles (a limit in bytes).

import { withLink } from "./api.js";
import { terms } from "./ladder.js";

/** The level for `deviceZoom` device pixels per level-0 texel: the nearest in log2, so a level-L texel spans 1/√2 … √2 pixels (at most 2 texels per pixel) when the level exists. */
export function chooseLevel(levels, deviceZoom) {
  const l = Math.floor(Math.log2(1 / deviceZoom) + 0.5);
  return Math.min(levels - 1, Math.max(0, l));
}

/** The level-L texel at the canvas' top-left corner and the level texels per device pixel. */
export function levelMapping(view, level, width, height, dpr) {
  const zd = view.zoom * dpr;
  const scale = 2 ** level;
  return {
    origin: [(view.x - width / (2 * zd)) / scale, (view.y - height / (2 * zd)) / scale],
    texelsPerPixel: 1 / (zd * scale),
  };
}

/** Tiles [{level, x, y}] of `level` under a canvas of width × height device pixels, centre first. */
export function visibleTiles(manifest, level, view, width, height, dpr) {
  const info = manifest.levels[level];
  const T = manifest.tile_size;
  const { origin, texelsPerPixel } = levelMapping(view, level, width, height, dpr);
  const u0 = Math.max(0, origin[0]);
  const v0 = Math.max(0, origin[1]);
  const u1 = Math.min(info.width, origin[0] + width * texelsPerPixel);
  const v1 = Math.min(info.height, origin[1] + height * texelsPerPixel);
  if (u1 <= u0 || v1 <= v0) return [];
  const eps = 1e-7;
  const tiles = [];
  for (let y = Math.floor(v0 / T); y <= Math.floor((v1 - eps) / T); y += 1) {
    for (let x = Math.floor(u0 / T); x <= Math.floor((u1 - eps) / T); x += 1) tiles.push({ level, x, y });
  }
  const cx = (u0 + u1) / 2 / T - 0.5;
  const cy = (v0 + v1) / 2 / T - 0.5;
  tiles.sort((a, b) => Math.hypot(a.x - cx, a.y - cy) - Math.hypot(b.x - cx, b.y - cy));
  return tiles;
}

/**
 * The `planes=` list of the raw tiles the viewer asks for: colour and
 * coefficients, and the residual when the manifest lists it (the residual
 * view). Never the normals, which the viewer does not draw. An explicit list
 * must be stored in full, so the residual is asked for only when it exists.
 */
export function viewerPlanes(manifest) {
  // a ladder tile's raw form always holds every plane of its rung (§8.1)
  if (manifest.version === 3 || manifest.model) return null;
  return manifest.planes.some((p) => p.name === "residual") ? "color,coef,residual" : "color,coef";
}

const LITTLE_ENDIAN = new Uint8Array(new Uint16Array([1]).buffer)[0] === 1;

/**
 * Parses a raw tile (codec::raw_tile, docs/FORMAT.md §8): header fields, the
 * planes as one typed array, and for version 2 each plane's own {scale, bias}
 * (`quant`, null for version 1, where the manifest's apply).
 */
export function parseRaw(buffer) {
  const b = new Uint8Array(buffer);
  if (b.length < 16 || String.fromCharCode(b[0], b[1], b[2], b[3]) !== "RLRW") throw new Error("not a raw tile");
  const version = b[4];
  if (version === 3) return parseRawLadder(buffer);
  if (version !== 1 && version !== 2) throw new Error(`raw tile version ${version} is not supported`);
  const bits = b[5];
  const planes = b[6];
  const groups = b[7];
  const width = b[8] | (b[9] << 8);
  const height = b[10] | (b[11] << 8);
  const border = { left: b[12], top: b[13], right: b[14], bottom: b[15] };
  if (bits !== 8 && bits !== 16) throw new Error(`raw tile with ${bits} bits`);
  const n = width * height * planes;
  const start = version === 2 ? 16 + 8 * planes : 16;
  if (b.length !== start + n * (bits / 8)) throw new Error(`raw tile of ${b.length} bytes, expected ${start + n * (bits / 8)}`);
  let quant = null;
  if (version === 2) {
    const view = new DataView(buffer, 16, 8 * planes);
    quant = [];
    for (let p = 0; p < planes; p += 1) quant.push({ scale: view.getFloat32(8 * p, true), bias: view.getFloat32(8 * p + 4, true) });
  }
  let data;
  if (bits === 8) data = new Uint8Array(buffer, start, n);
  else if (LITTLE_ENDIAN) data = new Uint16Array(buffer, start, n);
  else {
    data = new Uint16Array(n);
    for (let i = 0; i < n; i += 1) data[i] = b[start + 2 * i] | (b[start + 1 + 2 * i] << 8);
  }
  // layers: colour (3) if present, then coefficients (6), then the residual
  let layer = 0;
  const at = {};
  for (const [bit, name, count] of [[1, "color", 3], [2, "coef", 6], [4, "residual", 1]]) {
    at[name] = groups & bit ? layer : -1;
    if (groups & bit) layer += count;
  }
  return { version, bits, planes, groups, width, height, border, data, quant, colorLayer: at.color, coefLayer: at.coef, residualLayer: at.residual };
}

/** The planes of a raw tile's body as one typed array (16-bit little-endian). */
function planeCodes(buffer, start, n, bits) {
  const b = new Uint8Array(buffer);
  if (bits === 8) return new Uint8Array(buffer, start, n);
  if (LITTLE_ENDIAN) return new Uint16Array(buffer, start, n);
  const data = new Uint16Array(n);
  for (let i = 0; i < n; i += 1) data[i] = b[start + 2 * i] | (b[start + 1 + 2 * i] << 8);
  return data;
}

/** Coefficient counts of rungs 1 … 4 by terms M: codec::tile::ladder's check. */
function rungPlanes(rung, m) {
  return rung <= 2 ? 3 + m : rung === 3 ? 3 + 2 * m : 3 * m;
}

/**
 * Parses a version-3 raw tile (a model-ladder tile, docs/FORMAT.md §8.1):
 * its rung, basis id, each plane's mode and {scale, bias}, and the planes.
 */
export function parseRawLadder(buffer) {
  const b = new Uint8Array(buffer);
  if (b.length < 20) throw new Error(`raw ladder tile of ${b.length} bytes`);
  const bits = b[5];
  const planes = b[6];
  const rung = b[7];
  const width = b[8] | (b[9] << 8);
  const height = b[10] | (b[11] << 8);
  const border = { left: b[12], top: b[13], right: b[14], bottom: b[15] };
  const basisId = b[16];
  if (bits !== 8 && bits !== 16) throw new Error(`raw tile with ${bits} bits`);
  if (rung < 1 || rung > 4 || (rung === 1) !== (basisId === 0)) throw new Error(`rung ${rung} with basis id ${basisId}`);
  if (planes !== rungPlanes(rung, terms(basisId))) throw new Error(`${planes} planes for rung ${rung}`);
  const start = 20 + 12 * planes;
  const n = width * height * planes;
  if (b.length !== start + n * (bits / 8)) throw new Error(`raw tile of ${b.length} bytes, expected ${start + n * (bits / 8)}`);
  const view = new DataView(buffer, 20, 12 * planes);
  const quant = [];
  const modes = [];
  for (let p = 0; p < planes; p += 1) {
    modes.push(view.getUint8(12 * p));
    quant.push({ scale: view.getFloat32(12 * p + 4, true), bias: view.getFloat32(12 * p + 8, true) });
  }
  return { version: 3, ladder: true, rung, basisId, bits, planes, width, height, border, data: planeCodes(buffer, start, n, bits), quant, modes, colorLayer: rung === 4 ? -1 : 0, coefLayer: -1, residualLayer: -1 };
}

/**
 * Uploaded tiles by "level/x/y", least recently used first (a Map keeps
 * insertion order; a use re-inserts). `want(tiles)` fetches the missing ones,
 * at most `concurrency` at once, nearest the centre first; tiles no longer
 * wanted that have not started are dropped from the queue.
 */
export class TileCache {
  constructor({ textureId, tileSize, planes, upload, release, limitBytes, concurrency = 6, onChange }) {
    this.base = `/v1/textures/${encodeURIComponent(textureId)}/tiles`;
    // only the groups the viewer draws: a raw tile without `planes` holds
    // every stored group, the normals too
    this.planes = planes;
    this.tileSize = tileSize;
    this.upload = upload;
    this.release = release;
    this.limitBytes = limitBytes;
    this.concurrency = concurrency;
    this.onChange = onChange;
    this.tiles = new Map();
    this.loading = new Map();
    this.queue = [];
    this.wanted = new Set();
    this.bytes = 0;
    this.requests = 0;
    this.errors = [];
  }

  static key(t) {
    return `${t.level}/${t.x}/${t.y}`;
  }

  /** The uploaded tile, if any (marks it used). */
  get(t) {
    const k = TileCache.key(t);
    const e = this.tiles.get(k);
    if (e) {
      this.tiles.delete(k);
      this.tiles.set(k, e);
    }
    return e;
  }

  /** Every uploaded tile of `level`. */
  ofLevel(level) {
    return [...this.tiles.values()].filter((e) => e.level === level);
  }

  get inFlight() {
    return this.loading.size + this.queue.length;
  }

  want(tiles) {
    this.wanted = new Set(tiles.map(TileCache.key));
    this.queue = tiles.filter((t) => {
      const k = TileCache.key(t);
      return !this.tiles.has(k) && !this.loading.has(k) && !this.errors.some((e) => e.key === k);
    });
    this.pump();
  }

  pump() {
    while (this.loading.size < this.concurrency && this.queue.length > 0) {
      const t = this.queue.shift();
      const k = TileCache.key(t);
      this.loading.set(k, this.fetchTile(t, k));
    }
  }

  async fetchTile(t, k) {
    this.requests += 1;
    try {
      const query = this.planes ? `?planes=${this.planes}` : "";
      const r = await fetch(withLink(`${this.base}/${t.level}/${t.x}/${t.y}/raw${query}`));
      if (!r.ok) {
        let message = `${r.status}`;
        try {
          message = (await r.json()).error.message;
        } catch (_) {
          // not JSON
        }
        throw new Error(`tile ${k}: ${message}`);
      }
      const raw = parseRaw(await r.arrayBuffer());
      const gpu = this.upload(raw);
      const T = this.tileSize;
      const entry = {
        key: k,
        level: t.level,
        x: t.x,
        y: t.y,
        gpu,
        bytes: gpu.bytes,
        width: raw.width,
        height: raw.height,
        border: raw.border,
        coreX: t.x * T,
        coreY: t.y * T,
        coreW: raw.width - raw.border.left - raw.border.right,
        coreH: raw.height - raw.border.top - raw.border.bottom,
        coefLayer: raw.coefLayer,
        residualLayer: raw.residualLayer,
        bits: raw.bits,
        quant: raw.quant,
        ladder: Boolean(raw.ladder),
        rung: raw.rung,
        basisId: raw.basisId,
      };
      this.tiles.set(k, entry);
      this.bytes += entry.bytes;
      this.evict();
    } catch (e) {
      this.errors.push({ key: k, message: e.message });
    } finally {
      this.loading.delete(k);
      this.pump();
      this.onChange();
    }
  }

  /** Drops least recently used tiles not in the current view while over the limit. */
  evict() {
    for (const [k, e] of this.tiles) {
      if (this.bytes <= this.limitBytes) break;
      if (this.wanted.has(k)) continue;
      this.tiles.delete(k);
      this.bytes -= e.bytes;
      this.release(e.gpu);
    }
  }
}
