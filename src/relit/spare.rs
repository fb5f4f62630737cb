//! Spare core buffers, allocated and with every page already written, for
//! decodes of tiles never decoded before. Such a decode writes its core
//! (0.59 MB for an 8-bit 256² tile) into memory the process has never
//! touched while the decoded-tile cache is filling, and the kernel faults
//! its pages in one by one on the first write: about 0.24 ms of a 0.56 ms
//! decode on the serving machine (README "Serving"). Decoding into a spare
//! instead takes that cost off the request; the server makes the next spare
//! ([`SparePlanes::refill`]) once the response is computed, on another
//! thread. The spares are bounded by a byte budget of their own (the
//! server's `cache.spare_bytes`); a spare handed to a decode becomes that
//! core and is counted by the decoded-tile cache from then on.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Mutex;

use super::{CorePlanes, PlanesShape};

/// A byte-bounded set of spare core buffers of the shape decodes last asked
/// for. Shared between threads.
pub struct SparePlanes {
    budget: usize,
    spares: Mutex<Spares>,
    /// Set while one thread refills (one at a time).
    refilling: AtomicBool,
    /// Spares handed to decodes so far, and decodes that found none.
    taken: AtomicU64,
    missed: AtomicU64,
}

#[derive(Default)]
struct Spares {
    /// The shape the last decode asked for: what a refill makes.
    wanted: Option<PlanesShape>,
    ready: Vec<CorePlanes>,
    /// Bytes of `ready`, and of the spares a refill is making now.
    ready_bytes: usize,
    making_bytes: usize,
}

impl Spares {
    /// The shape of the next spare to make, reserved in the budget, if it fits.
    fn reserve(&mut self, budget: usize) -> Option<PlanesShape> {
        let shape = self.wanted?;
        if self.ready_bytes + self.making_bytes + shape.bytes() > budget {
            return None;
        }
        self.making_bytes += shape.bytes();
        Some(shape)
    }
}

impl SparePlanes {
    /// Spares of at most `budget` bytes in all (0: none are kept).
    pub fn new(budget: usize) -> SparePlanes {
        SparePlanes {
            budget,
            spares: Mutex::new(Spares::default()),
            refilling: AtomicBool::new(false),
            taken: AtomicU64::new(0),
            missed: AtomicU64::new(0),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Spares> {
        self.spares.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// A spare of `shape` when one is ready. Remembers the shape as the one
    /// to make next; spares of another shape are dropped.
    pub fn take(&self, shape: PlanesShape) -> Option<CorePlanes> {
        let mut s = self.lock();
        if s.wanted != Some(shape) {
            s.ready.retain(|p| PlanesShape::of(p) == shape);
            s.ready_bytes = s.ready.len() * shape.bytes();
            s.wanted = Some(shape);
        }
        let Some(spare) = s.ready.pop() else {
            self.missed.fetch_add(1, Ordering::Relaxed);
            return None;
        };
        s.ready_bytes -= shape.bytes();
        self.taken.fetch_add(1, Ordering::Relaxed);
        Some(spare)
    }

    /// Whether [`SparePlanes::refill`] would make a spare now.
    pub fn wants_refill(&self) -> bool {
        let s = self.lock();
        s.wanted
            .is_some_and(|shape| s.ready_bytes + s.making_bytes + shape.bytes() <= self.budget)
    }

    /// Makes spares of the wanted shape until the budget is full (returns
    /// how many). Runs on the caller's thread, off any request's path; a
    /// call while another thread refills returns 0 at once.
    pub fn refill(&self) -> usize {
        let mut made = 0;
        while self.wants_refill() {
            if self.refilling.swap(true, Ordering::AcqRel) {
                break;
            }
            loop {
                let Some(shape) = self.lock().reserve(self.budget) else {
                    break;
                };
                let spare = touched(shape);
                let mut s = self.lock();
                s.making_bytes -= shape.bytes();
                if s.wanted == Some(shape) {
                    s.ready_bytes += shape.bytes();
                    s.ready.push(spare);
                    made += 1;
                }
            }
            self.refilling.store(false, Ordering::Release);
            // a take between the last reserve and the store above is served
            // by the next turn of this loop
        }
        made
    }

    /// (spares ready, bytes held by them and by those being made).
    pub fn usage(&self) -> (usize, usize) {
        let s = self.lock();
        (s.ready.len(), s.ready_bytes + s.making_bytes)
    }

    /// Spares handed to decodes since start (a metric; tests count them).
    pub fn taken(&self) -> u64 {
        self.taken.load(Ordering::Relaxed)
    }

    /// Decodes that found no spare since start.
    pub fn missed(&self) -> u64 {
        self.missed.load(Ordering::Relaxed)
    }

    /// The byte budget.
    pub fn budget(&self) -> usize {
        self.budget
    }
}

/// New zeroed planes of `shape` with one byte of every page written: the
/// kernel maps them now rather than on the decode's first writes. (The
/// stores go through `black_box`, or the compiler would drop them as
/// writing zeros to memory that is already zero.)
fn touched(shape: PlanesShape) -> CorePlanes {
    const PAGE: usize = 4096;
    let mut planes = shape.zeroed();
    match &mut planes {
        CorePlanes::U8(v) => (0..v.len())
            .step_by(PAGE)
            .for_each(|i| v[i] = std::hint::black_box(0)),
        CorePlanes::U16(v) => (0..v.len())
            .step_by(PAGE / 2)
            .for_each(|i| v[i] = std::hint::black_box(0)),
    }
    planes
}

#[cfg(test)]
mod tests {
    use super::*;

    const SHAPE: PlanesShape = PlanesShape {
        eight_bit: true,
        len: 9 * 100,
    };

    #[test]
    fn spares_fill_the_budget_and_follow_the_wanted_shape() {
        let spares = SparePlanes::new(2_000);
        // nothing is made before a decode asked for a shape
        assert_eq!(spares.refill(), 0);
        assert_eq!(spares.take(SHAPE), None);
        // two 900-byte spares fit in 2 000 bytes, a third does not
        assert_eq!(spares.refill(), 2);
        assert_eq!(spares.usage(), (2, 1_800));
        assert_eq!(spares.refill(), 0);
        let spare = spares.take(SHAPE).unwrap();
        assert_eq!(PlanesShape::of(&spare), SHAPE);
        assert_eq!(spare, CorePlanes::U8(vec![0; 900]));
        assert_eq!(spares.taken(), 1);
        assert_eq!(spares.usage(), (1, 900));
        // a 16-bit shape now: the 8-bit spare goes; one 1 800-byte spare fits
        let wide = PlanesShape {
            eight_bit: false,
            len: 900,
        };
        assert_eq!(spares.take(wide), None);
        assert_eq!(spares.usage(), (0, 0));
        assert_eq!(spares.refill(), 1);
        assert_eq!(spares.take(wide), Some(CorePlanes::U16(vec![0; 900])));
        assert!(!SparePlanes::new(0).wants_refill());
    }

    #[test]
    fn a_zero_budget_keeps_no_spares() {
        let spares = SparePlanes::new(0);
        assert_eq!(spares.take(SHAPE), None);
        assert_eq!(spares.refill(), 0);
        assert_eq!(spares.usage(), (0, 0));
    }
}
