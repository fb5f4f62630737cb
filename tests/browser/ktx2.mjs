// ktx2.mjs: a relume KTX2 rendered by WebGL2 in headless chromium as an
// engine would (docs/ENGINE.md §3–§5). A loopback HTTP server serves a page,
// the KTX2, the GLSL library taken from docs/ENGINE.md and two npm modules:
// ktx-parse (reads the container) and fzstd (inflates the Zstandard
// levels). The page uploads every level into one TEXTURE_2D_ARRAY
// (texStorage3D with the full mip chain, NEAREST_MIPMAP_NEAREST) and, per
// case, draws a quad into an RGBA8 framebuffer of the case's level size,
// sampling with the doc's relumeRelight / relumeRelightWith, the mip level
// picked by the GPU from the derivatives; then reads it back (readPixels)
// to OUT/<name>.rgba, rows top first (the image's row order).
//
// A case's quad lies in world space along T (∂p/∂u) and −B (B = −∂p/∂v, up
// the image), facing N; the camera looks at it head-on (view = the frame's
// inverse, orthographic), so each pixel centre is one texel centre of the
// level and filtering does not enter. Light: either `weights` (computed
// here once, §4) from the world light as it is (a head-on quad's frame is
// the identity), or `tangent`: the fragment shader calls relumeRelightWorld
// (relumeTangentLight, relumeWeights) per fragment (§5).
//
// Every case is drawn a second time through WebGPU (SwiftShader's Vulkan)
// with the doc's WGSL: relume_relight (weights) or relume_relight_world
// (tangent: the frame and the planes' scale/bias in a uniform), the quad in
// clip space head-on (the frame enters through the light only), the texture
// written level by level (rgba8unorm, 2d-array, nearest filters), read back
// with copyTextureToBuffer to OUT/<name>.webgpu.rgba.
//
// Prints one JSON object: the container as ktx-parse read it (with, when
// `relume.planes` lists nx and ny, each level's content nx, ny codes read
// from the inflated level at the slots the JSON gives), per case its
// size, and everything that failed (page errors, shader logs, GL and WebGPU
// errors).
// Usage: node ktx2.mjs FILE.ktx2 LIBRARY.glsl LIBRARY.wgsl CASES.json OUT
// CASES.json: [{name, level, width, height, light: [x, y, z], k, mode,
//               tangent: [x, y, z], bitangent: [x, y, z], normal: [x, y, z]}]

import { createServer } from "node:http";
import { readFileSync, writeFileSync } from "node:fs";
import { createRequire } from "node:module";
import { chromium } from "playwright-core";
import { ARGS, CHROMIUM, fail } from "./lib.mjs";

const [ktxFile, libraryFile, wgslFile, casesFile, out] = process.argv.slice(2);
if (!out) fail("usage: node ktx2.mjs FILE.ktx2 LIBRARY.glsl LIBRARY.wgsl CASES.json OUT");
const resolve = createRequire(import.meta.url).resolve;
const files = {
  "/texture.ktx2": [ktxFile, "application/octet-stream"],
  "/relume.glsl": [libraryFile, "text/plain"],
  "/relume.wgsl": [wgslFile, "text/plain"],
  "/ktx-parse.mjs": [resolve("ktx-parse"), "text/javascript"],
  // fzstd's ES module build (its package "import" entry)
  "/fzstd.mjs": [resolve("fzstd").replace(/lib[\\/]index\.c?js$/, "esm/index.mjs"), "text/javascript"],
};
const cases = JSON.parse(readFileSync(casesFile, "utf8"));

const PAGE = `<!doctype html><html><body><canvas id="c" width="1" height="1"></canvas>
<script type="module">
import { read, KHR_SUPERCOMPRESSION_ZSTD } from "/ktx-parse.mjs";
import { decompress } from "/fzstd.mjs";
window.relumeModules = { read, KHR_SUPERCOMPRESSION_ZSTD, decompress };
document.documentElement.dataset.modules = "1";
</script></body></html>`;

const server = createServer((req, res) => {
  const path = new URL(req.url, "http://x").pathname;
  if (path === "/") {
    res.writeHead(200, { "content-type": "text/html" });
    return res.end(PAGE);
  }
  const f = files[path];
  if (!f) {
    res.writeHead(404);
    return res.end();
  }
  res.writeHead(200, { "content-type": f[1] });
  res.end(readFileSync(f[0]));
});
await new Promise((ok) => server.listen(0, "127.0.0.1", ok));
const base = `http://127.0.0.1:${server.address().port}`;

// WebGPU on SwiftShader besides the shared flags (WebGL2 stays on ANGLE's SwiftShader)
const browser = await chromium.launch({
  executablePath: CHROMIUM,
  args: [...ARGS, "--enable-unsafe-webgpu", "--use-webgpu-adapter=swiftshader"],
  headless: true,
});
let result;
try {
  const page = await browser.newPage();
  const errors = [];
  page.on("pageerror", (e) => errors.push(`page error: ${e}`));
  page.on("requestfailed", (r) => errors.push(`failed: ${r.url()} ${r.failure()?.errorText}`));
  page.on("response", (r) => {
    if (r.status() >= 400) errors.push(`HTTP ${r.status()}: ${r.url()}`);
  });
  await page.goto(`${base}/`);
  await page.waitForFunction(() => document.documentElement.dataset.modules === "1", null, { timeout: 30000 });
  result = await page.evaluate(render, cases).catch((e) => ({ errors: [String(e)] }));
  if (!result.errors?.length) {
    const gpu = await page.evaluate(renderWebGPU, cases).catch((e) => ({ errors: [String(e)] }));
    result.webgpu = gpu.cases || [];
    result.errors = [...(result.errors || []), ...gpu.errors];
  }
  for (const c of result.cases || []) {
    writeFileSync(`${out}/${c.name}.rgba`, Buffer.from(c.pixels, "base64"));
    delete c.pixels;
  }
  for (const c of result.webgpu || []) {
    writeFileSync(`${out}/${c.name}.webgpu.rgba`, Buffer.from(c.pixels, "base64"));
    delete c.pixels;
  }
  result.errors = [...errors, ...(result.errors || [])];
} finally {
  await browser.close();
  server.close();
}
console.log(JSON.stringify(result));

/** Runs in the page: load, upload, draw every case, read back. */
async function render(cases) {
  const { read, KHR_SUPERCOMPRESSION_ZSTD, decompress } = window.relumeModules;
  const errors = [];
  const bytes = new Uint8Array(await (await fetch("/texture.ktx2")).arrayBuffer());
  const library = await (await fetch("/relume.glsl")).text();
  const ktx = read(bytes);
  const planes = JSON.parse(new TextDecoder().decode(ktx.keyValue["relume.planes"]).replace(/\0$/, ""));
  const container = {
    vkFormat: ktx.vkFormat,
    typeSize: ktx.typeSize,
    pixelWidth: ktx.pixelWidth,
    pixelHeight: ktx.pixelHeight,
    pixelDepth: ktx.pixelDepth,
    layerCount: ktx.layerCount,
    faceCount: ktx.faceCount,
    levels: ktx.levels.length,
    supercompressionScheme: ktx.supercompressionScheme,
    zstd: ktx.supercompressionScheme === KHR_SUPERCOMPRESSION_ZSTD,
    orientation: ktx.keyValue.KTXorientation,
    writer: ktx.keyValue.KTXwriter,
    transferFunction: ktx.dataFormatDescriptor[0].transferFunction,
    planes,
  };

  const canvas = document.getElementById("c");
  const gl = canvas.getContext("webgl2", { antialias: false });
  if (!gl) return { container, errors: ["no WebGL2"], cases: [] };

  // every level: inflate, check its size, upload (layers one after the other, as KTX stores them)
  const tex = gl.createTexture();
  gl.bindTexture(gl.TEXTURE_2D_ARRAY, tex);
  gl.texStorage3D(gl.TEXTURE_2D_ARRAY, ktx.levels.length, gl.RGBA8, ktx.pixelWidth, ktx.pixelHeight, ktx.layerCount);
  gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
  container.levelBytes = [];
  // the capture's normals, when the JSON lists them (docs/ENGINE.md §3)
  const normalSlots = ["nx", "ny"].map((n) => planes.planes.find((p) => p.name === n)).filter(Boolean);
  container.normalCodes = [];
  ktx.levels.forEach((level, l) => {
    const w = Math.max(1, ktx.pixelWidth >> l);
    const h = Math.max(1, ktx.pixelHeight >> l);
    const data = decompress(level.levelData);
    container.levelBytes.push([data.length, level.uncompressedByteLength]);
    if (data.length !== w * h * 4 * ktx.layerCount) errors.push(`level ${l}: ${data.length} bytes for ${w}×${h}`);
    if (normalSlots.length === 2) {
      // the content texels' nx, ny codes, interleaved, from the slots the JSON names
      const cw = Math.ceil(planes.content_width / 2 ** l);
      const ch = Math.ceil(planes.content_height / 2 ** l);
      const codes = new Uint8Array(cw * ch * 2);
      for (let y = 0; y < ch; y += 1) {
        for (let x = 0; x < cw; x += 1) {
          normalSlots.forEach((p, i) => {
            codes[(y * cw + x) * 2 + i] = data[(p.layer * w * h + y * w + x) * 4 + "rgba".indexOf(p.channel)];
          });
        }
      }
      container.normalCodes.push(Array.from(codes));
    }
    gl.texSubImage3D(gl.TEXTURE_2D_ARRAY, l, 0, 0, 0, w, h, ktx.layerCount, gl.RGBA, gl.UNSIGNED_BYTE, data);
  });
  gl.texParameteri(gl.TEXTURE_2D_ARRAY, gl.TEXTURE_MIN_FILTER, gl.NEAREST_MIPMAP_NEAREST);
  gl.texParameteri(gl.TEXTURE_2D_ARRAY, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
  gl.texParameteri(gl.TEXTURE_2D_ARRAY, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE);
  gl.texParameteri(gl.TEXTURE_2D_ARRAY, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);

  const vs = `#version 300 es
in vec3 a_pos;
in vec2 a_uv;
uniform mat4 u_viewProj;
uniform vec3 u_tangent, u_bitangent, u_normal;
out vec2 v_uv;
out vec3 v_tangent, v_bitangent, v_normal;
void main() {
  gl_Position = u_viewProj * vec4(a_pos, 1.0);
  v_uv = a_uv;
  v_tangent = u_tangent; v_bitangent = u_bitangent; v_normal = u_normal;
}`;
  // the doc's library, then an engine's main: uniform light, or per fragment in the tangent frame
  const fs = `${library}
in vec2 v_uv;
in vec3 v_tangent, v_bitangent, v_normal;
uniform bool u_perFragment;
uniform vec3 u_light;          // world space
uniform float u_scale[6], u_bias[6];
out vec4 o_colour;
void main() {
  if (u_perFragment) {
    o_colour = vec4(relumeRelightWorld(v_uv, u_light, v_tangent, v_bitangent, v_normal, u_scale, u_bias), 1.0);
  } else {
    o_colour = vec4(relumeRelight(v_uv), 1.0);
  }
}`;
  const shader = (type, src) => {
    const s = gl.createShader(type);
    gl.shaderSource(s, src);
    gl.compileShader(s);
    if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) errors.push(`shader: ${gl.getShaderInfoLog(s)}`);
    return s;
  };
  const prog = gl.createProgram();
  gl.attachShader(prog, shader(gl.VERTEX_SHADER, vs));
  gl.attachShader(prog, shader(gl.FRAGMENT_SHADER, fs));
  gl.linkProgram(prog);
  if (!gl.getProgramParameter(prog, gl.LINK_STATUS)) {
    errors.push(`link: ${gl.getProgramInfoLog(prog)}`);
    return { container, errors, cases: [] };
  }
  gl.useProgram(prog);
  const u = (name) => gl.getUniformLocation(prog, name);
  gl.uniform1i(u("u_relume"), 0);
  gl.uniform2f(u("u_uvScale"), planes.content_width / planes.pixel_width, planes.content_height / planes.pixel_height);
  const coef = ["k0", "k1", "k2", "k3", "k4", "k5"].map((n) => planes.planes.find((p) => p.name === n));
  gl.uniform1fv(u("u_scale"), new Float32Array(coef.map((p) => p.scale)));
  gl.uniform1fv(u("u_bias"), new Float32Array(coef.map((p) => p.bias)));

  const buf = gl.createBuffer();
  const fbo = gl.createFramebuffer();
  const done = [];
  for (const c of cases) {
    const W = planes.content_width;
    const H = planes.content_height;
    // the level's texels cover uv ∈ [0, U1] × [0, V1] (its last texel may overhang the content)
    const U1 = (c.width * 2 ** c.level) / W;
    const V1 = (c.height * 2 ** c.level) / H;
    // p(u, v) = u·T − v·B: T = ∂p/∂u, B = −∂p/∂v (up the image)
    const T = c.tangent, B = c.bitangent, N = c.normal;
    const corners = [[0, 0], [U1, 0], [0, V1], [U1, V1]];
    const verts = [];
    for (const [uu, vv] of corners) verts.push(...[0, 1, 2].map((i) => uu * T[i] - vv * B[i]), uu, vv);
    gl.bindBuffer(gl.ARRAY_BUFFER, buf);
    gl.bufferData(gl.ARRAY_BUFFER, new Float32Array(verts), gl.STATIC_DRAW);
    const aPos = gl.getAttribLocation(prog, "a_pos");
    const aUv = gl.getAttribLocation(prog, "a_uv");
    gl.enableVertexAttribArray(aPos);
    gl.vertexAttribPointer(aPos, 3, gl.FLOAT, false, 20, 0);
    gl.enableVertexAttribArray(aUv);
    gl.vertexAttribPointer(aUv, 2, gl.FLOAT, false, 20, 12);
    // view: world → (p·T̂, p·B̂, p·N̂); ortho: u ∈ [0, U1] → x ∈ [−1, 1], v ∈ [0, V1] → y ∈ [−1, 1]
    // (v = 0, the image's top row, at the framebuffer's row 0, which readPixels returns first)
    const unit = (v) => { const n = Math.hypot(...v); return v.map((x) => x / n); };
    const [t, b, n] = [unit(T), unit(B), unit(N)];
    const lt = Math.hypot(...T), lb = Math.hypot(...B);
    const sx = 2 / (U1 * lt), sy = -2 / (V1 * lb), sz = 1e-3;
    // column-major: row r of the matrix is (s_r · axis_r, offset_r)
    const m = new Float32Array(16);
    for (let i = 0; i < 3; i++) {
      m[i * 4 + 0] = sx * t[i];
      m[i * 4 + 1] = sy * b[i];
      m[i * 4 + 2] = sz * n[i];
    }
    m[12] = -1; m[13] = -1; m[14] = 0; m[15] = 1;
    gl.uniformMatrix4fv(u("u_viewProj"), false, m);
    gl.uniform3fv(u("u_tangent"), T);
    gl.uniform3fv(u("u_bitangent"), B);
    gl.uniform3fv(u("u_normal"), N);
    gl.uniform3fv(u("u_light"), c.light);
    gl.uniform1i(u("u_perFragment"), c.mode === "tangent" ? 1 : 0);
    // §4: the weights of one light, in double precision, rounded to f32 as uniforms
    const l = unit(c.light);
    const basis = [l[0] * l[0], l[1] * l[1], l[0] * l[1], l[0], l[1], 1];
    gl.uniform1fv(u("u_w"), new Float32Array(coef.map((p, j) => p.scale * basis[j])));
    gl.uniform1f(u("u_w0"), -coef.reduce((s, p, j) => s + p.bias * p.scale * basis[j], 0));
    gl.uniform1f(u("u_gain"), c.k / 255);

    const rb = gl.createRenderbuffer();
    gl.bindRenderbuffer(gl.RENDERBUFFER, rb);
    gl.renderbufferStorage(gl.RENDERBUFFER, gl.RGBA8, c.width, c.height);
    gl.bindFramebuffer(gl.FRAMEBUFFER, fbo);
    gl.framebufferRenderbuffer(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.RENDERBUFFER, rb);
    gl.viewport(0, 0, c.width, c.height);
    gl.clearColor(1, 0, 1, 1);
    gl.clear(gl.COLOR_BUFFER_BIT);
    gl.drawArrays(gl.TRIANGLE_STRIP, 0, 4);
    const px = new Uint8Array(c.width * c.height * 4);
    gl.readPixels(0, 0, c.width, c.height, gl.RGBA, gl.UNSIGNED_BYTE, px);
    const err = gl.getError();
    if (err !== gl.NO_ERROR) errors.push(`${c.name}: GL error ${err}`);
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    gl.deleteRenderbuffer(rb);
    let s = "";
    for (let i = 0; i < px.length; i += 0x8000) s += String.fromCharCode.apply(null, px.subarray(i, i + 0x8000));
    done.push({ name: c.name, width: c.width, height: c.height, pixels: btoa(s) });
  }
  return { container, errors, cases: done };
}

/** Runs in the page: the cases through WebGPU with the doc's WGSL. */
async function renderWebGPU(cases) {
  const { read, decompress } = window.relumeModules;
  const errors = [];
  if (!navigator.gpu) return { errors: ["no navigator.gpu"], cases: [] };
  const adapter = await navigator.gpu.requestAdapter();
  if (!adapter) return { errors: ["no WebGPU adapter"], cases: [] };
  const device = await adapter.requestDevice();
  device.addEventListener("uncapturederror", (e) => errors.push(`WebGPU: ${e.error.message}`));
  const ktx = read(new Uint8Array(await (await fetch("/texture.ktx2")).arrayBuffer()));
  const planes = JSON.parse(new TextDecoder().decode(ktx.keyValue["relume.planes"]).replace(/\0$/, ""));
  const library = await (await fetch("/relume.wgsl")).text();

  const tex = device.createTexture({
    size: [ktx.pixelWidth, ktx.pixelHeight, ktx.layerCount],
    format: "rgba8unorm",
    mipLevelCount: ktx.levels.length,
    usage: GPUTextureUsage.TEXTURE_BINDING | GPUTextureUsage.COPY_DST,
  });
  ktx.levels.forEach((level, l) => {
    const w = Math.max(1, ktx.pixelWidth >> l);
    const h = Math.max(1, ktx.pixelHeight >> l);
    device.queue.writeTexture({ texture: tex, mipLevel: l }, decompress(level.levelData), { bytesPerRow: w * 4, rowsPerImage: h }, [w, h, ktx.layerCount]);
  });
  const sampler = device.createSampler({ magFilter: "nearest", minFilter: "nearest", mipmapFilter: "nearest" });

  // the doc's WGSL, then an engine's entry points: a quad in clip space carrying uv
  const module = device.createShaderModule({
    code: `${library}
struct RelumeVertex {
  @builtin(position) position: vec4<f32>,
  @location(0) uv: vec2<f32>,
};
@vertex
fn relume_vs(@location(0) clip: vec2<f32>, @location(1) uv: vec2<f32>) -> RelumeVertex {
  return RelumeVertex(vec4<f32>(clip, 0.0, 1.0), uv);
}
@fragment
fn relume_fs(v: RelumeVertex) -> @location(0) vec4<f32> {
  return vec4<f32>(relume_relight(v.uv), 1.0);
}
struct RelumeWorld {
  light: vec3<f32>, t: vec3<f32>, b: vec3<f32>, n: vec3<f32>,
  scale0123: vec4<f32>, bias0123: vec4<f32>, scale45: vec2<f32>, bias45: vec2<f32>,
};
@group(0) @binding(3) var<uniform> world: RelumeWorld;
@fragment
fn relume_fs_world(v: RelumeVertex) -> @location(0) vec4<f32> {
  return vec4<f32>(relume_relight_world(v.uv, world.light, world.t, world.b, world.n,
                                        world.scale0123, world.scale45, world.bias0123, world.bias45), 1.0);
}`,
  });
  for (const m of (await module.getCompilationInfo()).messages) {
    if (m.type === "error") errors.push(`WGSL ${m.lineNum}:${m.linePos}: ${m.message}`);
  }
  if (errors.length) return { errors, cases: [] };
  const pipelineOf = (entryPoint) => device.createRenderPipeline({
    layout: "auto",
    vertex: {
      module,
      entryPoint: "relume_vs",
      buffers: [{ arrayStride: 16, attributes: [
        { shaderLocation: 0, offset: 0, format: "float32x2" },
        { shaderLocation: 1, offset: 8, format: "float32x2" },
      ] }],
    },
    fragment: { module, entryPoint, targets: [{ format: "rgba8unorm" }] },
    primitive: { topology: "triangle-strip" },
  });
  const pipelines = { weights: pipelineOf("relume_fs"), tangent: pipelineOf("relume_fs_world") };
  const coef = ["k0", "k1", "k2", "k3", "k4", "k5"].map((n) => planes.planes.find((p) => p.name === n));
  const done = [];
  for (const c of cases) {
    const U1 = (c.width * 2 ** c.level) / planes.content_width;
    const V1 = (c.height * 2 ** c.level) / planes.content_height;
    // WebGPU's framebuffer row 0 is at clip y = +1: the image's top row (v = 0) there
    const verts = new Float32Array([-1, 1, 0, 0, 1, 1, U1, 0, -1, -1, 0, V1, 1, -1, U1, V1]);
    const vbuf = device.createBuffer({ size: verts.byteLength, usage: GPUBufferUsage.VERTEX | GPUBufferUsage.COPY_DST });
    device.queue.writeBuffer(vbuf, 0, verts);
    // RelumeLight: w0123 @0, w45 @16, w0 @24, gain @28, uv_scale @32; 48 bytes
    const n = Math.hypot(...c.light);
    const l = c.light.map((x) => x / n);
    const basis = [l[0] * l[0], l[1] * l[1], l[0] * l[1], l[0], l[1], 1];
    const u = new Float32Array(12);
    coef.forEach((p, j) => { u[j] = p.scale * basis[j]; });
    u[6] = -coef.reduce((s, p, j) => s + p.bias * p.scale * basis[j], 0);
    u[7] = c.k / 255;
    u[8] = planes.content_width / planes.pixel_width;
    u[9] = planes.content_height / planes.pixel_height;
    const ubuf = device.createBuffer({ size: 48, usage: GPUBufferUsage.UNIFORM | GPUBufferUsage.COPY_DST });
    device.queue.writeBuffer(ubuf, 0, u);
    const pipeline = pipelines[c.mode];
    const entries = [
      { binding: 0, resource: { buffer: ubuf } },
      { binding: 1, resource: tex.createView({ dimension: "2d-array" }) },
      { binding: 2, resource: sampler },
    ];
    if (c.mode === "tangent") {
      // RelumeWorld: light @0, t @16, b @32, n @48, scale0123 @64, bias0123 @80, scale45 @96, bias45 @104
      const wd = new Float32Array(28);
      wd.set(c.light, 0);
      wd.set(c.tangent, 4);
      wd.set(c.bitangent, 8);
      wd.set(c.normal, 12);
      wd.set(coef.slice(0, 4).map((p) => p.scale), 16);
      wd.set(coef.slice(0, 4).map((p) => p.bias), 20);
      wd.set(coef.slice(4).map((p) => p.scale), 24);
      wd.set(coef.slice(4).map((p) => p.bias), 26);
      const wbuf = device.createBuffer({ size: wd.byteLength, usage: GPUBufferUsage.UNIFORM | GPUBufferUsage.COPY_DST });
      device.queue.writeBuffer(wbuf, 0, wd);
      entries.push({ binding: 3, resource: { buffer: wbuf } });
    }
    const bind = device.createBindGroup({ layout: pipeline.getBindGroupLayout(0), entries });
    const target = device.createTexture({
      size: [c.width, c.height],
      format: "rgba8unorm",
      usage: GPUTextureUsage.RENDER_ATTACHMENT | GPUTextureUsage.COPY_SRC,
    });
    const stride = Math.ceil((c.width * 4) / 256) * 256;
    const readback = device.createBuffer({ size: stride * c.height, usage: GPUBufferUsage.COPY_DST | GPUBufferUsage.MAP_READ });
    const enc = device.createCommandEncoder();
    const pass = enc.beginRenderPass({
      colorAttachments: [{ view: target.createView(), loadOp: "clear", storeOp: "store", clearValue: [1, 0, 1, 1] }],
    });
    pass.setPipeline(pipeline);
    pass.setBindGroup(0, bind);
    pass.setVertexBuffer(0, vbuf);
    pass.draw(4);
    pass.end();
    enc.copyTextureToBuffer({ texture: target }, { buffer: readback, bytesPerRow: stride }, [c.width, c.height]);
    device.queue.submit([enc.finish()]);
    await readback.mapAsync(GPUMapMode.READ);
    const rows = new Uint8Array(readback.getMappedRange());
    const px = new Uint8Array(c.width * c.height * 4);
    for (let y = 0; y < c.height; y++) px.set(rows.subarray(y * stride, y * stride + c.width * 4), y * c.width * 4);
    readback.unmap();
    let s = "";
    for (let i = 0; i < px.length; i += 0x8000) s += String.fromCharCode.apply(null, px.subarray(i, i + 0x8000));
    done.push({ name: c.name, width: c.width, height: c.height, pixels: btoa(s) });
  }
  return { errors, cases: done, adapter: adapter.info?.description || "" };
}
