// view_state.js: the viewer's state in the address, so a view can be shared
// and reloaded: `#light=X,Y,Z&k=K&zoom=Z&x=X&y=Y[&mode=M]` (documented in the
// README). light takes the API's forms (X,Y,Z or AZIMUTH:ELEVATION); zoom is
// screen (CSS) pixels per level-0 texel; x, y the level-0 texel at the centre
// of the view; mode one of MODES. Missing or unreadable fields keep their
// defaults, and the problem is reported.

import { lightText, parseLight } from "./light.js";

/** What the viewer can show: relit colour, the colour map, the residual, a coefficient plane. */
export const MODES = ["relit", "color", "residual", "k0", "k1", "k2", "k3", "k4", "k5"];

/** Parses the hash; returns `{view, problems}` with only the fields given. */
export function parseHash(hash) {
  const view = {};
  const problems = [];
  const q = new URLSearchParams(String(hash).replace(/^#/, ""));
  const number = (name, check) => {
    if (!q.has(name)) return;
    const v = Number(q.get(name));
    if (Number.isFinite(v) && check(v)) view[name] = v;
    else problems.push(`${name}=${q.get(name)} is not a valid value`);
  };
  if (q.has("light")) {
    try {
      view.light = parseLight(q.get("light"));
    } catch (e) {
      problems.push(e.message);
    }
  }
  number("k", (v) => v >= 0);
  number("zoom", (v) => v > 0);
  number("x", () => true);
  number("y", () => true);
  if (q.has("mode")) {
    if (MODES.includes(q.get("mode"))) view.mode = q.get("mode");
    else problems.push(`mode=${q.get("mode")} is not one of ${MODES.join(", ")}`);
  }
  return { view, problems };
}

/** The hash of a view. */
export function formatHash(v) {
  const round = (n, d) => String(Number(n.toFixed(d)));
  let s = `#light=${lightText(v.light)}&k=${round(v.k, 4)}&zoom=${round(v.zoom, 6)}&x=${round(v.x, 2)}&y=${round(v.y, 2)}`;
  if (v.mode && v.mode !== "relit") s += `&mode=${v.mode}`;
  return s;
}
