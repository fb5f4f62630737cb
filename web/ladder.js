// ladder.js: the model ladder in the viewer (docs/FORMAT.md §9.4,
// docs/MODEL.md §2–3): a basis row at the light and one ladder tile's
// weights per light, which the fragment shader (gl.js) sums per texel.
// Each function mirrors its Rust original line for line, in the same f64
// operations in the same order, so the weights are the same f32 numbers as
// the server's (`src/model/ladder/basis.rs`, `src/relit/ladder.rs`).

/** The most terms of a basis (HSH order 4), the stride of a lobe's weights. */
export const MAX_TERMS = 16;

/** Terms M of each basis id of the header (0 ptm, 1 hsh9, 2 hsh16, 3 poly3, 4 poly4): `LightBasis::terms`. */
const TERMS = [6, 9, 16, 10, 15];

/** Basis::POLY_EXPONENTS: (a, b) of lu^a·lv^b in term order. */
const POLY_EXPONENTS = [
  [2, 0], [0, 2], [1, 1], [1, 0], [0, 1], [0, 0],
  [3, 0], [2, 1], [1, 2], [0, 3],
  [4, 0], [3, 1], [2, 2], [1, 3], [0, 4],
];

export function terms(basisId) {
  const m = TERMS[basisId];
  if (m === undefined) throw new Error(`basis id ${basisId} is not a basis`);
  return m;
}

/** f64::powi as compiled (compiler-rt's __powidf2: square and multiply), for a ≥ 0. */
function powi(x, n) {
  let r = 1;
  let a = x;
  let b = n;
  for (;;) {
    if (b & 1) r *= a;
    b >>= 1;
    if (b === 0) return r;
    a *= a;
  }
}

/** hsh_cos_theta: lz = √(1 − lu² − lv²), θ clamped to π/2 − 0.04. */
function hshCosTheta(lu, lv) {
  const lz = Math.sqrt(Math.max(1.0 - lu * lu - lv * lv, 0.0));
  return Math.max(lz, Math.cos(Math.PI / 2.0 - 0.04));
}

/** hsh_row: RTIViewer's H0 … H{terms−1}. */
function hshRow(count, lu, lv) {
  const PI = Math.PI;
  const h = new Array(count).fill(0);
  const c = hshCosTheta(lu, lv);
  const c2 = c * c;
  const s = Math.sqrt(Math.max(c - c2, 0.0));
  const r = Math.sqrt(lu * lu + lv * lv);
  const [c1, s1] = r > 0.0 ? [lu / r, lv / r] : [1.0, 0.0];
  const [c2p, s2p] = [c1 * c1 - s1 * s1, 2.0 * s1 * c1];
  const [c3p, s3p] = [c2p * c1 - s2p * s1, s2p * c1 + c2p * s1];
  h[0] = 1.0 / Math.sqrt(2.0 * PI);
  h[1] = Math.sqrt(6.0 / PI) * c1 * s;
  h[2] = Math.sqrt(3.0 / (2.0 * PI)) * (2.0 * c - 1.0);
  h[3] = Math.sqrt(6.0 / PI) * s1 * s;
  h[4] = Math.sqrt(30.0 / PI) * c2p * (c2 - c);
  h[5] = Math.sqrt(30.0 / PI) * c1 * (2.0 * c - 1.0) * s;
  h[6] = Math.sqrt(5.0 / (2.0 * PI)) * (1.0 - 6.0 * c + 6.0 * c2);
  h[7] = Math.sqrt(30.0 / PI) * s1 * (2.0 * c - 1.0) * s;
  h[8] = Math.sqrt(30.0 / PI) * s2p * (c2 - c);
  if (count > 9) {
    const s3 = s * s * s;
    const p = 1.0 - 5.0 * c + 5.0 * c2;
    h[9] = 2.0 * Math.sqrt(35.0 / PI) * c3p * s3;
    h[10] = Math.sqrt(210.0 / PI) * c2p * (2.0 * c - 1.0) * (c2 - c);
    h[11] = 2.0 * Math.sqrt(21.0 / PI) * c1 * s * p;
    h[12] = Math.sqrt(7.0 / (2.0 * PI)) * (-1.0 + 12.0 * c - 30.0 * c2 + 20.0 * c2 * c);
    h[13] = 2.0 * Math.sqrt(21.0 / PI) * s1 * s * p;
    h[14] = Math.sqrt(210.0 / PI) * s2p * (2.0 * c - 1.0) * (c2 - c);
    h[15] = 2.0 * Math.sqrt(35.0 / PI) * s3p * s3;
  }
  return h;
}

/** LightBasis::row_into for `Basis`: the row of basis id `basisId` at (lu, lv), in f64. */
export function basisRow(basisId, lu, lv) {
  const m = terms(basisId);
  if (basisId === 0) return [lu * lu, lv * lv, lu * lv, lu, lv, 1.0]; // model::basis::basis
  if (basisId === 1 || basisId === 2) return hshRow(m, lu, lv);
  return POLY_EXPONENTS.slice(0, m).map(([a, b]) => powi(lu, a) * powi(lv, b));
}

/** lobes: 1, 1, 2, 3 for rungs 1 … 4. */
export function lobes(rung) {
  return rung <= 2 ? 1 : rung - 1;
}

/** lobe_start: the first plane of lobe `lobe` (M planes each; after the three colour planes but in rung 4). */
export function lobeStart(rung, lobe, m) {
  return rung === 4 ? lobe * m : 3 + lobe * m;
}

/**
 * LadderWeights::new for a parsed version-3 raw tile (`rung`, `basisId`,
 * `quant`: each plane's f32 {scale, bias}) at the snapped light [lu, lv, …]
 * with brightness k: per lobe W0 and w_j (lobe l's at w[l·16 + j]), the
 * colour planes' numbers (scale 1, bias 0 for rung 4) and k'.
 */
export function ladderWeights(tile, light, k) {
  const { rung, basisId, quant } = tile;
  const m = terms(basisId);
  const b = basisRow(basisId, light[0], light[1]);
  const w0 = [0, 0, 0];
  const w = new Array(3 * MAX_TERMS).fill(0);
  for (let lobe = 0; lobe < lobes(rung); lobe += 1) {
    const first = lobeStart(rung, lobe, m);
    let acc = 0.0;
    for (let j = 0; j < m; j += 1) {
      const q = quant[first + j];
      const [s, beta] = [q.scale, q.bias];
      w[lobe * MAX_TERMS + j] = Math.fround(s * b[j]);
      acc -= beta * s * b[j];
    }
    w0[lobe] = Math.fround(acc);
  }
  const color = rung === 4 ? [0, 1, 2].map(() => ({ scale: 1, bias: 0 })) : quant.slice(0, 3);
  return { terms: m, w0, w, color, k: Number.isFinite(k) && k >= 0 ? Math.fround(k) : 0 };
}
