//! The band-streamed fit's memory, counted by this test binary's global
//! allocator: besides the output maps, what the fit allocates does not grow
//! with the photo count beyond each photo's reader state, and nothing
//! photo-sized is held per photo (PNG photos: libjpeg's C allocations would
//! not be counted); with everything after the solve streamed too (the
//! version-2 fit), the whole fit and archive write stays within 64 MB plus
//! 12 bytes per texel, where the whole-image path does not. The tests take
//! turns ([`SERIAL`]): the counts are the process's.

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use relume::capture::{Capture, CaptureLimits};
use relume::pipeline::{self, FitOptions, NoProgress};
use relume::synth::{spread_lights, Scene, SceneData};

/// The system allocator, counting the bytes alive and their peak.
struct Counting;

static ALIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: forwarded unchanged to the system allocator.
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            let now = ALIVE.fetch_add(layout.size(), Ordering::Relaxed) + layout.size();
            PEAK.fetch_max(now, Ordering::Relaxed);
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` was allocated by `alloc` above with this layout.
        unsafe { System.dealloc(ptr, layout) };
        ALIVE.fetch_sub(layout.size(), Ordering::Relaxed);
    }
}

#[global_allocator]
static COUNTING: Counting = Counting;

/// One test measures at a time: the allocator's counts are the process's.
static SERIAL: Mutex<()> = Mutex::new(());

const W: u32 = 512;
const H: u32 = 384;

fn write_capture(dir: &Path, lights: usize) {
    write_capture_sized(dir, lights, W, H);
}

fn write_capture_sized(dir: &Path, lights: usize, w: u32, h: u32) {
    std::fs::create_dir_all(dir).unwrap();
    let scene = SceneData::new(Scene::Bumps, w, h, 5);
    let ls = spread_lights(lights);
    let mut lp = format!("{lights}\n");
    for (i, l) in ls.iter().enumerate() {
        let name = format!("p{i:03}.png");
        lp.push_str(&format!("{name} {} {} {}\n", l.x, l.y, l.z));
        let v = scene.render(l);
        let px: Vec<u8> = v
            .iter()
            .map(|&x| (x.clamp(0.0, 1.0) * 255.0).round() as u8)
            .collect();
        image::RgbImage::from_raw(w, h, px)
            .unwrap()
            .save_with_format(dir.join(&name), image::ImageFormat::Png)
            .unwrap();
    }
    std::fs::write(dir.join("lights.lp"), lp).unwrap();
}

/// Peak bytes allocated during the fit of `dir`, above what was alive before.
fn fit_peak(dir: &Path, opts: &FitOptions) -> usize {
    let cap = Capture::open(dir, &CaptureLimits::default()).unwrap();
    let before = ALIVE.load(Ordering::Relaxed);
    PEAK.store(before, Ordering::Relaxed);
    let r = pipeline::fit_maps(&cap, opts, &NoProgress).unwrap();
    let peak = PEAK.load(Ordering::Relaxed) - before;
    assert!(r.normals.is_some());
    drop(r);
    peak
}

#[test]
fn the_decode_side_does_not_grow_with_the_photo_count() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = tempfile::tempdir().unwrap();
    let opts = FitOptions {
        band_bytes: 4 << 20,
        ..FitOptions::default()
    };
    let texels = (W * H) as usize;
    let photo = texels * 3;
    // the result: colour + coefficients (36 B), residual (4 B), normals,
    // albedo and confidence (20 B) per texel; per-light samples at most 2²¹ floats
    let outputs = texels * 60 + (relume::model::fit::SAMPLE_VALUES * 4);
    let mut peaks = Vec::new();
    for lights in [20, 80] {
        let dir = tmp.path().join(format!("c{lights}"));
        write_capture(&dir, lights);
        let peak = fit_peak(&dir, &opts);
        eprintln!(
            "{lights} photos of {W}×{H}: fit peak {:.1} MB above idle ({:.1} MB of outputs, {:.1} MB per photo decoded)",
            peak as f64 / 1e6,
            outputs as f64 / 1e6,
            photo as f64 / 1e6
        );
        peaks.push(peak);
    }
    // 60 more photos: less than one decoded photo's bytes each (each reader
    // holds its decoder's state and a 16 KiB read buffer, no photo). Measured:
    // 20.4 MB for 60 photos, 0.34 MB each, the PNG readers' inflate and row
    // state (to be cut: the bound it proves is per photo, not per texel).
    let growth = peaks[1].saturating_sub(peaks[0]);
    assert!(growth / 60 < photo, "60 more photos took {growth} bytes more");
    // the band (photo rows, its accumulators and sums) within 3 band
    // budgets, plus each photo's reader state (measured 0.34 MB, bound 0.4)
    for (peak, lights) in peaks.iter().zip([20, 80]) {
        assert!(*peak < outputs + 3 * opts.band_bytes + lights * 400_000, "{peak}");
    }
}

/// The side of the memory test's square capture (2048, about 12 s here;
/// `RELUME_FIT_MEMORY_SIDE=4096` for the size, about 50 s) and its
/// photo count.
fn big_side() -> u32 {
    std::env::var("RELUME_FIT_MEMORY_SIDE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2048)
}
const BIG_LIGHTS: usize = 12;

/// Peak bytes allocated while `fit` runs, above what was alive before.
fn peak_of<T>(fit: impl FnOnce() -> T) -> (usize, T) {
    let before = ALIVE.load(Ordering::Relaxed);
    PEAK.store(before, Ordering::Relaxed);
    let r = fit();
    (PEAK.load(Ordering::Relaxed) - before, r)
}

#[test]
fn the_streamed_fit_stays_within_64_mb_and_12_bytes_per_texel() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("big");
    let big = big_side();
    write_capture_sized(&dir, BIG_LIGHTS, big, big);
    let cap = Capture::open(&dir, &CaptureLimits::default()).unwrap();
    let opts = FitOptions {
        per_tile: true,
        ..FitOptions::default()
    };
    let ranges = relume::archive::TileRanges::uniform(opts.bits);
    let texels = big as usize * big as usize;
    let bound = (64 << 20) + 12 * texels;
    let mut streamed_file = tempfile::tempfile().unwrap();
    let (streamed, s) = peak_of(|| {
        pipeline::fit_capture_streamed(&cap, &opts, &ranges, &NoProgress, &mut streamed_file).unwrap()
    });
    let mut whole_file = tempfile::tempfile().unwrap();
    let (whole, w) = peak_of(|| {
        pipeline::fit_capture_per_tile_whole(&cap, &opts, &ranges, &NoProgress, &mut whole_file).unwrap()
    });
    eprintln!(
        "{big}² × {BIG_LIGHTS} photos: streamed fit peak {:.1} MB, whole-image {:.1} MB, bound {:.1} MB; archive {:.1} MB",
        streamed as f64 / 1e6,
        whole as f64 / 1e6,
        bound as f64 / 1e6,
        s.2.bytes as f64 / 1e6
    );
    assert!(s.0.has_normals());
    // the same archive either way (tests/fit_stream.rs checks it to the byte)
    assert_eq!(s.2, w.2);
    assert!(streamed <= bound, "streamed: {streamed} bytes > {bound}");
    assert!(whole > bound, "whole-image: {whole} bytes ≤ {bound}");
}
