//! A tiny deterministic generator (SplitMix64) for the scenes and light sets.
//!
//! Written out here rather than taken from `rand` because synthetic captures must
//! be byte-identical for a seed across builds and crate versions, and `rand`
//! does not promise a stable `SmallRng` stream.

/// SplitMix64 (Steele, Lea & Flood 2014): one 64-bit state, full period.
#[derive(Clone, Debug)]
pub(crate) struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    #[cfg(test)]
    pub(crate) fn new(seed: u64) -> Self {
        SplitMix64 { state: seed }
    }

    /// A generator for one item of a keyed family (e.g. one grid cell): the key
    /// words are mixed into the seed so neighbouring keys give unrelated streams.
    pub(crate) fn keyed(seed: u64, keys: &[u64]) -> Self {
        let mut state = mix(seed ^ 0x5851_F42D_4C95_7F2D);
        for &k in keys {
            state = mix(state ^ k.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        }
        SplitMix64 { state }
    }

    pub(crate) fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        mix(self.state)
    }

    /// Uniform in [0, 1) with 53 random bits.
    pub(crate) fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi).
    pub(crate) fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }
}

/// The SplitMix64 output function (a bijective 64-bit mixer).
fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_the_reference_splitmix64_stream() {
        // First outputs of the reference C implementation for seed 1234567.
        let mut r = SplitMix64::new(1234567);
        assert_eq!(r.next_u64(), 6457827717110365317);
        assert_eq!(r.next_u64(), 3203168211198807973);
    }

    #[test]
    fn unit_is_in_range_and_keyed_streams_differ() {
        let mut r = SplitMix64::new(7);
        for _ in 0..1000 {
            let u = r.unit();
            assert!((0.0..1.0).contains(&u));
        }
        let a = SplitMix64::keyed(7, &[1, 2]).next_u64();
        let b = SplitMix64::keyed(7, &[2, 1]).next_u64();
        let c = SplitMix64::keyed(7, &[1, 2]).next_u64();
        assert_ne!(a, b);
        assert_eq!(a, c);
    }
}
