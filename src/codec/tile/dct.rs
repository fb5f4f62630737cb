//! Codec 1 of a version-2 group block (docs/FORMAT.md §5.4): a lossy
//! transform codec for the planes of a group. Each coded plane, in code units,
//! is cut into 8 × 8 blocks (the last blocks padded by repeating the edge),
//! transformed by the orthonormal 8 × 8 DCT-II, and every coefficient divided
//! by the plane's step and rounded; the integers are stored frequency by
//! frequency (all blocks' DC, predicted from the previous block, then every
//! block's first AC coefficient, …) as zigzag varints in one zstd frame, so the
//! long runs of zeros of the high frequencies cost almost nothing.
//!
//! Why our own coder and not JPEG planes: measured on relume's synthetic bumps
//! and slippery maps (1024², 40 lights) at the same added error in the
//! relighting metric, this coder needed 10–30 % fewer bytes than libjpeg-turbo
//! grayscale planes whose quality was searched per plane, its error is exact
//! in that metric (the transform is orthonormal, so a step bounds the error
//! by Parseval before the final rounding to codes, and the encoder measures
//! the decoded result), and its decoder is a few vectorised loops.
//!
//! The decoder's arithmetic is fixed (f32, sums in index order, the basis from
//! the literal constants of [`COS`]) so every reader following docs/FORMAT.md
//! reconstructs the same codes.

use super::TileError;
use crate::model::Bits;

/// The codec id of a group entry whose block this module codes.
pub const CODEC_ID: u8 = 1;

/// cos(kπ/16) for k = 0 … 8, the literals the basis is built from.
pub const COS: [f64; 9] = [
    1.0,
    0.980_785_280_403_230_4,
    0.923_879_532_511_286_7,
    0.831_469_612_302_545_2,
    std::f64::consts::FRAC_1_SQRT_2,
    0.555_570_233_019_602_2,
    0.382_683_432_365_089_8,
    0.195_090_322_016_128_3,
    0.0,
];

/// The smallest step a plane may have: every quantised coefficient of a
/// 16-bit plane then fits the 21 bits a 3-byte varint carries.
pub const MIN_STEP: f32 = 0.5;
/// The largest |quantised coefficient|: 2²⁰ − 1.
const MAX_LEVEL: i32 = (1 << 20) - 1;

/// The orthonormal DCT-II basis: `basis()[u][x]` = c(u) · cos((2x + 1)uπ/16),
/// c(0) = √(1/8), c(u > 0) = √(2/8) = 1/2, as f32.
pub fn basis() -> [[f32; 8]; 8] {
    let mut m = [[0f32; 8]; 8];
    for (u, row) in m.iter_mut().enumerate() {
        for (x, v) in row.iter_mut().enumerate() {
            // cos((2x+1)uπ/16) by symmetry from the table: angle index a mod 32
            let a = ((2 * x + 1) * u) % 32;
            let (k, sign) = match a {
                0..=8 => (a, 1.0),
                9..=16 => (16 - a, -1.0),
                17..=24 => (a - 16, -1.0),
                _ => (32 - a, 1.0),
            };
            let c = if u == 0 { (1.0f64 / 8.0).sqrt() } else { 0.5 };
            *v = (c * sign * COS[k]) as f32;
        }
    }
    m
}

/// Frequencies in storage order: by u + v, then by u (row index).
pub fn frequency_order() -> [(usize, usize); 64] {
    let mut order = [(0usize, 0usize); 64];
    let mut i = 0;
    for s in 0..15 {
        for u in 0..8 {
            if s >= u && s - u < 8 {
                order[i] = (u, s - u);
                i += 1;
            }
        }
    }
    order
}

fn blocks_of(w: usize, h: usize) -> (usize, usize) {
    (w.div_ceil(8), h.div_ceil(8))
}

/// The largest number of bytes a block's frame may decompress to for
/// `planes` planes of w × h: 5 bytes of step and width and at most 3 bytes
/// per coefficient each.
pub fn max_stream_len(planes: usize, w: usize, h: usize) -> usize {
    let (bx, by) = blocks_of(w, h);
    planes * (PLANE_HEADER + bx * by * 64 * 3)
}

/// Bytes of a plane's entry at the start of the stream: f32 step, u8 width.
const PLANE_HEADER: usize = 5;

/// The DCT coefficients of one plane (`values` w × h in code units,
/// row-major, the last blocks padded by repeating the edge), in storage
/// order: frequency k of block b at k · B + b. Computed once per plane; the
/// steps only change how they are quantised ([`levels`]).
fn coefficients(values: &[f32], w: usize, h: usize, m: &[[f32; 8]; 8]) -> Vec<f64> {
    let (bx, by) = blocks_of(w, h);
    let order = frequency_order();
    let nb = bx * by;
    let mut out = vec![0f64; nb * 64];
    for j in 0..by {
        for i in 0..bx {
            let mut block = [[0f64; 8]; 8];
            for (y, row) in block.iter_mut().enumerate() {
                let sy = (j * 8 + y).min(h - 1);
                for (x, v) in row.iter_mut().enumerate() {
                    let sx = (i * 8 + x).min(w - 1);
                    *v = values[sy * w + sx] as f64;
                }
            }
            // F[u][v] = Σ_y Σ_x M[u][y] M[v][x] b[y][x] (u along y, v along x)
            let mut t = [[0f64; 8]; 8];
            for y in 0..8 {
                for v in 0..8 {
                    t[y][v] = (0..8).map(|x| m[v][x] as f64 * block[y][x]).sum();
                }
            }
            let b = j * bx + i;
            for (f, &(u, v)) in order.iter().enumerate() {
                out[f * nb + b] = (0..8).map(|y| m[u][y] as f64 * t[y][v]).sum();
            }
        }
    }
    out
}

/// The quantised levels of one plane's [`coefficients`] at `step`, in the
/// same order, as they are decoded (no DC prediction).
fn quantised(coefficients: &[f64], step: f32) -> Vec<i32> {
    coefficients
        .iter()
        .map(|&c| {
            (c / step as f64)
                .round()
                .clamp(-(MAX_LEVEL as f64), MAX_LEVEL as f64) as i32
        })
        .collect()
}

/// [`quantised`] levels as stored: the DC predicted from the block to the
/// left (the block above for the first of a row; 0 for the very first).
fn predict_dc(levels: &mut [i32], w: usize, h: usize) {
    let (bx, by) = blocks_of(w, h);
    let mut above = 0i32;
    for j in 0..by {
        let mut left = 0i32;
        for i in 0..bx {
            let b = j * bx + i;
            let dc = levels[b];
            let pred = if i == 0 { above } else { left };
            if i == 0 {
                above = dc;
            }
            left = dc;
            levels[b] = dc - pred;
        }
    }
}

/// The zigzag map of a level: 0, −1, 1, −2, … → 0, 1, 2, 3, …
fn zigzag(q: i32) -> u32 {
    ((q << 1) ^ (q >> 31)) as u32
}

/// Bytes per coefficient of a plane whose largest zigzag value is `z`.
fn width_of(z: u32) -> u8 {
    match z {
        0..=0xff => 1,
        0x100..=0xffff => 2,
        _ => 3,
    }
}

/// Encodes `planes` planes (`values`: planar, w × h each, in code units:
/// the value the decoder should reproduce before rounding to a code) with one
/// step each, as the zstd frame of a codec-1 block.
pub fn encode_planes(
    values: &[f32],
    w: usize,
    h: usize,
    steps: &[f32],
    zstd_level: i32,
) -> Result<Vec<u8>, TileError> {
    let n = w * h;
    if n == 0 || steps.is_empty() || values.len() != steps.len() * n {
        return Err(TileError::BadInput(format!(
            "{} values for {} transform-coded planes of {w}×{h}",
            values.len(),
            steps.len()
        )));
    }
    if let Some(s) = steps.iter().find(|s| !(s.is_finite() && **s >= MIN_STEP)) {
        return Err(TileError::BadInput(format!(
            "transform step {s} is not a finite number ≥ {MIN_STEP}"
        )));
    }
    if values.iter().any(|v| !v.is_finite()) {
        return Err(TileError::BadInput(
            "a transform-coded value is not finite".into(),
        ));
    }
    let m = basis();
    let planes: Vec<Vec<f64>> = (0..steps.len())
        .map(|p| coefficients(&values[p * n..(p + 1) * n], w, h, &m))
        .collect();
    encode_coefficients(&planes, w, h, steps, zstd_level)
}

/// The zstd frame of a codec-1 block from the planes' [`coefficients`]
/// quantised at `steps` (checked by the callers).
fn encode_coefficients(
    planes: &[Vec<f64>],
    w: usize,
    h: usize,
    steps: &[f32],
    zstd_level: i32,
) -> Result<Vec<u8>, TileError> {
    let planes: Vec<Vec<u32>> = planes
        .iter()
        .zip(steps)
        .map(|(c, &step)| {
            let mut levels = quantised(c, step);
            predict_dc(&mut levels, w, h);
            levels.into_iter().map(zigzag).collect()
        })
        .collect();
    let widths: Vec<u8> = planes
        .iter()
        .map(|z| width_of(z.iter().copied().max().unwrap_or(0)))
        .collect();
    let mut stream = Vec::with_capacity(planes.len() * (PLANE_HEADER + planes[0].len()));
    for (s, &width) in steps.iter().zip(&widths) {
        stream.extend_from_slice(&s.to_le_bytes());
        stream.push(width);
    }
    // byte planes, low byte first: the high bytes are almost all zero and
    // cost zstd next to nothing, and the decoder reads them without a
    // dependency from one coefficient to the next
    for (z, &width) in planes.iter().zip(&widths) {
        for byte in 0..width as u32 {
            stream.extend(z.iter().map(|&v| (v >> (8 * byte)) as u8));
        }
    }
    compress_stream(&stream, zstd_level)
}

/// A codec-1 block of `planes` planes of w × h recompressed at
/// `zstd_level`: the same content (so the same codes), usually fewer bytes
/// at a higher level. The error-budget writer searches its steps at a fast
/// level and recompresses only the block it keeps (docs/FORMAT.md §5.3).
pub fn recompress(
    block: &[u8],
    planes: usize,
    w: usize,
    h: usize,
    zstd_level: i32,
) -> Result<Vec<u8>, TileError> {
    let stream =
        zstd::bulk::decompress(block, max_stream_len(planes, w, h)).map_err(|e| TileError::Decompress {
            group: "transform",
            message: e.to_string(),
        })?;
    compress_stream(&stream, zstd_level)
}

/// One zstd frame with a content checksum.
fn compress_stream(stream: &[u8], zstd_level: i32) -> Result<Vec<u8>, TileError> {
    crate::codec::zstd_pool::compress(stream, zstd_level, true)
        .map_err(|e| TileError::Compress(e.to_string()))
}

/// The inverse of [`zigzag`].
#[inline(always)]
fn unzigzag(z: u32) -> i32 {
    ((z >> 1) as i32) ^ -((z & 1) as i32)
}

/// Decodes a codec-1 block of `planes` planes of w × h into codes of `bits`
/// (`out`: planar, `planes × w × h`): each texel round(value) clamped to
/// [0, 2^bits − 1], rounding halves up.
pub fn decode_planes(
    block: &[u8],
    planes: usize,
    w: usize,
    h: usize,
    bits: Bits,
    group: &'static str,
    out: &mut [u16],
) -> Result<(), TileError> {
    let n = w * h;
    if out.len() != planes * n || n == 0 {
        return Err(TileError::BadInput(format!(
            "{} codes for {planes} planes of {w}×{h}",
            out.len()
        )));
    }
    let mut slices: Vec<&mut [u16]> = out.chunks_exact_mut(n).collect();
    decode_planes_to(block, w, h, bits, group, &mut slices)
}

/// As [`decode_planes`], each plane of the block into its own slice of
/// w × h codes (`out.len()` planes): a reader whose planes are not
/// contiguous (a ladder tile's constant planes between coded ones) decodes
/// in place instead of through a copy.
pub fn decode_planes_to(
    block: &[u8],
    w: usize,
    h: usize,
    bits: Bits,
    group: &'static str,
    out: &mut [&mut [u16]],
) -> Result<(), TileError> {
    let (planes, n) = (out.len(), w * h);
    if n == 0 || out.iter().any(|p| p.len() != n) {
        return Err(TileError::BadInput(format!(
            "{planes} planes of codes, not each {w}×{h}"
        )));
    }
    let limit = max_stream_len(planes, w, h);
    // the frame's declared size when it has one: the buffer grows (and is
    // zeroed) only as far as the content needs; a frame larger than the
    // bound is refused by the destination's length either way
    let wanted = match zstd::zstd_safe::get_frame_content_size(block) {
        Ok(Some(size)) if size <= limit as u64 => size as usize,
        _ => limit,
    };
    STREAM.with(|cell| {
        let mut slot = cell.borrow_mut();
        let (zstd, buffer) = match &mut *slot {
            Some(s) => s,
            None => {
                let d = zstd::bulk::Decompressor::new().map_err(|e| TileError::Decompress {
                    group,
                    message: e.to_string(),
                })?;
                slot.insert((d, Vec::new()))
            }
        };
        if buffer.len() < wanted {
            buffer.resize(wanted, 0);
        }
        // a destination of at most `limit` bytes: a larger frame fails
        let end = limit.min(buffer.len());
        let found = zstd
            .decompress_to_buffer(block, &mut buffer[..end])
            .map_err(|e| TileError::Decompress {
                group,
                message: e.to_string(),
            })?;
        let result = decode_stream(&buffer[..found], planes, w, h, bits, group, out);
        if buffer.len() > RETAINED_BYTES {
            *buffer = Vec::new();
        }
        result
    })
}

/// Bytes of decompression buffer a thread keeps between blocks: a 256² tile
/// of the model ladder's largest rung (48 planes, border 1) at two bytes per
/// coefficient needs 6.7 MB, so that a thread decoding ladder tiles neither
/// allocates nor zeroes its buffer again.
const RETAINED_BYTES: usize = 8 << 20;

thread_local! {
    /// Per thread: one zstd context and the buffer a block inflates into,
    /// reused from block to block.
    static STREAM: std::cell::RefCell<Option<(zstd::bulk::Decompressor<'static>, Vec<u8>)>> =
        const { std::cell::RefCell::new(None) };
}

/// [`decode_planes`] from the block's inflated content.
fn decode_stream(
    stream: &[u8],
    planes: usize,
    w: usize,
    h: usize,
    bits: Bits,
    group: &'static str,
    out: &mut [&mut [u16]],
) -> Result<(), TileError> {
    let bad = |m: String| TileError::BadLayout(format!("{group} block (transform codec): {m}"));
    if stream.len() < PLANE_HEADER * planes {
        return Err(bad(format!(
            "{} bytes cannot hold {planes} plane entries",
            stream.len()
        )));
    }
    let (bx, by) = blocks_of(w, h);
    let nb = bx * by;
    let mut entries = Vec::with_capacity(planes);
    let mut expected = PLANE_HEADER * planes;
    for e in stream[..PLANE_HEADER * planes].chunks_exact(PLANE_HEADER) {
        let step = f32::from_le_bytes([e[0], e[1], e[2], e[3]]);
        if !(step.is_finite() && step >= MIN_STEP) {
            return Err(bad(format!("step {step} is not a finite number ≥ {MIN_STEP}")));
        }
        if !(1..=3).contains(&e[4]) {
            return Err(bad(format!("{} bytes per coefficient (1, 2 or 3)", e[4])));
        }
        entries.push((step, e[4] as usize));
        expected += e[4] as usize * nb * 64;
    }
    if stream.len() != expected {
        return Err(bad(format!(
            "{} bytes of coefficients, the planes' widths need {}",
            stream.len() - PLANE_HEADER * planes,
            expected - PLANE_HEADER * planes
        )));
    }
    let count = nb * 64;
    // frequency-major levels of one plane: level k of block b at k·nb + b
    let mut levels = vec![0i32; count];
    let mut scratch = Scratch::default();
    let mut at = PLANE_HEADER * planes;
    for (p, &(step, width)) in entries.iter().enumerate() {
        let bytes = &stream[at..at + width * count];
        at += width * count;
        match width {
            1 => levels
                .iter_mut()
                .zip(bytes)
                .for_each(|(l, &b0)| *l = unzigzag(b0 as u32)),
            2 => {
                let (lo, hi) = bytes.split_at(count);
                for ((l, &b0), &b1) in levels.iter_mut().zip(lo).zip(hi) {
                    *l = unzigzag(b0 as u32 | (b1 as u32) << 8);
                }
            }
            _ => {
                let (lo, rest) = bytes.split_at(count);
                let (mid, hi) = rest.split_at(count);
                for (((l, &b0), &b1), &b2) in levels.iter_mut().zip(lo).zip(mid).zip(hi) {
                    *l = unzigzag(b0 as u32 | (b1 as u32) << 8 | (b2 as u32) << 16);
                }
            }
        }
        // undo the DC prediction in raster order of the blocks
        let mut above = 0i32;
        for j in 0..by {
            let mut left = 0i32;
            for i in 0..bx {
                let b = j * bx + i;
                let pred = if i == 0 { above } else { left };
                let dc = levels[b] + pred; // both ≤ 2²¹ in magnitude: no overflow
                if dc.abs() > MAX_LEVEL {
                    return Err(bad("a DC coefficient out of range".into()));
                }
                levels[b] = dc;
                if i == 0 {
                    above = dc;
                }
                left = dc;
            }
        }
        reconstruct(&levels, step, w, h, bits, out[p], &mut scratch);
    }
    Ok(())
}

/// Reusable buffers of [`reconstruct`]: per block, bit u of `rows[b]` / bit
/// v of `cols[b]` set when some level of row u / column v is non-zero.
#[derive(Default)]
struct Scratch {
    rows: Vec<u8>,
    cols: Vec<u8>,
}

/// One plane's codes (`plane`, w × h) from its decoded levels (frequency
/// major, level k of block b at k · nb + b, the DC absolute) at `step`: the
/// inverse transform of docs/FORMAT.md §5.4, each value rounded to a code.
/// The decoder and the encoder's step search share it, so a search measures
/// exactly the codes a reader decodes.
fn reconstruct(
    levels: &[i32],
    step: f32,
    w: usize,
    h: usize,
    bits: Bits,
    plane: &mut [u16],
    scratch: &mut Scratch,
) {
    let (bx, by) = blocks_of(w, h);
    let nb = bx * by;
    let m = basis();
    let top = bits.max_code() as f32;
    // k_of[u][v]: the storage index of frequency (u, v)
    let mut k_of = [[0usize; 8]; 8];
    for (k, &(u, v)) in frequency_order().iter().enumerate() {
        k_of[u][v] = k;
    }
    let Scratch { rows, cols } = scratch;
    rows.clear();
    rows.resize(nb, 0);
    cols.clear();
    cols.resize(nb, 0);
    // which rows and columns of each block hold a non-zero level: one
    // pass per frequency over contiguous levels (vectorised)
    for (k, &(u, v)) in frequency_order().iter().enumerate() {
        let src = &levels[k * nb..(k + 1) * nb];
        for ((r, c), &q) in rows.iter_mut().zip(cols.iter_mut()).zip(src) {
            let nz = (q != 0) as u8;
            *r |= nz << u;
            *c |= nz << v;
        }
    }
    let mut b8 = [[0f32; 8]; 8];
    for j in 0..by {
        for i in 0..bx {
            let b = j * bx + i;
            let (r, c) = (rows[b], cols[b]);
            let rows_here = 8.min(h - j * 8);
            let cols_here = 8.min(w - i * 8);
            if r == 1 && c == 1 {
                // only the DC: the sums below reduce to m[0][y]·(f·m[0][x])
                // with every m[0][·] the same constant, so one value, one
                // code (the same f32 operations, so the same code)
                let f = levels[b] as f32 * step;
                let v = m[0][0] * (f * m[0][0]);
                let code = (v.max(0.0).min(top) + 0.5).floor();
                let code = ((code + 8_388_608.0).to_bits() & 0xffff) as u16;
                for y in 0..rows_here {
                    plane[(j * 8 + y) * w + i * 8..][..cols_here].fill(code);
                }
                continue;
            }
            if r == 0 {
                // every level 0: every sum is an exact 0
                b8 = [[0f32; 8]; 8];
            } else {
                // docs/FORMAT.md §5.4's sums without the terms whose
                // level is 0 (rows u of r's zero bits, columns v past
                // the last non-zero one): those terms are exact zeros,
                // so every value is the same
                let vn = 8 - c.leading_zeros() as usize;
                let mut t = [[0f32; 8]; 8];
                let mut rest = r;
                while rest != 0 {
                    let u = rest.trailing_zeros() as usize;
                    rest &= rest - 1;
                    let mut acc = [0f32; 8];
                    for v in 0..vn {
                        let f = levels[k_of[u][v] * nb + b] as f32 * step;
                        for x in 0..8 {
                            acc[x] += f * m[v][x];
                        }
                    }
                    t[u] = acc;
                }
                for (y, row) in b8.iter_mut().enumerate() {
                    let mut acc = [0f32; 8];
                    let mut rest = r;
                    while rest != 0 {
                        let u = rest.trailing_zeros() as usize;
                        rest &= rest - 1;
                        let c = m[u][y];
                        for x in 0..8 {
                            acc[x] += c * t[u][x];
                        }
                    }
                    *row = acc;
                }
            }
            // round(v) clamped to the codes: floor(min(max(v, 0), top) + ½)
            // (a NaN, which max drops, reads as 0), the same as clamping
            // floor(v + ½) since the bounds are integers
            for (y, row) in b8.iter().enumerate().take(rows_here) {
                let mut codes = [0u16; 8];
                for (q, &v) in codes.iter_mut().zip(row) {
                    // an integer in [0, 65535] plus 2²³ is exact, and its
                    // low mantissa bits are the integer: a conversion the
                    // compiler vectorises (an `as` cast is a scalar
                    // saturating one)
                    let code = (v.max(0.0).min(top) + 0.5).floor();
                    *q = ((code + 8_388_608.0).to_bits() & 0xffff) as u16;
                }
                plane[(j * 8 + y) * w + i * 8..][..cols_here].copy_from_slice(&codes[..cols_here]);
            }
        }
    }
}

/// A group's block within an error budget: the block and the weighted error
/// it measured.
#[derive(Clone, Debug, PartialEq)]
pub struct WithinBudget {
    pub block: Vec<u8>,
    /// Σ over planes and texels of weight · (decoded code − value)².
    pub error: f64,
    /// The step of each plane.
    pub steps: Vec<f32>,
    /// The codes the block decodes to (planar, as [`decode_planes`] writes
    /// them).
    pub codes: Vec<u16>,
}

/// The weighted squared error of decoded codes against the values.
fn weighted_error(values: &[f32], weights: &[f32], codes: &[u16]) -> f64 {
    values
        .iter()
        .zip(weights)
        .zip(codes)
        .map(|((&v, &w), &q)| {
            let d = q as f64 - v as f64;
            w as f64 * d * d
        })
        .sum()
}

/// Encodes planes with the coarsest steps whose decoded codes stay within
/// `budget`, a bound on Σ weight · (decoded − value)² (`weights`: one per
/// value, the cost of a squared code error at that texel, e.g. the relighting
/// metric of docs/FORMAT.md §8 times scale²). The steps keep the ratio of
/// the classic allocation for independent quantisers (step_p² · mean weight_p
/// equal across planes); their common factor is searched on the measured
/// error of the real decoder, so the bound holds exactly. None when even the
/// finest step misses the budget (the caller stores the planes losslessly).
pub fn encode_within(
    values: &[f32],
    weights: &[f32],
    w: usize,
    h: usize,
    bits: Bits,
    budget: f64,
    zstd_level: i32,
) -> Result<Option<WithinBudget>, TileError> {
    let n = w * h;
    if n == 0 || values.len() % n != 0 || weights.len() != values.len() {
        return Err(TileError::BadInput(format!(
            "{} values and {} weights for planes of {w}×{h}",
            values.len(),
            weights.len()
        )));
    }
    let mean_w: Vec<f64> = weights
        .chunks_exact(n)
        .map(|c| (c.iter().map(|&x| x as f64).sum::<f64>() / n as f64).max(1e-30))
        .collect();
    let steps_for = |s: f64| -> Vec<f32> {
        mean_w
            .iter()
            .map(|&m| ((s / m.sqrt()) as f32).clamp(MIN_STEP, 1e6))
            .collect()
    };
    if values.iter().any(|v| !v.is_finite()) {
        return Err(TileError::BadInput(
            "a transform-coded value is not finite".into(),
        ));
    }
    // the transform once; each trial only quantises and compresses
    let m = basis();
    let transformed: Vec<Vec<f64>> = values
        .chunks_exact(n)
        .map(|v| coefficients(v, w, h, &m))
        .collect();
    // a trial quantises and reconstructs (the decoder's own arithmetic, so
    // the error is that of the codes a reader decodes); only the steps kept
    // are entropy coded
    let mut scratch = Scratch::default();
    let mut trial = |s: f64| -> Result<Trial, TileError> {
        let steps = steps_for(s);
        if let Some(s) = steps.iter().find(|s| !(s.is_finite() && **s >= MIN_STEP)) {
            return Err(TileError::BadInput(format!(
                "transform step {s} is not a finite number ≥ {MIN_STEP}"
            )));
        }
        let mut codes = vec![0u16; values.len()];
        for ((c, &step), plane) in transformed.iter().zip(&steps).zip(codes.chunks_exact_mut(n)) {
            reconstruct(&quantised(c, step), step, w, h, bits, plane, &mut scratch);
        }
        Ok(Trial {
            error: weighted_error(values, weights, &codes),
            codes,
            steps,
        })
    };
    // the search: a model of the error (`Predicted`, from the coefficients'
    // magnitudes) gives each trial's factor, scaled by what the last trial
    // measured against it, kept inside the bracket of the coarsest pass and
    // the finest failure, until a pass spends SEARCH_SPENT of the budget or
    // the trials run out
    let predicted = Predicted::new(&transformed, &mean_w);
    let aim = SEARCH_AIM * budget;
    let mut correction = 1.0;
    let mut pass: Option<(f64, Trial)> = None;
    let mut fail: Option<f64> = None;
    for _ in 0..SEARCH_TRIALS {
        let mut s = predicted.factor_for(aim / correction, &steps_for);
        let lower = pass.as_ref().map(|(p, _)| *p);
        match (lower, fail) {
            (Some(lo), Some(hi)) => {
                if hi / lo < 1.01 {
                    break;
                }
                if !(s > lo && s < hi) {
                    s = (lo * hi).sqrt();
                }
            }
            (Some(lo), None) if s <= lo => s = lo * 2.0,
            (None, Some(hi)) if s >= hi => s = hi / 2.0,
            _ => {}
        }
        let t = trial(s)?;
        let e = t.error;
        let model = predicted.error(&t.steps);
        if e > 0.0 && model > 0.0 {
            correction = e / model;
        }
        if e <= budget {
            let coarsest = t.steps.iter().all(|&x| x >= 1e6);
            if pass.as_ref().is_none_or(|(p, _)| s > *p) {
                pass = Some((s, t));
            }
            if coarsest || e >= SEARCH_SPENT * budget {
                break;
            }
        } else {
            fail = Some(fail.map_or(s, |f: f64| f.min(s)));
            if steps_for(s).iter().all(|&x| x <= MIN_STEP) {
                break;
            }
        }
    }
    let Some((_, best)) = pass else {
        return Ok(None);
    };
    Ok(Some(WithinBudget {
        block: encode_coefficients(&transformed, w, h, &best.steps, zstd_level)?,
        error: best.error,
        steps: best.steps,
        codes: best.codes,
    }))
}

/// Trials of [`encode_within`]'s search at most.
const SEARCH_TRIALS: usize = 8;
/// The share of the budget [`encode_within`]'s secant aims at (a little
/// under it, so that the next trial usually passes).
const SEARCH_AIM: f64 = 0.97;
/// The share of the budget a passing trial must spend to end the search.
const SEARCH_SPENT: f64 = 0.9;

/// A model of [`encode_within`]'s error at given steps, from a histogram of
/// each plane's coefficient magnitudes (log-spaced bins): a coefficient
/// under half a step is zeroed (it costs its square), any other costs
/// step²/12; the rounding to codes adds 1/12 per texel; each plane weighed
/// by its mean weight. Only a guide: every factor it proposes is measured.
struct Predicted {
    /// Per plane: the mean weight, and per bin the count and Σ c².
    planes: Vec<(f64, Vec<(f64, f64)>)>,
    /// Texels per plane.
    texels: f64,
}

/// Bins per octave of [`Predicted`]'s histograms, and the magnitude of the
/// first bin's lower edge (smaller ones share it).
const BINS_PER_OCTAVE: usize = 4;
const FIRST_EDGE: f64 = 1.0 / 1024.0;
const BINS: usize = BINS_PER_OCTAVE * 32;

/// The bin of [`Predicted`]'s histograms a coefficient falls in:
/// ⌊log2(|c| / FIRST_EDGE) · 4⌋ + 1 (0 at or under the first edge, at most
/// BINS − 1), from the exponent and the three mantissa thresholds 2^(k/4)
/// rather than a log2 per coefficient (FIRST_EDGE is a power of two, so the
/// division is exact).
fn magnitude_bin(c: f64) -> usize {
    const QUARTERS: [f64; BINS_PER_OCTAVE - 1] = [
        1.189_207_115_002_721,
        std::f64::consts::SQRT_2,
        1.681_792_830_507_429,
    ];
    let x = c.abs() / FIRST_EDGE;
    if x.is_nan() || x <= 1.0 {
        0
    } else if x >= 4_294_967_296.0 {
        BINS - 1
    } else {
        let bits = x.to_bits();
        let octave = ((bits >> 52) & 0x7ff) as usize - 1023;
        let m = f64::from_bits((bits & ((1u64 << 52) - 1)) | (1023u64 << 52));
        let quarter = QUARTERS.iter().filter(|&&q| m >= q).count();
        (BINS_PER_OCTAVE * octave + quarter + 1).min(BINS - 1)
    }
}

impl Predicted {
    fn new(transformed: &[Vec<f64>], mean_w: &[f64]) -> Predicted {
        let planes = transformed
            .iter()
            .zip(mean_w)
            .map(|(coefs, &w)| {
                let mut bins = vec![(0.0, 0.0); BINS];
                for &c in coefs {
                    let b = &mut bins[magnitude_bin(c)];
                    b.0 += 1.0;
                    b.1 += c * c;
                }
                (w, bins)
            })
            .collect();
        Predicted {
            planes,
            texels: transformed.first().map_or(0, |c| c.len()) as f64,
        }
    }

    /// The modelled error at `steps` (one per plane).
    fn error(&self, steps: &[f32]) -> f64 {
        self.planes
            .iter()
            .zip(steps)
            .map(|((w, bins), &step)| {
                let step = step as f64;
                let half = step / 2.0;
                let kept = step * step / 12.0;
                let sum: f64 = bins
                    .iter()
                    .map(|&(count, squares)| {
                        if count == 0.0 {
                            return 0.0;
                        }
                        // the bin's typical magnitude: its root mean square
                        let rms = (squares / count).sqrt();
                        if rms < half {
                            squares
                        } else {
                            count * kept
                        }
                    })
                    .sum();
                w * (sum + self.texels / 12.0)
            })
            .sum()
    }

    /// The factor whose modelled error is `target` (bisection on its log
    /// between factors whose steps are all at the finest and all at the
    /// coarsest).
    fn factor_for(&self, target: f64, steps_for: &dyn Fn(f64) -> Vec<f32>) -> f64 {
        let (mut lo, mut hi) = (1e-9f64.ln(), 1e9f64.ln());
        for _ in 0..48 {
            let mid = 0.5 * (lo + hi);
            if self.error(&steps_for(mid.exp())) <= target {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        lo.exp()
    }
}

/// One step factor's codes in [`encode_within`]'s search.
struct Trial {
    error: f64,
    codes: Vec<u16>,
    steps: Vec<f32>,
}

#[cfg(test)]
mod tests {
    use super::*;

    use rand::{Rng, SeedableRng};

    /// The histogram bins as first written (a log2 per coefficient): the
    /// faster form must give the same bins, so that the search's guesses,
    /// and with them the encoder's bytes, do not move.
    #[test]
    fn the_magnitude_bins_are_those_of_the_log2() {
        let mut seed = 7u64;
        let mut rnd = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let plain: Vec<f64> = (0..4000)
            .map(|_| (rnd() - 0.5) * 2f64.powf(rnd() * 40.0 - 14.0))
            .collect();
        let log_bin = |c: f64| -> usize {
            let a = c.abs();
            if a <= FIRST_EDGE {
                0
            } else {
                (((a / FIRST_EDGE).log2() * BINS_PER_OCTAVE as f64) as usize + 1).min(BINS - 1)
            }
        };
        let mut checked = 0;
        for &c in plain
            .iter()
            .chain(&[0.0, FIRST_EDGE, 2.0 * FIRST_EDGE, -3.0, 1e12, 5e6, 4.1e6])
        {
            for scale in [1.0, 1e-3, 1e-5, 0.37] {
                assert_eq!(magnitude_bin(c * scale), log_bin(c * scale), "{}", c * scale);
                checked += 1;
            }
        }
        assert!(checked > 1000);
    }

    /// One block's inverse transform, in the order docs/FORMAT.md §5.4 fixes:
    /// T[u][x] = Σ_v F[u][v] M[v][x], then b[y][x] = Σ_u M[u][y] T[u][x], each
    /// sum in increasing index from 0.
    #[inline(always)]
    fn inverse(f: &[[f32; 8]; 8], m: &[[f32; 8]; 8], out: &mut [[f32; 8]; 8]) {
        let mut t = [[0f32; 8]; 8];
        for u in 0..8 {
            let mut acc = [0f32; 8];
            for v in 0..8 {
                let c = f[u][v];
                for x in 0..8 {
                    acc[x] += c * m[v][x];
                }
            }
            t[u] = acc;
        }
        for (y, row) in out.iter_mut().enumerate() {
            let mut acc = [0f32; 8];
            for u in 0..8 {
                let c = m[u][y];
                for x in 0..8 {
                    acc[x] += c * t[u][x];
                }
            }
            *row = acc;
        }
    }

    /// docs/FORMAT.md §5.4 read literally: every block through the full
    /// sums of [`inverse`] (no term skipped), from the inflated content.
    fn reference_decode(stream: &[u8], planes: usize, w: usize, h: usize, bits: Bits) -> Vec<u16> {
        let (bx, by) = blocks_of(w, h);
        let nb = bx * by;
        let m = basis();
        let order = frequency_order();
        let top = bits.max_code() as f32;
        let mut out = vec![0u16; planes * w * h];
        let mut at = PLANE_HEADER * planes;
        for p in 0..planes {
            let e = &stream[p * PLANE_HEADER..(p + 1) * PLANE_HEADER];
            let step = f32::from_le_bytes([e[0], e[1], e[2], e[3]]);
            let width = e[4] as usize;
            let z = |i: usize| -> u32 {
                (0..width)
                    .map(|byte| (stream[at + byte * nb * 64 + i] as u32) << (8 * byte))
                    .sum()
            };
            let mut levels: Vec<i32> = (0..nb * 64).map(|i| unzigzag(z(i))).collect();
            at += width * nb * 64;
            let mut above = 0;
            for j in 0..by {
                let mut left = 0;
                for i in 0..bx {
                    let b = j * bx + i;
                    levels[b] += if i == 0 { above } else { left };
                    if i == 0 {
                        above = levels[b];
                    }
                    left = levels[b];
                }
            }
            for j in 0..by {
                for i in 0..bx {
                    let b = j * bx + i;
                    let mut f = [[0f32; 8]; 8];
                    for (k, &(u, v)) in order.iter().enumerate() {
                        f[u][v] = levels[k * nb + b] as f32 * step;
                    }
                    let mut b8 = [[0f32; 8]; 8];
                    inverse(&f, &m, &mut b8);
                    for y in 0..8.min(h - 8 * j) {
                        for x in 0..8.min(w - 8 * i) {
                            out[p * w * h + (8 * j + y) * w + 8 * i + x] =
                                (b8[y][x].clamp(0.0, top) + 0.5).floor() as u16;
                        }
                    }
                }
            }
        }
        out
    }

    /// The decoder skips the terms of zero levels (and whole zero blocks):
    /// on random sparse levels of every width, odd sizes and both depths it
    /// gives exactly the codes of the literal sums.
    #[test]
    fn decoding_equals_the_literal_sums() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(19);
        for &(w, h) in &[(1, 1), (8, 8), (13, 21), (40, 17), (258, 30)] {
            for &bits in &[Bits::B8, Bits::B16] {
                for &(width, density) in &[(1u8, 0.05), (1, 0.4), (2, 0.2), (3, 0.1), (1, 0.0)] {
                    let (bx, by) = blocks_of(w, h);
                    let nb = bx * by;
                    let planes = 2;
                    let mut stream = Vec::new();
                    for p in 0..planes {
                        let step = [0.5f32, 1.7, 13.25][(p + width as usize) % 3];
                        stream.extend_from_slice(&step.to_le_bytes());
                        stream.push(width);
                    }
                    let limit = match width {
                        1 => 255u32,
                        2 => 4000,
                        _ => 300_000,
                    };
                    for _ in 0..planes {
                        let z: Vec<u32> = (0..nb * 64)
                            .map(|i| {
                                // DC levels (predicted) kept small, so the DC stays in range
                                if i < nb {
                                    rng.gen_range(0..64)
                                } else if rng.gen_bool(density) {
                                    rng.gen_range(0..=limit)
                                } else {
                                    0
                                }
                            })
                            .collect();
                        for byte in 0..width as u32 {
                            stream.extend(z.iter().map(|&v| (v >> (8 * byte)) as u8));
                        }
                    }
                    let want = reference_decode(&stream, planes, w, h, bits);
                    let block = zstd::bulk::compress(&stream, 1).unwrap();
                    let mut got = vec![7u16; planes * w * h];
                    decode_planes(&block, planes, w, h, bits, "coef", &mut got).unwrap();
                    assert_eq!(got, want, "{w}×{h} {bits:?} width {width} density {density}");
                }
            }
        }
    }

    #[test]
    fn basis_is_orthonormal() {
        let m = basis();
        for a in 0..8 {
            for b in 0..8 {
                let dot: f64 = (0..8).map(|x| m[a][x] as f64 * m[b][x] as f64).sum();
                let want = if a == b { 1.0 } else { 0.0 };
                assert!((dot - want).abs() < 1e-6, "rows {a}, {b}: {dot}");
            }
        }
        let order = frequency_order();
        let mut seen = [false; 64];
        for &(u, v) in &order {
            assert!(!seen[u * 8 + v]);
            seen[u * 8 + v] = true;
        }
        assert_eq!(order[0], (0, 0));
        assert_eq!(order[1], (0, 1));
        assert_eq!(order[2], (1, 0));
        assert_eq!(order[63], (7, 7));
    }

    /// The error of every texel stays within what the steps allow: by
    /// Parseval, Σ (decoded − value)² ≤ Σ_coefficients (step/2)² before the
    /// final rounding, which adds at most ½ code per texel.
    #[test]
    fn round_trip_error_is_bounded_by_the_steps() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        for &(w, h) in &[(1, 1), (1, 13), (13, 1), (8, 8), (17, 9), (258, 258), (130, 67)] {
            for &(bits, step) in &[
                (Bits::B8, 0.5f32),
                (Bits::B8, 4.0),
                (Bits::B16, 0.5),
                (Bits::B16, 300.0),
            ] {
                let top = bits.max_code() as f32;
                let n = w * h;
                // a smooth field plus noise, in code units
                let values: Vec<f32> = (0..2 * n)
                    .map(|i| {
                        let (x, y) = ((i % n) % w, (i % n) / w);
                        let s = (x as f32 * 0.1).sin() * (y as f32 * 0.07).cos();
                        (top * (0.5 + 0.4 * s) + rng.gen_range(-2.0..2.0)).clamp(0.0, top)
                    })
                    .collect();
                let block = encode_planes(&values, w, h, &[step, step * 2.0], 3).unwrap();
                let mut out = vec![0u16; 2 * n];
                decode_planes(&block, 2, w, h, bits, "coef", &mut out).unwrap();
                for p in 0..2 {
                    let s = step * (1 + p) as f32;
                    let (bx, by) = blocks_of(w, h);
                    let coefficients = (bx * by * 64) as f64;
                    let sse: f64 = (0..n)
                        .map(|t| {
                            let d = out[p * n + t] as f64 - values[p * n + t] as f64;
                            d * d
                        })
                        .sum();
                    // rounding to codes: at most ½ per texel on top of the transform's error
                    let bound = (coefficients * (s as f64 / 2.0).powi(2)).sqrt() + 0.5 * (n as f64).sqrt();
                    assert!(
                        sse.sqrt() <= bound + 1e-3,
                        "{w}×{h} {bits:?} step {s}: error {} > {bound}",
                        sse.sqrt()
                    );
                }
            }
        }
    }

    #[test]
    fn constant_and_extreme_planes_decode_exactly() {
        for &bits in &[Bits::B8, Bits::B16] {
            let top = bits.max_code() as f32;
            for &v in &[0.0, top, 1.0, (top / 3.0).round()] {
                let (w, h) = (19, 11);
                let values = vec![v; w * h];
                let block = encode_planes(&values, w, h, &[MIN_STEP], 1).unwrap();
                let mut out = vec![7u16; w * h];
                decode_planes(&block, 1, w, h, bits, "color", &mut out).unwrap();
                assert!(
                    out.iter().all(|&q| q as f32 == v),
                    "{bits:?} {v}: {:?}",
                    &out[..4]
                );
            }
        }
    }

    #[test]
    fn coarse_steps_cost_fewer_bytes() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let (w, h) = (258, 258);
        let values: Vec<f32> = (0..w * h)
            .map(|i| 128.0 + 60.0 * ((i % w) as f32 * 0.05).sin() + rng.gen_range(-3.0..3.0))
            .collect();
        let sizes: Vec<usize> = [0.5f32, 2.0, 8.0, 32.0]
            .iter()
            .map(|&s| encode_planes(&values, w, h, &[s], 3).unwrap().len())
            .collect();
        assert!(sizes.windows(2).all(|p| p[1] < p[0]), "{sizes:?}");
    }

    #[test]
    fn hostile_blocks_are_refused() {
        let (w, h) = (16, 16);
        let values: Vec<f32> = (0..w * h).map(|i| (i % 200) as f32).collect();
        let block = encode_planes(&values, w, h, &[1.0], 1).unwrap();
        let mut out = vec![0u16; w * h];
        // truncated frame, flipped bytes, wrong plane count or size
        assert!(decode_planes(&block[..block.len() - 3], 1, w, h, Bits::B8, "coef", &mut out).is_err());
        let mut flipped = block.clone();
        let mid = flipped.len() / 2;
        flipped[mid] ^= 0x55;
        assert!(decode_planes(&flipped, 1, w, h, Bits::B8, "coef", &mut out).is_err());
        let mut two = vec![0u16; 2 * w * h];
        assert!(decode_planes(&block, 2, w, h, Bits::B8, "coef", &mut two).is_err());
        let mut small = vec![0u16; 8 * 8];
        assert!(decode_planes(&block, 1, 8, 8, Bits::B8, "coef", &mut small).is_err());
        // hand-made streams: one 8×8 plane, step, width, 64 coefficient bytes
        let stream = |step: f32, width: u8, coefficients: usize| {
            let mut s = step.to_le_bytes().to_vec();
            s.push(width);
            s.extend(std::iter::repeat_n(0u8, coefficients));
            zstd::bulk::compress(&s, 1).unwrap()
        };
        let mut one = vec![9u16; 64];
        decode_planes(&stream(1.0, 1, 64), 1, 8, 8, Bits::B8, "coef", &mut one).unwrap();
        assert!(one.iter().all(|&q| q == 0));
        for (step, width, len) in [
            (0.25, 1, 64),
            (f32::INFINITY, 1, 64),
            (1.0, 0, 0),
            (1.0, 4, 64),
            (1.0, 1, 65),
            (1.0, 1, 63),
            (1.0, 2, 64),
        ] {
            let e = decode_planes(&stream(step, width, len), 1, 8, 8, Bits::B8, "coef", &mut one);
            assert!(
                matches!(e, Err(TileError::BadLayout(_))),
                "{step} {width} {len}: {e:?}"
            );
        }
        // a frame claiming far more than the planes can need fails, not allocates
        let huge = zstd::bulk::compress(&vec![0u8; max_stream_len(1, 8, 8) + 1], 1).unwrap();
        assert!(decode_planes(&huge, 1, 8, 8, Bits::B8, "coef", &mut one).is_err());
        // inputs the encoder refuses
        assert!(encode_planes(&values, w, h, &[0.1], 1).is_err());
        assert!(encode_planes(&values, w, h, &[f32::NAN], 1).is_err());
        assert!(encode_planes(&values[..10], w, h, &[1.0], 1).is_err());
    }

    #[test]
    fn encode_within_meets_the_budget_and_spends_it() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        let (w, h) = (66, 40);
        let n = w * h;
        let values: Vec<f32> = (0..3 * n)
            .map(|i| {
                let t = i % n;
                (120.0 + 80.0 * ((t % w) as f32 * 0.09 + (i / n) as f32).sin() + rng.gen_range(-4.0..4.0))
                    .clamp(0.0, 255.0)
            })
            .collect();
        let weights: Vec<f32> = (0..3 * n)
            .map(|i| [1.0, 0.2, 3.0][i / n] * rng.gen_range(0.5..1.5))
            .collect();
        let mut last_len = usize::MAX;
        for &budget in &[1.0 * n as f64, 5.0 * n as f64, 30.0 * n as f64] {
            let got = encode_within(&values, &weights, w, h, Bits::B8, budget, 3)
                .unwrap()
                .expect("reachable");
            let mut codes = vec![0u16; 3 * n];
            decode_planes(&got.block, 3, w, h, Bits::B8, "color", &mut codes).unwrap();
            assert_eq!(codes, got.codes, "the search's codes are the decoder's");
            let error = weighted_error(&values, &weights, &codes);
            assert_eq!(error, got.error);
            assert!(error <= budget, "{error} > {budget}");
            // the search spends a fair share of the budget (not a lossless-sized block)
            assert!(
                error >= 0.25 * budget || got.steps.iter().all(|&s| s >= 1e6),
                "{error} of {budget}"
            );
            assert!(got.block.len() < last_len);
            last_len = got.block.len();
        }
        // a budget below the rounding to codes cannot be met
        assert_eq!(
            encode_within(&values, &weights, w, h, Bits::B8, 1e-9, 3).unwrap(),
            None
        );
    }

    /// Decode speed of a 258² six-plane 8-bit block (not a test of timing:
    /// run with `--ignored --nocapture` to print it).
    #[test]
    #[ignore]
    fn measure_decode_speed() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let (w, h, planes) = (258, 258, 6);
        let n = w * h;
        let values: Vec<f32> = (0..planes * n)
            .map(|i| {
                let t = i % n;
                let s = ((t % w) as f32 * 0.05).sin() * ((t / w) as f32 * 0.04).cos();
                (128.0 + 100.0 * s + rng.gen_range(-6.0..6.0)).clamp(0.0, 255.0)
            })
            .collect();
        for &step in &[1.0f32, 4.0, 16.0] {
            let block = encode_planes(&values, w, h, &vec![step; planes], 3).unwrap();
            let mut out = vec![0u16; planes * n];
            // CPU time of this thread (the machine is shared: wall time is not ours)
            let cpu = || -> f64 {
                let t = std::fs::read_to_string("/proc/thread-self/schedstat").unwrap();
                t.split_whitespace().next().unwrap().parse::<f64>().unwrap() / 1e9
            };
            let runs = 50;
            let t0 = cpu();
            for _ in 0..runs {
                decode_planes(&block, planes, w, h, Bits::B8, "coef", &mut out).unwrap();
            }
            let decode = (cpu() - t0) / runs as f64;
            let t0 = cpu();
            for _ in 0..runs {
                let raw = zstd::bulk::decompress(&block, max_stream_len(planes, w, h)).unwrap();
                std::hint::black_box(raw);
            }
            let zstd_only = (cpu() - t0) / runs as f64;
            println!(
                "step {step}: {} bytes ({:.3} B/texel), decode {:.3} ms CPU ({:.0} MB/s of 8-bit codes), of which zstd {:.3} ms",
                block.len(),
                block.len() as f64 / (planes * n) as f64,
                decode * 1e3,
                (planes * n) as f64 / decode / 1e6,
                zstd_only * 1e3
            );
        }
    }

    /// A version-2 tile whose coefficient group is transform-coded: the
    /// header carries codec 1 and no filter, the decoder returns the
    /// transform's codes at their places (constant and absent planes as code
    /// 0), `?planes=` selection keeps the block and its codec, and a codec-1
    /// entry with a filter is refused.
    #[test]
    fn transform_coded_groups_in_version_2_tiles() {
        use crate::codec::tile::{
            decode_tile, encode_tile_v2, parse_header, select_groups, Filter, Group, GroupCodes, GroupSet,
            PlaneCoding, TileGeometry,
        };
        use crate::model::PlaneQuant;
        let geom = TileGeometry::for_tile(40, 30, 16, 1, 1, 1).unwrap();
        let (w, h) = (geom.stored_width() as usize, geom.stored_height() as usize);
        let n = w * h;
        let mut rng = rand::rngs::StdRng::seed_from_u64(21);
        let coded = |i: usize| i != 2 && i != 4;
        let mut planes = vec![PlaneCoding::Coded(PlaneQuant::for_range(-1.0, 2.0, Bits::B8)); 6];
        planes[2] = PlaneCoding::Absent;
        planes[4] = PlaneCoding::Constant(0.75);
        let values: Vec<f32> = (0..4 * n)
            .map(|i| {
                (100.0 + 50.0 * ((i % w) as f32 * 0.3).sin() + rng.gen_range(-5.0..5.0)).clamp(0.0, 255.0)
            })
            .collect();
        let block = encode_planes(&values, w, h, &[2.0, 3.0, 1.0, 4.0], 3).unwrap();
        let mut want = vec![0u16; 4 * n];
        decode_planes(&block, 4, w, h, Bits::B8, "coef", &mut want).unwrap();
        let color = GroupCodes {
            group: Group::Color,
            bits: Bits::B8,
            planes: vec![PlaneCoding::Coded(PlaneQuant::for_range(0.0, 1.0, Bits::B8)); 3],
            codes: (0..3 * n).map(|i| (i % 251) as u16).collect(),
            transform: None,
        };
        let coef = GroupCodes {
            group: Group::Coef,
            bits: Bits::B8,
            planes: planes.clone(),
            codes: want.clone(),
            transform: Some(block),
        };
        let payload = encode_tile_v2(&[color.clone(), coef], &geom, 3, &Filter::ALL).unwrap();
        let header = parse_header(&payload).unwrap();
        assert_eq!(header.groups[1].codec, CODEC_ID);
        assert_eq!(header.groups[1].filter, Filter::None);
        assert_eq!(header.groups[0].codec, 0);
        let tile = decode_tile(&payload, 1 << 20).unwrap();
        assert_eq!(tile.color.as_deref(), Some(&color.codes[..]));
        let got = tile.coef.clone().unwrap();
        let mut k = 0;
        for i in 0..6 {
            let plane = &got[i * n..(i + 1) * n];
            if coded(i) {
                assert_eq!(plane, &want[k * n..(k + 1) * n], "plane {i}");
                k += 1;
            } else {
                assert!(plane.iter().all(|&q| q == 0), "plane {i}");
            }
            assert_eq!(tile.plane_coding(Group::Coef, i), Some(planes[i]));
        }
        // the server's direct decode to the core reads the same codes
        let core = crate::codec::tile::decode_relight_core(&payload, 1 << 20).unwrap();
        let (bx, by, cw, ch) = (
            geom.border.left as usize,
            geom.border.top as usize,
            geom.core_width as usize,
            geom.core_height as usize,
        );
        let crate::codec::tile::CorePlanes::U8(core8) = &core.planes else {
            panic!("8-bit groups give an 8-bit core");
        };
        for i in 0..6 {
            for y in 0..ch {
                for x in 0..cw {
                    let want = got[i * n + (y + by) * w + x + bx];
                    assert_eq!(
                        core8[(3 + i) * cw * ch + y * cw + x] as u16,
                        want,
                        "plane {i} ({x}, {y})"
                    );
                }
            }
        }
        let only = select_groups(&payload, GroupSet::of(Group::Coef)).unwrap();
        assert_eq!(decode_tile(&only, 1 << 20).unwrap().coef.unwrap(), got);
        // codec 1 with a filter: the entry's byte 1 of the coef group
        let coef_at = 20 + 12 + 12 * 3;
        let mut bad = payload.clone();
        bad[coef_at + 1] = Filter::Up as u8;
        let len = header.len();
        let check = crate::codec::tile::header_check(&bad[..len]);
        bad[16..20].copy_from_slice(&check.to_le_bytes());
        assert!(matches!(decode_tile(&bad, 1 << 20), Err(TileError::BadHeader(_))));
        // a transform block for a group that codes nothing is refused
        let none = GroupCodes {
            group: Group::Coef,
            bits: Bits::B8,
            planes: vec![PlaneCoding::Absent; 6],
            codes: Vec::new(),
            transform: Some(vec![1, 2, 3]),
        };
        assert!(encode_tile_v2(&[none], &geom, 3, &Filter::ALL).is_err());
    }
}
