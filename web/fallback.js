// fallback.js: the viewer without WebGL2: the server relights the tiles
// (`relit.jpg`) and they are laid out as images at the level the zoom needs.
// Slower (one request per tile per light), but the same view and controls.

import { withLink } from "./api.js";
import { lightText } from "./light.js";
import { chooseLevel, levelMapping, visibleTiles } from "./tiles.js";

export class ServerTiles {
  constructor(container, textureId, manifest, onChange) {
    this.container = container;
    this.base = `/v1/textures/${encodeURIComponent(textureId)}/tiles`;
    this.manifest = manifest;
    this.onChange = onChange;
    this.images = new Map();
    this.requests = 0;
    this.lightTimer = null;
    this.shownLight = null;
  }

  /** Places the tiles of the view; returns {ready, inFlight}. */
  render(view, width, height) {
    const m = this.manifest;
    const level = chooseLevel(m.levels.length, view.zoom);
    const tiles = visibleTiles(m, level, view, width, height, 1);
    const { origin, texelsPerPixel } = levelMapping(view, level, width, height, 1);
    const query = `light=${lightText(view.light)}&k=${view.k}`;
    // while the light is dragged, wait for it to rest before asking again
    if (query !== this.shownLight) {
      clearTimeout(this.lightTimer);
      if (this.shownLight === null) this.shownLight = query;
      else this.lightTimer = setTimeout(() => {
        this.shownLight = query;
        this.onChange();
      }, 120);
    }
    const keep = new Set();
    const T = m.tile_size;
    for (const t of tiles) {
      const key = `${t.level}/${t.x}/${t.y}`;
      keep.add(key);
      let img = this.images.get(key);
      if (!img) {
        img = new Image();
        img.onload = img.onerror = () => this.onChange();
        this.container.append(img);
        this.images.set(key, img);
      }
      const src = withLink(`${this.base}/${key}/relit.jpg?${this.shownLight}`);
      if (img.dataset.src !== src) {
        img.dataset.src = src;
        img.src = src;
        this.requests += 1;
      }
      const info = m.levels[level];
      const w = Math.min(T, info.width - t.x * T);
      const h = Math.min(T, info.height - t.y * T);
      img.style.left = `${(t.x * T - origin[0]) / texelsPerPixel}px`;
      img.style.top = `${(t.y * T - origin[1]) / texelsPerPixel}px`;
      img.style.width = `${w / texelsPerPixel}px`;
      img.style.height = `${h / texelsPerPixel}px`;
    }
    for (const [key, img] of this.images) {
      if (!keep.has(key)) {
        img.remove();
        this.images.delete(key);
      }
    }
    const pending = [...this.images.values()].filter((i) => !i.complete).length;
    return { ready: pending === 0 && this.shownLight === query, inFlight: pending, level, tiles: tiles.length };
  }
}
