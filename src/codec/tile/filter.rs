//! The prediction filters of a group's planes and their exact inverses.

/// The prediction filter of a group's planes. Values are predicted from the
/// already-coded neighbours a = left, b = up, c = up-left of the same plane, and
/// the stored value is (v − prediction) mod 2^bits. On row 0 every filter but
/// `None` predicts from the left (0 at the very first texel), in column 0 from
/// above.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Filter {
    /// Prediction 0: the values themselves.
    None = 0,
    /// Prediction a.
    Left = 1,
    /// Prediction b.
    Up = 2,
    /// Prediction ⌊(a + b) / 2⌋.
    Average = 3,
    /// The LOCO-I median edge detector: min(a, b) if c ≥ max(a, b), max(a, b) if
    /// c ≤ min(a, b), else a + b − c.
    Gradient = 4,
    /// Prediction a + b − c (mod 2^bits): the plane through the three
    /// neighbours, Gradient without its clamp. Linear, so its inverse is
    /// separable: a running sum of the residuals along each row plus the row
    /// above, one add per texel in a chain, which [`unfilter_group`] runs for
    /// four rows at once (the median's clamp makes Gradient's chain several
    /// operations long).
    Plane = 5,
}

impl Filter {
    /// Every filter a reader knows, by id.
    pub const ALL: [Filter; 6] = [
        Filter::None,
        Filter::Left,
        Filter::Up,
        Filter::Average,
        Filter::Gradient,
        Filter::Plane,
    ];

    pub fn from_id(id: u8) -> Option<Filter> {
        Filter::ALL.get(id as usize).copied()
    }

    /// Rank of the inverse's cost, cheapest first, as measured by `relume
    /// bench archive` (README, "Archive size, throughput and mip error"):
    /// None (no inverse), Up (a vectorised add of the row above), Left (a
    /// running sum along the row, four rows in lockstep), Plane (that running
    /// sum plus the row above), then the predictions whose left-neighbour
    /// chain is non-linear, Average and Gradient (the median edge detector,
    /// several operations per texel).
    pub fn decode_rank(self) -> u8 {
        match self {
            Filter::None => 0,
            Filter::Up => 1,
            Filter::Left => 2,
            Filter::Plane => 3,
            Filter::Average => 4,
            Filter::Gradient => 5,
        }
    }
}

/// The median edge detector, branch-free: a + b − c clamped to [min(a, b),
/// max(a, b)] is min(a, b) when c ≥ max(a, b), max(a, b) when c ≤ min(a, b),
/// else a + b − c.
#[inline(always)]
pub(super) fn gradient(a: u16, b: u16, c: u16) -> u16 {
    let (a, b, c) = (a as i32, b as i32, c as i32);
    (a + b - c).clamp(a.min(b), a.max(b)) as u16
}

#[inline(always)]
pub(super) fn average(a: u16, b: u16) -> u16 {
    ((a as u32 + b as u32) >> 1) as u16
}

/// Residuals of one w × h plane: dst = (src − prediction) mod 2^bits.
pub(super) fn filter_plane(src: &[u16], dst: &mut [u16], w: usize, filter: Filter, mask: u16) {
    #[inline(always)]
    fn rows(src: &[u16], dst: &mut [u16], w: usize, mask: u16, pred: impl Fn(u16, u16, u16) -> u16) {
        // row 0 predicts from the left, column 0 from above
        dst[0] = src[0];
        for x in 1..w {
            dst[x] = src[x].wrapping_sub(src[x - 1]) & mask;
        }
        for (y, out) in dst.chunks_exact_mut(w).enumerate().skip(1) {
            let (prev, cur) = (&src[(y - 1) * w..y * w], &src[y * w..(y + 1) * w]);
            out[0] = cur[0].wrapping_sub(prev[0]) & mask;
            for x in 1..w {
                out[x] = cur[x].wrapping_sub(pred(cur[x - 1], prev[x], prev[x - 1])) & mask;
            }
        }
    }
    match filter {
        Filter::None => dst.copy_from_slice(src),
        Filter::Left => rows(src, dst, w, mask, |a, _, _| a),
        Filter::Up => rows(src, dst, w, mask, |_, b, _| b),
        Filter::Average => rows(src, dst, w, mask, |a, b, _| average(a, b)),
        Filter::Gradient => rows(src, dst, w, mask, gradient),
        Filter::Plane => rows(src, dst, w, mask, plane),
    }
}

/// The plane prediction a + b − c, wrapping (the caller masks to the depth).
#[inline(always)]
pub(super) fn plane(a: u16, b: u16, c: u16) -> u16 {
    a.wrapping_add(b).wrapping_sub(c)
}

/// Undoes [`filter_plane`] in place for every plane of a group (`n` values
/// each), in raster order: q = (d + prediction) mod 2^bits, the prediction
/// taken from already restored values. Two planes are walked in lockstep, and
/// the left neighbour stays in a register, so the serial dependency of each
/// plane's row does not set the pace alone.
pub(super) fn unfilter_planes(buf: &mut [u16], n: usize, w: usize, filter: Filter, mask: u16) {
    #[inline(always)]
    fn rows<const K: usize>(
        planes: [&mut [u16]; K],
        w: usize,
        mask: u16,
        pred: impl Fn(u16, u16, u16) -> u16,
    ) {
        let h = planes[0].len() / w;
        let mut planes = planes;
        for p in planes.iter_mut() {
            let mut left = p[0];
            for v in p[1..w].iter_mut() {
                left = v.wrapping_add(left) & mask;
                *v = left;
            }
        }
        for y in 1..h {
            let mut split: [(&[u16], &mut [u16]); K] = {
                let mut it = planes.iter_mut().map(|p| {
                    let (done, rest) = p.split_at_mut(y * w);
                    (&done[(y - 1) * w..], &mut rest[..w])
                });
                std::array::from_fn(|_| it.next().expect("K planes"))
            };
            let mut left = [0u16; K];
            for k in 0..K {
                let (prev, cur) = &mut split[k];
                cur[0] = cur[0].wrapping_add(prev[0]) & mask;
                left[k] = cur[0];
            }
            for x in 1..w {
                for k in 0..K {
                    let (prev, cur) = &mut split[k];
                    let v = cur[x].wrapping_add(pred(left[k], prev[x], prev[x - 1])) & mask;
                    cur[x] = v;
                    left[k] = v;
                }
            }
        }
    }
    #[inline(always)]
    fn pairs(buf: &mut [u16], n: usize, w: usize, mask: u16, pred: impl Fn(u16, u16, u16) -> u16 + Copy) {
        let mut chunks = buf.chunks_exact_mut(2 * n);
        for pair in &mut chunks {
            let (a, b) = pair.split_at_mut(n);
            rows::<2>([a, b], w, mask, pred);
        }
        let rest = chunks.into_remainder();
        if !rest.is_empty() {
            rows::<1>([rest], w, mask, pred);
        }
    }
    match filter {
        Filter::None => {}
        Filter::Left => pairs(buf, n, w, mask, |a, _, _| a),
        Filter::Up => {
            // no dependency along the row: a plain (vectorisable) add of the row above
            for plane in buf.chunks_exact_mut(n) {
                for x in 1..w {
                    plane[x] = plane[x].wrapping_add(plane[x - 1]) & mask;
                }
                for y in 1..n / w {
                    let (done, rest) = plane.split_at_mut(y * w);
                    for (v, up) in rest[..w].iter_mut().zip(&done[(y - 1) * w..]) {
                        *v = v.wrapping_add(*up) & mask;
                    }
                }
            }
        }
        Filter::Average => pairs(buf, n, w, mask, |a, b, _| average(a, b)),
        Filter::Gradient => pairs(buf, n, w, mask, gradient),
        Filter::Plane => pairs(buf, n, w, mask, plane),
    }
}

/// [`filter_plane`] over every plane (`n` values each) of a group.
pub(super) fn filter_group(src: &[u16], dst: &mut [u16], n: usize, w: usize, filter: Filter, mask: u16) {
    for (s, d) in src.chunks_exact(n).zip(dst.chunks_exact_mut(n)) {
        filter_plane(s, d, w, filter, mask);
    }
}

/// A stored code of one depth, for un-filtering at that depth: 8-bit groups
/// as `u8` (wrapping arithmetic mod 256 is the mask of 8 bits), 16-bit as
/// `u16` (mod 65536). The predictions are those of [`Filter`], computed
/// wide enough not to overflow.
pub(super) trait Sample: Copy + Default + Send + Sync + 'static {
    fn wrapping_add(self, other: Self) -> Self;
    fn average(a: Self, b: Self) -> Self;
    fn gradient(a: Self, b: Self, c: Self) -> Self;
}

impl Sample for u8 {
    #[inline(always)]
    fn wrapping_add(self, other: u8) -> u8 {
        u8::wrapping_add(self, other)
    }
    #[inline(always)]
    fn average(a: u8, b: u8) -> u8 {
        ((a as u16 + b as u16) >> 1) as u8
    }
    #[inline(always)]
    fn gradient(a: u8, b: u8, c: u8) -> u8 {
        // max-then-min is clamp for lo ≤ hi, without clamp's assertion; in
        // i32, measured ~15% faster than i16 (no partial-register work)
        let (a, b, c) = (a as i32, b as i32, c as i32);
        (a + b - c).max(a.min(b)).min(a.max(b)) as u8
    }
}

impl Sample for u16 {
    #[inline(always)]
    fn wrapping_add(self, other: u16) -> u16 {
        u16::wrapping_add(self, other)
    }
    #[inline(always)]
    fn average(a: u16, b: u16) -> u16 {
        average(a, b)
    }
    #[inline(always)]
    fn gradient(a: u16, b: u16, c: u16) -> u16 {
        let (lo, hi) = (a.min(b) as i32, a.max(b) as i32);
        (a as i32 + b as i32 - c as i32).max(lo).min(hi) as u16
    }
}

/// [`unfilter_planes`] at the natural width of the codes (`T`'s wrapping
/// arithmetic is the group's mask): every plane of the group (`n` codes each,
/// at most [`super::MAX_GROUP_PLANES`]) walked in lockstep, so the 3 or 6
/// independent left-neighbour chains hide each other's latency. Up needs no
/// lockstep (no dependency along a row: plain vectorised adds).
pub(super) fn unfilter_group<T: Sample>(buf: &mut [T], n: usize, w: usize, filter: Filter) {
    if n == 0 || w == 0 || buf.is_empty() {
        return;
    }
    let planes = buf.len() / n;
    match filter {
        Filter::None => {}
        Filter::Up => {
            for plane in buf.chunks_exact_mut(n) {
                let (first, rest) = plane.split_at_mut(w);
                prefix_row(first);
                let mut prev: &[T] = first;
                for cur in rest.chunks_exact_mut(w) {
                    for (v, &up) in cur.iter_mut().zip(prev) {
                        *v = v.wrapping_add(up);
                    }
                    prev = cur;
                }
            }
        }
        Filter::Left => running_planes(buf, n, w, false),
        Filter::Plane => running_planes(buf, n, w, true),
        Filter::Average => lockstep_planes(buf, planes, n, w, |a, b, _| T::average(a, b)),
        Filter::Gradient => lockstep_planes(buf, planes, n, w, T::gradient),
    }
}

/// Left's (`plane` false) and Plane's (`plane` true) inverse of every plane
/// (`n` codes each): row 0 a running sum from the left, then the other rows
/// [`ROWS`] at a time in lockstep ([`running_rows`]).
#[inline(always)]
fn running_planes<T: Sample>(buf: &mut [T], n: usize, w: usize, plane: bool) {
    let h = n / w;
    for p in buf.chunks_exact_mut(n) {
        prefix_row(&mut p[..w]);
        let mut y = 1;
        while y + ROWS <= h {
            running_rows::<T, ROWS>(p, w, y, plane);
            y += ROWS;
        }
        while y < h {
            running_rows::<T, 1>(p, w, y, plane);
            y += 1;
        }
    }
}

/// Rows un-filtered together by [`running_rows`]: 4 measured 1.3× as fast
/// as 2 and 1.9× as fast as one row at a time on a 258² 8-bit plane (a
/// standalone loop, 4.8 against 3.4 GB/s single-row for Plane).
const ROWS: usize = 4;

/// Rows y .. y + R of a plane of width `w` (y ≥ 1, row y − 1 done), texel by
/// texel across the R rows. Both inverses are a running sum along the row:
/// Left's is the codes themselves, started in column 0 from the code above
/// (column 0 predicts from above); Plane's (a + b − c is linear, so its
/// inverse is separable) is the running sum of the residuals plus the code
/// above. Each row's sum is a chain of one add per texel, independent of the
/// other rows' chains except through the code above, which the row before
/// has just produced: R chains hide each other's latency.
#[inline(always)]
fn running_rows<T: Sample, const R: usize>(plane: &mut [T], w: usize, y: usize, plane_mode: bool) {
    let (done, rest) = plane.split_at_mut(y * w);
    let prev = &done[(y - 1) * w..];
    let mut it = rest.chunks_exact_mut(w);
    let rows: [&mut [T]; R] = std::array::from_fn(|_| it.next().unwrap_or_default());
    if w == 0 || prev.len() != w || rows.iter().any(|r| r.len() != w) {
        return; // not reached: callers pass R whole rows below a done one
    }
    if plane_mode {
        let mut sum = [T::default(); R];
        for x in 0..w {
            let mut above = prev[x];
            for k in 0..R {
                sum[k] = sum[k].wrapping_add(rows[k][x]);
                above = sum[k].wrapping_add(above);
                rows[k][x] = above;
            }
        }
    } else {
        let mut sum = [T::default(); R];
        let mut above = prev[0];
        for k in 0..R {
            sum[k] = rows[k][0].wrapping_add(above);
            rows[k][0] = sum[k];
            above = sum[k];
        }
        for x in 1..w {
            for k in 0..R {
                sum[k] = sum[k].wrapping_add(rows[k][x]);
                rows[k][x] = sum[k];
            }
        }
    }
}

/// Row 0 of every filter but None: a running sum from the left.
#[inline(always)]
fn prefix_row<T: Sample>(row: &mut [T]) {
    let mut left = T::default();
    for v in row.iter_mut() {
        left = v.wrapping_add(left);
        *v = left;
    }
}

/// Dispatches on the number of planes to a lockstep walk of exactly that many.
#[inline(always)]
fn lockstep_planes<T: Sample>(
    buf: &mut [T],
    planes: usize,
    n: usize,
    w: usize,
    pred: impl Fn(T, T, T) -> T + Copy,
) {
    match planes {
        1 => lockstep::<T, 1>(buf, n, w, pred),
        2 => lockstep::<T, 2>(buf, n, w, pred),
        3 => lockstep::<T, 3>(buf, n, w, pred),
        4 => lockstep::<T, 4>(buf, n, w, pred),
        5 => lockstep::<T, 5>(buf, n, w, pred),
        6 => lockstep::<T, 6>(buf, n, w, pred),
        _ => {
            for plane in buf.chunks_exact_mut(n) {
                lockstep::<T, 1>(plane, n, w, pred);
            }
        }
    }
}

/// K planes of `n` codes, row by row, texel by texel across the K planes.
#[inline(always)]
fn lockstep<T: Sample, const K: usize>(buf: &mut [T], n: usize, w: usize, pred: impl Fn(T, T, T) -> T) {
    let h = n / w;
    let mut it = buf.chunks_exact_mut(n);
    let mut planes: [&mut [T]; K] = std::array::from_fn(|_| it.next().unwrap_or_default());
    if planes.iter().any(|p| p.len() != h * w) {
        return; // not reached: callers pass K planes of n = w · h codes
    }
    for p in planes.iter_mut() {
        prefix_row(&mut p[..w]);
    }
    for y in 1..h {
        let mut rows = planes.iter_mut().map(|p| {
            let (done, rest) = p.split_at_mut(y * w);
            (&done[(y - 1) * w..], &mut rest[..w])
        });
        let mut split: [(&[T], &mut [T]); K] = std::array::from_fn(|_| rows.next().unwrap_or_default());
        let mut left = [T::default(); K];
        let mut up_left = [T::default(); K];
        for k in 0..K {
            let (prev, cur) = &mut split[k];
            // column 0 from above
            let v = cur[0].wrapping_add(prev[0]);
            cur[0] = v;
            left[k] = v;
            up_left[k] = prev[0];
        }
        for x in 1..w {
            for k in 0..K {
                let (prev, cur) = &mut split[k];
                let up = prev[x];
                let v = cur[x].wrapping_add(pred(left[k], up, up_left[k]));
                cur[x] = v;
                left[k] = v;
                up_left[k] = up;
            }
        }
    }
}
