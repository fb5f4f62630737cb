//! An independent reader of relume textures, written from docs/FORMAT.md
//! alone (and the PMTiles v3 spec): its own PMTiles header and directory
//! parsing, tile ids, payload decoding, filters, dequantisation and the
//! relighting arithmetic of FORMAT.md §7. It uses no relume code: textures are
//! made and relit by the `relume` binary (`synth`, `fit`, `relight`), and the
//! reader's output codes are compared with the PNGs `relume relight` writes.
//!
//! What it asserts is what FORMAT.md promises: every tile is present and
//! decodes (borders equal to the neighbouring texels), the exact arithmetic of
//! §7 reproduces `relume relight` bit for bit for `encoded` textures, and any
//! other reasonable reader (here: the textbook formula in f64) stays within
//! ±1 code. It prints how many codes differ. Textures fitted with the
//! capture's normals (the default) hold the `normal` plane group too: the
//! reader decodes it (§1, §5) to the normal map `relume export --format
//! normals` writes.

// The loops index j = 0 … 5 as the formulas of FORMAT.md §7 do.
#![allow(clippy::needless_range_loop)]

use std::collections::BTreeMap;
use std::io::Read;
use std::path::Path;
use std::process::Command;

use serde_json::Value;

fn relume(args: &[&str], cwd: &Path) {
    let out = Command::new(env!("CARGO_BIN_EXE_relume"))
        .args(args)
        .current_dir(cwd)
        .output()
        .expect("run relume");
    assert!(
        out.status.success(),
        "relume {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

// ---------------------------------------------------------------- PMTiles ---

fn u64_at(b: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(b[at..at + 8].try_into().unwrap())
}

fn gunzip(bytes: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    flate2::read::GzDecoder::new(bytes).read_to_end(&mut out).unwrap();
    out
}

fn varint(buf: &mut &[u8]) -> u64 {
    let mut v = 0u64;
    let mut shift = 0;
    loop {
        let b = buf[0];
        *buf = &buf[1..];
        v |= ((b & 0x7f) as u64) << shift;
        if b & 0x80 == 0 {
            return v;
        }
        shift += 7;
    }
}

/// (tile_id, run_length, offset, length) of one PMTiles directory.
fn parse_directory(bytes: &[u8]) -> Vec<(u64, u64, u64, u64)> {
    let mut buf = bytes;
    let n = varint(&mut buf) as usize;
    let mut ids = Vec::with_capacity(n);
    let mut id = 0;
    for _ in 0..n {
        id += varint(&mut buf);
        ids.push(id);
    }
    let runs: Vec<u64> = (0..n).map(|_| varint(&mut buf)).collect();
    let lens: Vec<u64> = (0..n).map(|_| varint(&mut buf)).collect();
    let mut offsets: Vec<u64> = Vec::with_capacity(n);
    for i in 0..n {
        let raw = varint(&mut buf);
        offsets.push(if raw == 0 && i > 0 {
            offsets[i - 1] + lens[i - 1]
        } else {
            raw - 1
        });
    }
    assert!(buf.is_empty(), "bytes after the directory");
    (0..n).map(|i| (ids[i], runs[i], offsets[i], lens[i])).collect()
}

/// FORMAT.md §2, "Tile ids", as written there.
fn tile_id(z: u32, x: u64, y: u64) -> u64 {
    let base = (4u64.pow(z) - 1) / 3;
    let n = 1u64 << z;
    let (mut x, mut y) = (x, y);
    let mut d = 0;
    let mut s = n / 2;
    while s >= 1 {
        let rx = u64::from(x & s != 0);
        let ry = u64::from(y & s != 0);
        d += s * s * ((3 * rx) ^ ry);
        if ry == 0 {
            if rx == 1 {
                x = n - 1 - x;
                y = n - 1 - y;
            }
            std::mem::swap(&mut x, &mut y);
        }
        s /= 2;
    }
    base + d
}

struct Archive {
    bytes: Vec<u8>,
    manifest: Value,
    /// tile_id → (absolute offset, length), every run expanded.
    tiles: BTreeMap<u64, (usize, usize)>,
    leaf_directories: usize,
}

fn open(path: &Path) -> Archive {
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(&bytes[..7], b"PMTiles");
    assert_eq!(bytes[7], 3, "PMTiles version");
    let section = |at: usize| {
        let (o, l) = (u64_at(&bytes, at) as usize, u64_at(&bytes, at + 8) as usize);
        o..o + l
    };
    let (root, meta, leaves, data) = (section(8), section(24), section(40), section(56));
    assert_eq!(bytes[96], 1, "clustered");
    assert_eq!(bytes[97], 2, "internal compression gzip");
    assert_eq!(bytes[98], 1, "tile compression none");
    assert_eq!(bytes[99], 0, "tile type unknown");
    let manifest: Value = serde_json::from_slice(&gunzip(&bytes[meta])).unwrap();
    let mut tiles = BTreeMap::new();
    let mut stack = vec![gunzip(&bytes[root])];
    let mut leaf_directories = 0;
    while let Some(dir) = stack.pop() {
        for (id, run, offset, len) in parse_directory(&dir) {
            if run == 0 {
                let at = leaves.start + offset as usize;
                stack.push(gunzip(&bytes[at..at + len as usize]));
                leaf_directories += 1;
            } else {
                for i in 0..run {
                    let at = data.start + offset as usize;
                    assert!(tiles.insert(id + i, (at, len as usize)).is_none());
                }
            }
        }
    }
    // the header's zoom range: the 1 × 1 level is zoom 0, level 0 the largest
    let levels = manifest["levels"].as_array().unwrap().len();
    assert_eq!((bytes[100], bytes[101] as usize), (0, levels - 1));
    Archive {
        bytes,
        manifest,
        tiles,
        leaf_directories,
    }
}

// ---------------------------------------------------------- tile payload ---

fn fnv1a(parts: &[&[u8]]) -> u32 {
    let mut h = 0x811C_9DC5u32;
    for part in parts {
        for &b in *part {
            h = (h ^ b as u32).wrapping_mul(0x0100_0193);
        }
    }
    h
}

fn u16_at(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

struct Payload {
    core: (usize, usize),
    /// left, top, right, bottom
    border: [usize; 4],
    /// group id → its planes, each stored-rectangle codes, row-major
    groups: BTreeMap<u8, Vec<Vec<u32>>>,
}

impl Payload {
    fn stored_width(&self) -> usize {
        self.border[0] + self.core.0 + self.border[2]
    }
}

/// FORMAT.md §5.
fn decode_payload(p: &[u8], bits: u32) -> Payload {
    assert_eq!(&p[..4], b"RLTL");
    assert_eq!(p[4], 1, "payload version");
    assert_eq!(p[5] as u32, bits);
    let n = p[6] as usize;
    assert!((1..=4).contains(&n) && p[7] == 0);
    let core = (u16_at(p, 8) as usize, u16_at(p, 10) as usize);
    let border = [p[12], p[13], p[14], p[15]].map(|b| b as usize);
    let entries = &p[20..20 + 12 * n];
    let check = u32::from_le_bytes(p[16..20].try_into().unwrap());
    assert_eq!(check, fnv1a(&[&p[..16], entries]), "header check");
    let (sw, sh) = (border[0] + core.0 + border[2], border[1] + core.1 + border[3]);
    let m = 1u32 << bits;
    let mut next = 20 + 12 * n;
    let mut groups = BTreeMap::new();
    for e in entries.chunks_exact(12) {
        let (group, filter) = (e[0], e[1]);
        let planes = [3, 6, 1, 3][group as usize];
        let offset = u32::from_le_bytes(e[4..8].try_into().unwrap()) as usize;
        let length = u32::from_le_bytes(e[8..12].try_into().unwrap()) as usize;
        assert_eq!(offset, next, "blocks are contiguous");
        next = offset + length;
        let want = planes * sw * sh * bits as usize / 8;
        let raw = zstd::bulk::decompress(&p[offset..offset + length], want).unwrap();
        assert_eq!(raw.len(), want);
        let d: Vec<u32> = if bits == 8 {
            raw.iter().map(|&b| b as u32).collect()
        } else {
            raw.chunks_exact(2).map(|c| u16_at(c, 0) as u32).collect()
        };
        let mut out = Vec::new();
        for plane in d.chunks_exact(sw * sh) {
            let mut q = vec![0u32; sw * sh];
            for y in 0..sh {
                for x in 0..sw {
                    let a = if x > 0 { q[y * sw + x - 1] } else { 0 };
                    let b = if y > 0 { q[(y - 1) * sw + x] } else { 0 };
                    let c = if x > 0 && y > 0 {
                        q[(y - 1) * sw + x - 1]
                    } else {
                        0
                    };
                    let pred = match filter {
                        0 => 0,
                        _ if y == 0 => a,
                        _ if x == 0 => b,
                        1 => a,
                        2 => b,
                        3 => (a + b) / 2,
                        4 => {
                            if c >= a.max(b) {
                                a.min(b)
                            } else if c <= a.min(b) {
                                a.max(b)
                            } else {
                                a + b - c
                            }
                        }
                        5 => (a + b + m - c) % m,
                        f => panic!("filter id {f}"),
                    };
                    q[y * sw + x] = (plane[y * sw + x] + pred) % m;
                }
            }
            out.push(q);
        }
        groups.insert(group, out);
    }
    assert_eq!(next, p.len(), "the last block ends the payload");
    Payload { core, border, groups }
}

/// One level's codes: colour (3) and coefficients (6) per texel, interleaved,
/// and the normal group's (nx, ny, conf) when the tiles hold it.
struct Level {
    width: usize,
    height: usize,
    color: Vec<u32>,
    coef: Vec<u32>,
    normal: Option<Vec<u32>>,
}

/// Reads every tile of level `l`, and checks each border against the texels
/// it copies (FORMAT.md §4).
fn read_level(a: &Archive, l: usize) -> Level {
    let m = &a.manifest;
    let info = &m["levels"][l];
    let get = |v: &Value| v.as_u64().unwrap() as usize;
    let (w, h, tx_n, ty_n) = (
        get(&info["width"]),
        get(&info["height"]),
        get(&info["tiles_x"]),
        get(&info["tiles_y"]),
    );
    let levels = m["levels"].as_array().unwrap().len();
    let z = (levels - 1 - l) as u32;
    assert_eq!(info["zoom"].as_u64().unwrap() as u32, z);
    let (t, b, bits) = (get(&m["tile_size"]), get(&m["border"]), get(&m["bits"]) as u32);
    let mut level = Level {
        width: w,
        height: h,
        color: vec![0; w * h * 3],
        coef: vec![0; w * h * 6],
        normal: None,
    };
    let mut payloads = Vec::new();
    for ty in 0..ty_n {
        for tx in 0..tx_n {
            let id = tile_id(z, tx as u64, ty as u64);
            let &(at, len) = a
                .tiles
                .get(&id)
                .unwrap_or_else(|| panic!("no tile {l}/{tx}/{ty}"));
            let p = decode_payload(&a.bytes[at..at + len], bits);
            let (x0, y0) = (tx * t, ty * t);
            let core = (t.min(w - x0), t.min(h - y0));
            let border = [
                b.min(x0),
                b.min(y0),
                b.min(w - x0 - core.0),
                b.min(h - y0 - core.1),
            ];
            assert_eq!((p.core, p.border), (core, border), "tile {l}/{tx}/{ty}");
            let sw = p.stored_width();
            for y in y0..y0 + core.1 {
                for x in x0..x0 + core.0 {
                    let s = (y - (y0 - border[1])) * sw + (x - (x0 - border[0]));
                    for c in 0..3 {
                        level.color[(y * w + x) * 3 + c] = p.groups[&0][c][s];
                    }
                    for j in 0..6 {
                        level.coef[(y * w + x) * 6 + j] = p.groups[&1][j][s];
                    }
                    if let Some(normal) = p.groups.get(&3) {
                        let out = level.normal.get_or_insert_with(|| vec![0; w * h * 3]);
                        for c in 0..3 {
                            out[(y * w + x) * 3 + c] = normal[c][s];
                        }
                    }
                }
            }
            payloads.push(((x0 - border[0], y0 - border[1]), p));
        }
    }
    // borders are copies of the neighbouring tiles' texels
    for ((sx, sy), p) in &payloads {
        let sw = p.stored_width();
        let sh = p.border[1] + p.core.1 + p.border[3];
        for y in 0..sh {
            for x in 0..sw {
                let t = (sy + y) * w + sx + x;
                for c in 0..3 {
                    assert_eq!(p.groups[&0][c][y * sw + x], level.color[t * 3 + c]);
                }
                for j in 0..6 {
                    assert_eq!(p.groups[&1][j][y * sw + x], level.coef[t * 6 + j]);
                }
                if let (Some(normal), Some(n)) = (p.groups.get(&3), &level.normal) {
                    for c in 0..3 {
                        assert_eq!(normal[c][y * sw + x], n[t * 3 + c]);
                    }
                }
            }
        }
    }
    level
}

/// FORMAT.md §1, the normal planes: (x, y) = (q − bias)·scale, z =
/// sqrt(max(0, 1 − x² − y²)), normalised; then the 8-bit RGB of
/// CONVENTIONS.md "Normals" (rgb = round((n + 1)/2 · 255)).
fn normals_rgb8(m: &Value, level: &Level) -> Vec<u32> {
    let plane = |name: &str| {
        let p = m["planes"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["name"] == name)
            .unwrap_or_else(|| panic!("no plane {name}"));
        assert_eq!(p["group"], "normal");
        (
            p["scale"].as_f64().unwrap() as f32,
            p["bias"].as_f64().unwrap() as f32,
        )
    };
    let (sx, bx) = plane("nx");
    let (sy, by) = plane("ny");
    let codes = level.normal.as_ref().expect("the tiles hold the normal group");
    let mut out = Vec::with_capacity(codes.len());
    for t in codes.chunks_exact(3) {
        let (x, y) = ((t[0] as f32 - bx) * sx, (t[1] as f32 - by) * sy);
        let z = (1.0 - x * x - y * y).max(0.0).sqrt();
        let len = (x * x + y * y + z * z).sqrt();
        for c in [x / len, y / len, z / len] {
            out.push(((c.clamp(-1.0, 1.0) + 1.0) * 0.5 * 255.0).round() as u32);
        }
    }
    out
}

// -------------------------------------------------------------- relight ---

/// FORMAT.md §7.1.
fn normalise(x: f64, y: f64, z: f64) -> (f64, f64) {
    let m = x.abs().max(y.abs()).max(z.abs());
    let (x, y, z) = (x / m, y / m, z / m);
    let len = (x * x + y * y + z * z).sqrt();
    (x / len, y / len)
}

struct Quant {
    bits: u32,
    scale: [f32; 6],
    bias: [f32; 6],
    linear: bool,
}

fn quant_of(m: &Value) -> Quant {
    let mut q = Quant {
        bits: m["bits"].as_u64().unwrap() as u32,
        scale: [0.0; 6],
        bias: [0.0; 6],
        linear: m["value_space"] == "linear",
    };
    for p in m["planes"].as_array().unwrap() {
        let name = p["name"].as_str().unwrap();
        if let Some(j) = name.strip_prefix('k') {
            let j: usize = j.parse().unwrap();
            q.scale[j] = p["scale"].as_f64().unwrap() as f32;
            q.bias[j] = p["bias"].as_f64().unwrap() as f32;
        }
    }
    q
}

/// FORMAT.md §7.3 from a relit f32 value.
fn code_f32(c: f32, linear: bool, top: f32) -> u32 {
    let v = c.min(1.0);
    let e = if !linear {
        v
    } else if v <= 0.003_130_8 {
        (12.92 * v).clamp(0.0, 1.0)
    } else {
        (1.055 * v.powf(1.0 / 2.4) - 0.055).clamp(0.0, 1.0)
    };
    let x = e * top;
    let t = x.floor();
    t as u32 + u32::from(x - t >= 0.5)
}

/// FORMAT.md §7.2 and §7.3, operation for operation: RGB codes of a level.
fn relight_exact(level: &Level, q: &Quant, (lu, lv): (f64, f64), k: f32, top: f32) -> Vec<u32> {
    let b = [lu * lu, lv * lv, lu * lv, lu, lv, 1.0];
    let w: [f32; 6] = std::array::from_fn(|j| (q.scale[j] as f64 * b[j]) as f32);
    let mut w0 = 0f64;
    for j in 0..6 {
        w0 -= q.bias[j] as f64 * q.scale[j] as f64 * b[j];
    }
    let w0 = w0 as f32;
    let k = if k.is_finite() && k >= 0.0 { k } else { 0.0 };
    let gain = k / ((1u32 << q.bits) - 1) as f32;
    let mut out = Vec::with_capacity(level.color.len());
    for t in 0..level.width * level.height {
        let qc = &level.coef[t * 6..t * 6 + 6];
        let mut f = w0;
        for j in 0..6 {
            f += qc[j] as f32 * w[j];
        }
        let g = gain * f;
        for c in 0..3 {
            let v = level.color[t * 3 + c] as f32 * g;
            let v = if v > 0.0 { v.min(f32::MAX) } else { 0.0 };
            out.push(code_f32(v, q.linear, top));
        }
    }
    out
}

/// The textbook reader: dequantise, then C = k · base · f, all in f64.
fn relight_textbook(level: &Level, q: &Quant, (lu, lv): (f64, f64), k: f64, top: f64) -> Vec<u32> {
    let b = [lu * lu, lv * lv, lu * lv, lu, lv, 1.0];
    let max_code = ((1u32 << q.bits) - 1) as f64;
    let mut out = Vec::with_capacity(level.color.len());
    for t in 0..level.width * level.height {
        let f: f64 = (0..6)
            .map(|j| (level.coef[t * 6 + j] as f64 - q.bias[j] as f64) * q.scale[j] as f64 * b[j])
            .sum();
        for c in 0..3 {
            let base = level.color[t * 3 + c] as f64 / max_code;
            let v = (k * base * f).clamp(0.0, 1.0);
            let e = if !q.linear {
                v
            } else if v <= 0.0031308 {
                12.92 * v
            } else {
                1.055 * v.powf(1.0 / 2.4) - 0.055
            };
            out.push((e.clamp(0.0, 1.0) * top).round() as u32);
        }
    }
    out
}

/// The samples of a PNG `relume relight` wrote.
fn png_codes(path: &Path, sixteen: bool) -> (u32, u32, Vec<u32>) {
    let img = image::open(path).unwrap();
    if sixteen {
        let i = img.to_rgb16();
        (
            i.width(),
            i.height(),
            i.into_raw().into_iter().map(u32::from).collect(),
        )
    } else {
        let i = img.to_rgb8();
        (
            i.width(),
            i.height(),
            i.into_raw().into_iter().map(u32::from).collect(),
        )
    }
}

/// (largest difference, number of differing codes)
fn compare(a: &[u32], b: &[u32]) -> (u32, usize) {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).fold((0, 0), |(worst, n), (&x, &y)| {
        let d = x.abs_diff(y);
        (worst.max(d), n + usize::from(d > 0))
    })
}

/// Lights as typed to `relume relight`, and the vector FORMAT.md §7.1 makes of them.
fn lights() -> Vec<(&'static str, (f64, f64))> {
    let az_el = |az: f64, el: f64| {
        let (az, el) = (az.to_radians(), el.to_radians());
        normalise(el.cos() * az.cos(), el.cos() * az.sin(), el.sin())
    };
    vec![
        ("0,0,1", normalise(0.0, 0.0, 1.0)),
        ("0.5,-0.3,0.8", normalise(0.5, -0.3, 0.8)),
        ("-3,0.4,0.2", normalise(-3.0, 0.4, 0.2)),
        ("0.2,0.9,-0.4", normalise(0.2, 0.9, -0.4)),
        ("135:25", az_el(135.0, 25.0)),
    ]
}

struct Case {
    synth: &'static [&'static str],
    fit: &'static [&'static str],
    png16: bool,
    k: &'static str,
    /// How many of [`lights`] level 0 is relit under (the other levels: one).
    level0_lights: usize,
    /// Whether the directory must have leaves (more than 16 384 entries).
    leaves: bool,
}

fn check_case(case: &Case, name: &str) {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let mut synth = vec!["synth", "--held", "0", "-o", "c.zip"];
    synth.extend_from_slice(case.synth);
    relume(&synth, dir);
    // this reader implements version 1 (one quantisation per plane, §5.1);
    // the default error budget writes version 2
    let mut fit = vec!["fit", "c.zip", "-o", "t.relume", "--lossless"];
    fit.extend_from_slice(case.fit);
    relume(&fit, dir);

    let a = open(&dir.join("t.relume"));
    let levels = a.manifest["levels"].as_array().unwrap().len();
    let grid: u64 = (0..levels)
        .map(|l| {
            let i = &a.manifest["levels"][l];
            i["tiles_x"].as_u64().unwrap() * i["tiles_y"].as_u64().unwrap()
        })
        .sum();
    assert_eq!(a.tiles.len() as u64, grid, "every tile of every level is present");
    let q = quant_of(&a.manifest);
    let top = if case.png16 { 65535.0 } else { 255.0 };
    let k: f32 = case.k.parse().unwrap();
    let (mut codes, mut exact_diff, mut textbook_diff, mut worst) = (0usize, 0usize, 0usize, 0u32);
    let stores_normals = a.manifest["planes"]
        .as_array()
        .unwrap()
        .iter()
        .any(|p| p["group"] == "normal");
    for l in 0..levels {
        let level = read_level(&a, l);
        assert_eq!(
            level.normal.is_some(),
            stores_normals,
            "{name} level {l}: normal group"
        );
        if stores_normals && (l == 0 || l + 1 == levels) {
            // the stored normals as FORMAT.md decodes them = relume's export
            let level_arg = l.to_string();
            relume(
                &[
                    "export", "t.relume", "--format", "normals", "--level", &level_arg, "-o", "n.png",
                ],
                dir,
            );
            let (w, h, png) = png_codes(&dir.join("n.png"), false);
            assert_eq!((w as usize, h as usize), (level.width, level.height));
            let (worst, differ) = compare(&normals_rgb8(&a.manifest, &level), &png);
            assert!(worst <= 1, "{name} level {l}: normals differ by {worst} codes");
            println!(
                "{name} level {l}: stored normals, {differ} of {} codes differ by 1",
                png.len()
            );
        }
        // every level under one light, level 0 under all of them
        let all = lights();
        let chosen = if l == 0 {
            &all[..case.level0_lights]
        } else {
            &all[1..2]
        };
        for (typed, light) in chosen {
            let out = format!("l{l}.png");
            let level_arg = l.to_string();
            let mut args = vec![
                "relight", "t.relume", "--light", typed, "--k", case.k, "--level", &level_arg, "-o", &out,
            ];
            if case.png16 {
                args.push("--png16");
            }
            relume(&args, dir);
            let (w, h, cli) = png_codes(&dir.join(&out), case.png16);
            assert_eq!((w as usize, h as usize), (level.width, level.height));
            let exact = relight_exact(&level, &q, *light, k, top);
            let textbook = relight_textbook(&level, &q, *light, k as f64, top as f64);
            let (e_max, e_n) = compare(&exact, &cli);
            let (t_max, t_n) = compare(&textbook, &cli);
            assert!(
                e_max <= 1 && t_max <= 1,
                "{name} level {l} light {typed}: {e_max}, {t_max}"
            );
            if !q.linear {
                assert_eq!(
                    e_n, 0,
                    "{name} level {l} light {typed}: §7 is bit-exact for encoded textures"
                );
            }
            codes += cli.len();
            exact_diff += e_n;
            textbook_diff += t_n;
            worst = worst.max(e_max).max(t_max);
        }
    }
    println!(
        "{name}: {levels} levels, {} tiles ({} leaf directories), {codes} codes: \
         §7 exact reader differs in {exact_diff}, f64 textbook reader in {textbook_diff} (max {worst})",
        a.tiles.len(),
        a.leaf_directories
    );
    assert_eq!(a.leaf_directories > 0, case.leaves, "{name}: leaf directories");
    // the textbook reader is not bit-exact, but within the ±1 the page
    // promises, and only at near-ties: f32 carries ~7 digits, so 16-bit
    // codes (1.5e-5 apart) meet them far more often than 8-bit ones
    let per = if case.png16 { 100 } else { 10_000 };
    assert!(textbook_diff * per <= codes, "{name}: {textbook_diff} of {codes}");
}

#[test]
fn tile_ids_match_the_documented_check_values() {
    assert_eq!(tile_id(0, 0, 0), 0);
    assert_eq!(tile_id(1, 1, 0), 4);
    assert_eq!(tile_id(2, 1, 3), 11);
    assert_eq!(tile_id(3, 3, 0), 26);
    assert_eq!(tile_id(20, 0, 0), 366_503_875_925);
}

#[test]
fn encoded_8bit_texture_reads_and_relights_as_relume_does() {
    check_case(
        &Case {
            synth: &["--scene", "bumps", "--size", "80"],
            fit: &["--tile", "32", "--border", "2"],
            png16: false,
            k: "1",
            level0_lights: 5,
            leaves: false,
        },
        "bumps 80² 8-bit encoded",
    );
}

#[test]
fn linear_16bit_ambient_texture_reads_and_relights_as_relume_does() {
    check_case(
        &Case {
            synth: &[
                "--scene",
                "slippery",
                "--size",
                "70",
                "--ambient",
                "--format",
                "png16",
            ],
            fit: &["--bits", "16", "--linear", "--color", "ambient", "--tile", "16"],
            png16: true,
            k: "1.7",
            level0_lights: 5,
            leaves: false,
        },
        "slippery 70² 16-bit linear ambient",
    );
}

#[test]
fn texture_with_leaf_directories_reads_and_relights_as_relume_does() {
    // 2048² in 16-texel tiles: 21 849 tiles, so the writer puts the entries in
    // leaf directories (PMTiles writers do from 16 384 entries on)
    check_case(
        &Case {
            synth: &["--scene", "lambert", "--size", "2048", "--lights", "7"],
            fit: &["--tile", "16", "--border", "1"],
            png16: false,
            k: "0.8",
            level0_lights: 1,
            leaves: true,
        },
        "lambert 2048² tile 16",
    );
}
