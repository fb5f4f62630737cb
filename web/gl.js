// gl.js: the WebGL2 renderer. Each tile is one integer RGBA 2D texture
// array, its planes packed four to a layer (layer 0: R, G, B, k0; layer 1:
// k1 … k4; layer 2: k5, residual), so relighting a texel takes three
// fetches; it is drawn as a quad over its core, and the fragment shader
// relights texels with the quantised evaluator of src/model/evaluate.rs and
// filters the relit colours bilinearly, reading across tile seams from the
// tile's stored border. A version-2 tile (docs/FORMAT.md §7.5) brings its own
// scale and bias per plane: its weights are computed per light and tile, and
// its colour is (q − bias)·scale. A model-ladder tile (version 3, §8.1,
// §9.4) packs its rung's planes the same way, p in layer p >> 2, and the
// shader sums its lobes with the weights web/ladder.js computes per light
// and tile, as src/relit/ladder.rs does.

import { ladderWeights } from "./ladder.js";

const VERTEX = `#version 300 es
precision highp float;
uniform vec4 u_rect;          // the tile's core, level texels: x0, y0, x1, y1
uniform vec2 u_origin;        // level texel at the canvas' top-left corner
uniform float u_texelsPerPixel;
uniform vec2 u_canvas;        // canvas size in device pixels
void main() {
  vec2 corner = vec2(float(gl_VertexID & 1), float(gl_VertexID >> 1));
  vec2 t = mix(u_rect.xy, u_rect.zw, corner);
  vec2 p = (t - u_origin) / u_texelsPerPixel;
  gl_Position = vec4(p.x / u_canvas.x * 2.0 - 1.0, 1.0 - p.y / u_canvas.y * 2.0, 0.0, 1.0);
}`;

const FRAGMENT = `#version 300 es
precision highp float;
precision highp int;
precision highp usampler2DArray;
uniform usampler2DArray u_planes;
uniform ivec2 u_stored;        // stored rectangle (core + borders), texels
uniform vec2 u_storedOrigin;   // its top-left, level texels
uniform vec2 u_origin;
uniform float u_texelsPerPixel;
uniform vec2 u_canvas;
// TexelEvaluator::new: w_j = scale_j·b_j(l), w0 = −Σ bias_j·scale_j·b_j
// (computed in f64 and rounded to f32 by the caller, as in Rust), and
// color_gain = k / (2^bits − 1)
uniform float u_w[6];
uniform float u_w0;
uniform float u_colorGain;
uniform float u_maxCode;
uniform bool u_perTile;        // version-2 tile: colour (q − bias)·scale, u_colorGain = k
uniform vec3 u_colorScale;
uniform vec3 u_colorBias;
uniform int u_mode;            // 0 relit, 1 colour map, 2 residual, 3 + j plane k_j
uniform bool u_linear;         // value space linear: sRGB-encode for display
// A ladder tile (docs/FORMAT.md §9.4): its rung 1 … 4 (0 for a version-1 or
// -2 tile), M, LadderWeights::new's numbers (lobe l's w_j at u_lw[16·l + j],
// its W0 at u_lw0[l]) and k'; its colour numbers in u_colorScale/u_colorBias.
uniform int u_rung;
uniform int u_terms;
uniform float u_lw[48];
uniform vec3 u_lw0;
uniform float u_k;
out vec4 outColor;

// The value one texel contributes in the current mode.
vec3 texel(ivec2 p) {
  vec4 a = vec4(texelFetch(u_planes, ivec3(p, 0), 0));   // R, G, B, k0 codes
  vec3 base = u_perTile ? (a.rgb - u_colorBias) * u_colorScale : a.rgb;
  if (u_mode == 1) return u_perTile ? base : a.rgb / u_maxCode;
  vec4 b = vec4(texelFetch(u_planes, ivec3(p, 1), 0));   // k1, k2, k3, k4
  vec4 c = vec4(texelFetch(u_planes, ivec3(p, 2), 0));   // k5, residual
  if (u_mode == 0) {
    // TexelEvaluator::texel, term by term in the same order
    float f = u_w0
      + a.a * u_w[0]
      + b.r * u_w[1]
      + b.g * u_w[2]
      + b.b * u_w[3]
      + b.a * u_w[4]
      + c.r * u_w[5];
    float g = u_colorGain * f;
    // clamp_value: negative (and NaN) to 0
    return max(base * g, vec3(0.0));
  }
  float q = u_mode == 2 ? c.g : u_mode == 3 ? a.a : u_mode == 8 ? c.r : b[u_mode - 4];
  return vec3(q / u_maxCode);
}

// LadderWeights::lobe: W0 + Σ q_j·w_j in f32, in increasing j (plane
// first + j in layer p >> 2, channel p & 3; each layer fetched once).
float ladderLobe(ivec2 p, int l, int first) {
  float f = u_lw0[l];
  int layer = -1;
  vec4 v = vec4(0.0);
  for (int j = 0; j < 16; j += 1) {
    if (j >= u_terms) break;
    int plane = first + j;
    if ((plane >> 2) != layer) {
      layer = plane >> 2;
      v = vec4(texelFetch(u_planes, ivec3(p, layer), 0));
    }
    f += v[plane & 3] * u_lw[l * 16 + j];
  }
  return f;
}

// LadderWeights::texel: the rung's formula, × k', clamped at 0 (lobes as
// lobe_start places them: rungs 1–3 after the colour planes, rung 4 R, G, B).
vec3 ladderTexel(ivec2 p) {
  if (u_mode >= 3) {
    // plane k_j: the first lobe's term j
    int plane = (u_rung == 4 ? 0 : 3) + u_mode - 3;
    return vec3(float(texelFetch(u_planes, ivec3(p, plane >> 2), 0)[plane & 3]) / u_maxCode);
  }
  if (u_rung == 4) {
    // no colour planes: the colour view shows the relit value too
    vec3 f = vec3(ladderLobe(p, 0, 0), ladderLobe(p, 1, u_terms), ladderLobe(p, 2, 2 * u_terms));
    return max(u_k * f, vec3(0.0));
  }
  vec3 base = (vec4(texelFetch(u_planes, ivec3(p, 0), 0)).rgb - u_colorBias) * u_colorScale;
  if (u_mode == 1) return base;
  float fd = ladderLobe(p, 0, 3);
  if (u_rung == 3) {
    float fs = ladderLobe(p, 1, 3 + u_terms);
    return max(u_k * (base * fd + fs), vec3(0.0));
  }
  float g = u_k * fd;
  return max(base * g, vec3(0.0));
}

vec3 value(ivec2 p) {
  return u_rung > 0 ? ladderTexel(p) : texel(p);
}

// Turbo colour map (polynomial fit by A. Mikhailov, Google, 2019), for planes in false colour.
vec3 turbo(float t) {
  t = clamp(t, 0.0, 1.0);
  const vec4 r4 = vec4(0.13572138, 4.61539260, -42.66032258, 132.13108234);
  const vec4 g4 = vec4(0.09140261, 2.19418839, 4.84296658, -14.18503333);
  const vec4 b4 = vec4(0.10667330, 12.64194608, -60.58204836, 110.36276771);
  const vec2 r2 = vec2(-152.94239396, 59.28637943);
  const vec2 g2 = vec2(4.27729857, 2.82956604);
  const vec2 b2 = vec2(-89.90310912, 27.34824973);
  vec4 v4 = vec4(1.0, t, t * t, t * t * t);
  vec2 v2 = v4.zw * v4.z;
  return vec3(dot(v4, r4) + dot(v2, r2), dot(v4, g4) + dot(v2, g2), dot(v4, b4) + dot(v2, b2));
}

// model::image::linear_to_srgb
vec3 linearToSrgb(vec3 v) {
  return mix(1.055 * pow(v, vec3(1.0 / 2.4)) - 0.055, v * 12.92, lessThanEqual(v, vec3(0.0031308)));
}

void main() {
  vec2 p = vec2(gl_FragCoord.x, u_canvas.y - gl_FragCoord.y);   // canvas pixel, top-left origin
  vec2 s = u_origin + p * u_texelsPerPixel - 0.5 - u_storedOrigin; // stored texel index space
  vec2 i0 = floor(s);
  vec2 f = s - i0;
  ivec2 hi = u_stored - 1;
  ivec2 a = clamp(ivec2(i0), ivec2(0), hi);
  ivec2 b = clamp(ivec2(i0) + 1, ivec2(0), hi);
  // bilinear filtering of the relit values (not of the codes: relighting is
  // not linear in them); at a texel centre the weights are exactly 1 and 0
  vec3 c = mix(mix(value(a), value(ivec2(b.x, a.y)), f.x), mix(value(ivec2(a.x, b.y)), value(b), f.x), f.y);
  if (u_mode >= 2) {
    c = turbo(c.r);
  } else {
    c = clamp(c, 0.0, 1.0);
    if (u_linear) c = clamp(linearToSrgb(c), 0.0, 1.0);
  }
  // codec::image_out::to_u8: round(v · 255), half up
  outColor = vec4(floor(c * 255.0 + 0.5) / 255.0, 1.0);
}`;

function compile(gl, type, source) {
  const s = gl.createShader(type);
  gl.shaderSource(s, source);
  gl.compileShader(s);
  if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) {
    throw new Error(`shader: ${gl.getShaderInfoLog(s)}`);
  }
  return s;
}

/** The per-light uniforms, as TexelEvaluator::new computes them (f64, then f32). */
export function evaluatorUniforms(coefParams, basisRow, k, maxCode) {
  const w = [];
  let w0 = 0;
  for (let j = 0; j < 6; j += 1) {
    const s = coefParams[j].scale; // already an f32 value
    w.push(Math.fround(s * basisRow[j]));
    w0 -= coefParams[j].bias * s * basisRow[j];
  }
  const kk = Number.isFinite(k) ? Math.max(0, Math.fround(k)) : 0;
  return { w, w0: Math.fround(w0), colorGain: Math.fround(kk / Math.fround(maxCode)) };
}

/**
 * The uniforms of a version-2 tile (docs/FORMAT.md §7.5): the weights from
 * its own coefficient planes (k0 … k5 follow the 3 colour planes), once per
 * light and tile, and the gain k itself (its colour carries its own scale).
 */
export function tileEvaluator(tile, basisRow, k) {
  const coef = tile.quant.slice(tile.coefLayer, tile.coefLayer + 6);
  return evaluatorUniforms(coef, basisRow, k, 1);
}

export class Renderer {
  /** Throws when WebGL2 is unavailable. */
  constructor(canvas) {
    const gl = canvas.getContext("webgl2", {
      alpha: false,
      antialias: false,
      depth: false,
      premultipliedAlpha: false,
      preserveDrawingBuffer: true,
    });
    if (!gl) throw new Error("WebGL2 is not available");
    this.gl = gl;
    this.canvas = canvas;
    const program = gl.createProgram();
    gl.attachShader(program, compile(gl, gl.VERTEX_SHADER, VERTEX));
    gl.attachShader(program, compile(gl, gl.FRAGMENT_SHADER, FRAGMENT));
    gl.linkProgram(program);
    if (!gl.getProgramParameter(program, gl.LINK_STATUS)) {
      throw new Error(`shader link: ${gl.getProgramInfoLog(program)}`);
    }
    this.program = program;
    this.loc = {};
    const n = gl.getProgramParameter(program, gl.ACTIVE_UNIFORMS);
    for (let i = 0; i < n; i += 1) {
      const name = gl.getActiveUniform(program, i).name.replace(/\[0\]$/, "");
      this.loc[name] = gl.getUniformLocation(program, name);
    }
    this.vao = gl.createVertexArray();
  }

  /**
   * Uploads a parsed raw tile (colour and coefficients, residual optional;
   * or a ladder tile's planes); returns its GPU handle and size in bytes.
   */
  upload(raw) {
    if (!raw.ladder && (raw.colorLayer !== 0 || raw.coefLayer !== 3)) throw new Error("a raw tile without its colour and coefficient planes");
    const gl = this.gl;
    const n = raw.width * raw.height;
    const sixteen = raw.bits === 16;
    const layers = raw.ladder ? Math.ceil(raw.planes / 4) : 3;
    // planes 0…P−1 to layer p >> 2, channel p & 3
    const packed = sixteen ? new Uint16Array(n * 4 * layers) : new Uint8Array(n * 4 * layers);
    for (let p = 0; p < raw.planes; p += 1) {
      const plane = raw.data.subarray(p * n, (p + 1) * n);
      const base = (p >> 2) * n * 4 + (p & 3);
      for (let i = 0; i < n; i += 1) packed[base + 4 * i] = plane[i];
    }
    const tex = gl.createTexture();
    gl.bindTexture(gl.TEXTURE_2D_ARRAY, tex);
    gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
    gl.texImage3D(
      gl.TEXTURE_2D_ARRAY,
      0,
      sixteen ? gl.RGBA16UI : gl.RGBA8UI,
      raw.width,
      raw.height,
      layers,
      0,
      gl.RGBA_INTEGER,
      sixteen ? gl.UNSIGNED_SHORT : gl.UNSIGNED_BYTE,
      packed,
    );
    // integer textures are never filtered: the shader fetches texels
    for (const p of [gl.TEXTURE_MIN_FILTER, gl.TEXTURE_MAG_FILTER]) gl.texParameteri(gl.TEXTURE_2D_ARRAY, p, gl.NEAREST);
    gl.texParameteri(gl.TEXTURE_2D_ARRAY, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE);
    gl.texParameteri(gl.TEXTURE_2D_ARRAY, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);
    return { texture: tex, bytes: packed.byteLength };
  }

  release(gpu) {
    this.gl.deleteTexture(gpu.texture);
  }

  /**
   * Draws a frame. `frame`: canvas size, background, common uniforms
   * (evaluator, mode, maxCode, linear) and `draws`: [{tile, origin,
   * texelsPerPixel}] in painting order (coarse placeholders first).
   */
  draw(frame) {
    const gl = this.gl;
    const L = this.loc;
    gl.viewport(0, 0, frame.width, frame.height);
    gl.clearColor(0.08, 0.09, 0.1, 1);
    gl.clear(gl.COLOR_BUFFER_BIT);
    gl.useProgram(this.program);
    gl.bindVertexArray(this.vao);
    gl.uniform2f(L.u_canvas, frame.width, frame.height);
    gl.uniform1i(L.u_mode, frame.mode);
    gl.uniform1i(L.u_linear, frame.linear ? 1 : 0);
    gl.uniform1i(L.u_planes, 0);
    gl.activeTexture(gl.TEXTURE0);
    for (const d of frame.draws) {
      const t = d.tile;
      gl.uniform1i(L.u_rung, t.ladder ? t.rung : 0);
      if (t.ladder) {
        // version 3: LadderWeights::new per light and tile
        const lw = ladderWeights(t, frame.light, frame.k);
        gl.uniform1i(L.u_terms, lw.terms);
        gl.uniform1fv(L.u_lw, lw.w);
        gl.uniform3f(L.u_lw0, lw.w0[0], lw.w0[1], lw.w0[2]);
        gl.uniform1f(L.u_k, lw.k);
        gl.uniform1f(L.u_maxCode, 2 ** t.bits - 1);
        const c = lw.color;
        gl.uniform3f(L.u_colorScale, c[0].scale, c[1].scale, c[2].scale);
        gl.uniform3f(L.u_colorBias, c[0].bias, c[1].bias, c[2].bias);
        this.drawTile(t, d);
        continue;
      }
      // version 1: the texture's evaluator; version 2: the tile's own
      const ev = t.quant ? tileEvaluator(t, frame.basisRow, frame.k) : frame.eval;
      gl.uniform1fv(L.u_w, ev.w);
      gl.uniform1f(L.u_w0, ev.w0);
      gl.uniform1f(L.u_colorGain, ev.colorGain);
      gl.uniform1f(L.u_maxCode, t.quant ? 2 ** t.bits - 1 : frame.maxCode);
      gl.uniform1i(L.u_perTile, t.quant ? 1 : 0);
      if (t.quant) {
        const c = t.quant.slice(0, 3);
        gl.uniform3f(L.u_colorScale, c[0].scale, c[1].scale, c[2].scale);
        gl.uniform3f(L.u_colorBias, c[0].bias, c[1].bias, c[2].bias);
      }
      this.drawTile(t, d);
    }
  }

  /** One tile's quad (its evaluator's uniforms already set). */
  drawTile(t, d) {
    const gl = this.gl;
    const L = this.loc;
    gl.bindTexture(gl.TEXTURE_2D_ARRAY, t.gpu.texture);
    gl.uniform4f(L.u_rect, t.coreX, t.coreY, t.coreX + t.coreW, t.coreY + t.coreH);
    gl.uniform2f(L.u_origin, d.origin[0], d.origin[1]);
    gl.uniform1f(L.u_texelsPerPixel, d.texelsPerPixel);
    gl.uniform2i(L.u_stored, t.width, t.height);
    gl.uniform2f(L.u_storedOrigin, t.coreX - t.border.left, t.coreY - t.border.top);
    gl.drawArrays(gl.TRIANGLE_STRIP, 0, 4);
  }

  /** The canvas's RGBA bytes, row 0 at the top. */
  readPixels() {
    const gl = this.gl;
    const { width, height } = this.canvas;
    const bottomUp = new Uint8Array(width * height * 4);
    gl.readPixels(0, 0, width, height, gl.RGBA, gl.UNSIGNED_BYTE, bottomUp);
    const out = new Uint8Array(bottomUp.length);
    const row = width * 4;
    for (let y = 0; y < height; y += 1) out.set(bottomUp.subarray((height - 1 - y) * row, (height - y) * row), y * row);
    return out;
  }
}
