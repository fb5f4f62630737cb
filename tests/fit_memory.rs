//! The band-streamed fit's memory, counted by this test binary's global
//! allocator: besides the output maps, what the fit allocates does not grow
//! with the photo count beyond each photo's reader state, and nothing
//! photo-sized is held per photo (PNG photos: libjpeg's C allocations would
//! not be counted).

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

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

const W: u32 = 512;
const H: u32 = 384;

fn write_capture(dir: &Path, lights: usize) {
    std::fs::create_dir_all(dir).unwrap();
    let scene = SceneData::new(Scene::Bumps, W, H, 5);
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
        image::RgbImage::from_raw(W, H, px)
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
