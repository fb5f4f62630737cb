// light.js: light directions as relume defines them (docs/FORMAT.md §1:
// x right, y up the image, z toward the camera): parsing the forms the API
// accepts, the server's 10⁻⁶ snapping, the basis row of the model, and the
// hemisphere-disc widget that sets the light by dragging.

/** Normalises (x, y, z) as model::LightDir::new does (scaled by the largest component first). */
export function normalise(x, y, z) {
  if (![x, y, z].every(Number.isFinite)) throw new Error(`light (${x}, ${y}, ${z}) is not finite`);
  const m = Math.max(Math.abs(x), Math.abs(y), Math.abs(z));
  const [sx, sy, sz] = m > 0 ? [x / m, y / m, z / m] : [0, 0, 0];
  const ns = Math.sqrt(sx * sx + sy * sy + sz * sz);
  if (m * ns <= 1e-12) throw new Error(`light (${x}, ${y}, ${z}) has zero length`);
  return [sx / ns, sy / ns, sz / ns];
}

/** From azimuth (degrees, counter-clockwise from +x toward +y) and elevation (degrees above the plane). */
export function fromAzimuthElevation(az, el) {
  if (!Number.isFinite(az) || !Number.isFinite(el)) throw new Error(`azimuth/elevation ${az}:${el} is not finite`);
  if (el < -90 || el > 90) throw new Error(`elevation ${el} is outside -90..90 degrees`);
  const a = (az * Math.PI) / 180;
  const e = (el * Math.PI) / 180;
  return normalise(Math.cos(e) * Math.cos(a), Math.cos(e) * Math.sin(a), Math.sin(e));
}

/** Parses `X,Y,Z` or `AZIMUTH:ELEVATION`, like the API's `light` parameter. */
export function parseLight(text) {
  const t = String(text).trim();
  const num = (s) => {
    const v = s.trim() === "" ? NaN : Number(s.trim());
    if (!Number.isFinite(v)) throw new Error(`'${s.trim()}' in light '${t}' is not a number`);
    return v;
  };
  if (t.includes(":")) {
    const p = t.split(":");
    if (p.length !== 2) throw new Error(`light '${t}' must be AZIMUTH:ELEVATION in degrees`);
    return fromAzimuthElevation(num(p[0]), num(p[1]));
  }
  const p = t.split(",");
  if (p.length !== 3) throw new Error(`light '${t}' must be X,Y,Z or AZIMUTH:ELEVATION`);
  return normalise(num(p[0]), num(p[1]), num(p[2]));
}

const LIGHT_STEPS = 1e6;

/** Rust's f64::round: halves away from zero. */
function roundHalfAway(v) {
  return Math.sign(v) * Math.round(Math.abs(v));
}

/** The light the server relights with: each component snapped to 10⁻⁶, then normalised (http::render::LightKey). */
export function snapLight([x, y, z]) {
  const q = (v) => roundHalfAway(Math.min(1, Math.max(-1, v)) * LIGHT_STEPS);
  return normalise(q(x) / LIGHT_STEPS, q(y) / LIGHT_STEPS, q(z) / LIGHT_STEPS);
}

/** The basis row [lu², lv², lu·lv, lu, lv, 1] (model::basis), in f64. */
export function basis([lu, lv]) {
  return [lu * lu, lv * lv, lu * lv, lu, lv, 1];
}

/** Azimuth and elevation in degrees. */
export function azimuthElevation([x, y, z]) {
  let az = (Math.atan2(y, x) * 180) / Math.PI;
  if (az < 0) az += 360;
  return [az, (Math.asin(Math.max(-1, Math.min(1, z))) * 180) / Math.PI];
}

/** The light as the URL writes it: `X,Y,Z` with 6 decimals. */
export function lightText(l) {
  return l.map((v) => (Math.abs(v) < 5e-7 ? "0" : v.toFixed(6).replace(/\.?0+$/, ""))).join(",");
}

/** The light over the point (u, v) of the unit disc (u right, v up), on the upper hemisphere. */
export function lightFromDisc(u, v) {
  const r = Math.hypot(u, v);
  const [su, sv] = r > 1 ? [u / r, v / r] : [u, v];
  const z = Math.sqrt(Math.max(0, 1 - su * su - sv * sv));
  return normalise(su, sv, Math.max(z, 1e-6));
}

/**
 * The light widget: a disc showing the hemisphere seen from above, a dot at
 * the light's (lu, lv); dragging in it calls `onChange(light)`.
 */
export class LightDisc {
  constructor(canvas, onChange) {
    this.canvas = canvas;
    this.onChange = onChange;
    this.light = [0, 0, 1];
    const set = (e) => {
      const r = canvas.getBoundingClientRect();
      const u = ((e.clientX - r.left) / r.width) * 2 - 1;
      const v = 1 - ((e.clientY - r.top) / r.height) * 2;
      this.onChange(lightFromDisc(u, v));
    };
    canvas.addEventListener("pointerdown", (e) => {
      canvas.setPointerCapture(e.pointerId);
      set(e);
    });
    canvas.addEventListener("pointermove", (e) => {
      if (canvas.hasPointerCapture(e.pointerId)) set(e);
    });
  }

  draw(light) {
    this.light = light;
    const c = this.canvas;
    const dpr = window.devicePixelRatio || 1;
    const side = c.clientWidth * dpr;
    if (c.width !== side) {
      c.width = side;
      c.height = side;
    }
    const g = c.getContext("2d");
    const r = side / 2;
    g.clearRect(0, 0, side, side);
    const grad = g.createRadialGradient(r + light[0] * r * 0.6, r - light[1] * r * 0.6, r * 0.05, r, r, r);
    grad.addColorStop(0, "#5a5f66");
    grad.addColorStop(1, "#1b1e22");
    g.fillStyle = grad;
    g.beginPath();
    g.arc(r, r, r - dpr, 0, 2 * Math.PI);
    g.fill();
    g.strokeStyle = "#3d434b";
    g.lineWidth = dpr;
    for (const f of [1 / 3, 2 / 3]) {
      g.beginPath();
      // elevation rings at 30° and 60°: radius cos(elevation)
      g.arc(r, r, (r - dpr) * Math.cos(((f * 90) * Math.PI) / 180), 0, 2 * Math.PI);
      g.stroke();
    }
    g.beginPath();
    g.moveTo(r, dpr);
    g.lineTo(r, side - dpr);
    g.moveTo(dpr, r);
    g.lineTo(side - dpr, r);
    g.stroke();
    const [x, y] = [r + light[0] * (r - dpr), r - light[1] * (r - dpr)];
    g.fillStyle = light[2] >= 0 ? "#f0b43c" : "#8a6a2a";
    g.beginPath();
    g.arc(x, y, 5 * dpr, 0, 2 * Math.PI);
    g.fill();
  }
}
