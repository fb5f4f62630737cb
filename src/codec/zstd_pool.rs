//! Per-thread zstd compression contexts, one per setting (level, checksum),
//! reused from call to call. A context allocates and clears its match
//! tables when it is built (about 0.8 MB at level 3, several MB at the
//! archives' final level 13), and the archive writers and the model
//! ladder's byte estimate compress thousands of small blocks: building a
//! context per block cost more than some of the compressions. zstd's output
//! depends only on its parameters and its input, so a reused context writes
//! the same bytes as a new one (the archive tests compare bytes).
//!
//! The trade-off: each thread that compressed keeps its contexts (their
//! tables sized for the largest block it compressed at that level) for as
//! long as it lives.

use std::cell::RefCell;

thread_local! {
    static POOL: RefCell<Vec<((i32, bool), zstd::bulk::Compressor<'static>)>> =
        const { RefCell::new(Vec::new()) };
}

/// `data` as one zstd frame at `level`, carrying a checksum of its content
/// (4 bytes) when `checksum` is set.
pub fn compress(data: &[u8], level: i32, checksum: bool) -> std::io::Result<Vec<u8>> {
    POOL.with(|cell| {
        let mut pool = cell.borrow_mut();
        let key = (level, checksum);
        let at = match pool.iter().position(|(k, _)| *k == key) {
            Some(at) => at,
            None => {
                let mut c = zstd::bulk::Compressor::new(level)?;
                c.include_checksum(checksum)?;
                pool.push((key, c));
                pool.len() - 1
            }
        };
        pool[at].1.compress(data)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pooled context writes the bytes a new context writes, whatever it
    /// compressed before, at every setting used.
    #[test]
    fn reused_contexts_write_what_new_ones_write() {
        let inputs: Vec<Vec<u8>> = (0..6u32)
            .map(|i| {
                (0..(1000 + 70_000 * i))
                    .map(|j| ((j * (i + 3)) % 251) as u8 ^ (j / 97) as u8)
                    .collect()
            })
            .collect();
        for level in [1, 3, 13] {
            for checksum in [false, true] {
                for data in inputs.iter().chain(inputs.iter().rev()) {
                    let mut fresh = zstd::bulk::Compressor::new(level).unwrap();
                    fresh.include_checksum(checksum).unwrap();
                    assert_eq!(
                        compress(data, level, checksum).unwrap(),
                        fresh.compress(data).unwrap()
                    );
                }
            }
        }
    }
}
