//! Everything after the solve streamed (archive::StreamWriter,
//! pipeline::fit_capture_streamed): the version-2 archive written as the
//! rows arrive is the same to the byte as `write_per_tile` of the whole
//! pyramid (`pyramid::build` of the whole maps, the normals' `normal_mips`),
//! for odd sizes (not multiples of the tile or band height), 1-row and
//! 1-column textures, with and without normals and residual, any row chunks.

use std::io::Read;
use std::path::Path;

use relume::archive::{self, build_manifest, ManifestInput, StreamWriter, TileRanges, WriteOptions};
use relume::capture::{Capture, CaptureLimits};
use relume::model::fit::normal_mips;
use relume::model::{Bits, CaptureNormals, FloatMaps, LightDir, PlaneQuant, QuantParams, ValueSpace};
use relume::pipeline::{self, FitOptions, NoProgress};
use relume::pyramid::{self, MipFilter};
use relume::synth::{default_lights, Scene, SceneData};

fn file_bytes(mut f: std::fs::File) -> Vec<u8> {
    use std::io::Seek;
    f.rewind().unwrap();
    let mut v = Vec::new();
    f.read_to_end(&mut v).unwrap();
    v
}

/// Deterministic values in [lo, hi): a xorshift.
struct Rng(u32);

impl Rng {
    fn next(&mut self, lo: f32, hi: f32) -> f32 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 17;
        self.0 ^= self.0 << 5;
        lo + (hi - lo) * (self.0 as f32 / u32::MAX as f32)
    }
}

/// Level-0 maps with smooth and noisy parts (so tiles get different ranges),
/// a flat black corner (constant and absent planes), a residual and normals.
fn texture(w: u32, h: u32, seed: u32) -> (FloatMaps, Vec<f32>, CaptureNormals) {
    let mut rng = Rng(seed);
    let n = (w * h) as usize;
    let mut maps = FloatMaps::zeros(w, h);
    let mut residual = vec![0f32; n];
    let mut normals = CaptureNormals {
        width: w,
        height: h,
        normals: vec![[0.0, 0.0, 1.0]; n],
        albedo: vec![0.0; n],
        confidence: vec![0.0; n],
        fallbacks: 0,
    };
    for y in 0..h as usize {
        for x in 0..w as usize {
            let t = y * w as usize + x;
            if x < 5 && y < 5 {
                continue; // black: every plane 0 in a tile of its own at tile size 5
            }
            let s = (x as f32 * 0.13).sin() * (y as f32 * 0.07).cos();
            for c in 0..3 {
                maps.color[t * 3 + c] = (0.5 + 0.4 * s + rng.next(-0.05, 0.05)).clamp(0.0, 1.0);
            }
            for j in 0..6 {
                maps.coef[t * 6 + j] = s * (j as f32 - 2.5) + rng.next(-0.2, 0.2);
            }
            residual[t] = rng.next(0.0, 3.0);
            let (nx, ny) = (0.5 * s, rng.next(-0.4, 0.4));
            let nz = (1.0 - nx * nx - ny * ny).sqrt();
            normals.normals[t] = [nx, ny, nz];
            normals.albedo[t] = rng.next(0.0, 1.0);
            normals.confidence[t] = rng.next(0.0, 1.0);
        }
    }
    (maps, residual, normals)
}

fn manifest(
    w: u32,
    h: u32,
    wopts: &WriteOptions,
    filter: MipFilter,
    residual: bool,
    normals: bool,
) -> archive::Manifest {
    let mut m = build_manifest(ManifestInput {
        width: w,
        height: h,
        tile_size: wopts.tile_size,
        border: wopts.border,
        value_space: ValueSpace::Encoded,
        quant: QuantParams::fit(std::iter::empty(), Bits::B8),
        residual: residual.then(|| PlaneQuant::for_range(0.0, 0.0, Bits::B8)),
        lights: vec![LightDir::new(0.0, 0.0, 1.0).unwrap()],
        fit: None,
        title: Some("stream".into()),
        source_sha256: None,
        mip_filter: filter,
    })
    .unwrap();
    if normals {
        m.add_normal_planes().unwrap();
    }
    m.into_per_tile(Bits::B8)
}

/// The archive of the whole pyramid, by `write_per_tile`.
fn whole_archive(
    level0: &FloatMaps,
    residual: Option<&[f32]>,
    normals: Option<&CaptureNormals>,
    wopts: &WriteOptions,
    filter: MipFilter,
) -> Vec<u8> {
    let pyr = pyramid::build(level0, residual.unwrap_or(&[]), filter);
    let normal_levels: Vec<CaptureNormals> = match normals {
        Some(n) => std::iter::once(n.clone()).chain(normal_mips(n)).collect(),
        None => Vec::new(),
    };
    let m = manifest(
        level0.width,
        level0.height,
        wopts,
        filter,
        residual.is_some(),
        normals.is_some(),
    );
    let mut f = tempfile::tempfile().unwrap();
    archive::write_per_tile(
        &mut f,
        &m,
        &pyr.levels,
        &pyr.residual,
        &normal_levels,
        wopts,
        &TileRanges::uniform(Bits::B8),
    )
    .unwrap();
    file_bytes(f)
}

/// Rows `[y0, y0 + rows)` of the level-0 data.
fn rows_of(
    maps: &FloatMaps,
    residual: &[f32],
    normals: &CaptureNormals,
    y0: u32,
    rows: u32,
) -> (FloatMaps, Vec<f32>, CaptureNormals) {
    let w = maps.width as usize;
    let (a, b) = (y0 as usize * w, (y0 + rows) as usize * w);
    (
        FloatMaps {
            width: maps.width,
            height: rows,
            color: maps.color[a * 3..b * 3].to_vec(),
            coef: maps.coef[a * 6..b * 6].to_vec(),
        },
        residual[a..b].to_vec(),
        CaptureNormals {
            width: maps.width,
            height: rows,
            normals: normals.normals[a..b].to_vec(),
            albedo: normals.albedo[a..b].to_vec(),
            confidence: normals.confidence[a..b].to_vec(),
            fallbacks: 0,
        },
    )
}

/// The archive written by a [`StreamWriter`] fed the rows in chunks of
/// `chunks` rows (cycled).
fn streamed_archive(
    level0: &FloatMaps,
    residual: Option<&[f32]>,
    normals: Option<&CaptureNormals>,
    wopts: &WriteOptions,
    filter: MipFilter,
    chunks: &[u32],
) -> Vec<u8> {
    let (w, h) = (level0.width, level0.height);
    let ranges = TileRanges::uniform(Bits::B8);
    let mut writer = StreamWriter::new(
        w,
        h,
        wopts,
        filter,
        residual.is_some(),
        normals.is_some(),
        Bits::B8,
        &ranges,
    )
    .unwrap();
    let empty = CaptureNormals {
        width: w,
        height: h,
        normals: vec![[0.0, 0.0, 1.0]; (w * h) as usize],
        albedo: vec![0.0; (w * h) as usize],
        confidence: vec![0.0; (w * h) as usize],
        fallbacks: 0,
    };
    let zero = vec![0f32; (w * h) as usize];
    let mut y = 0;
    let mut phases = Vec::new();
    for &c in chunks.iter().cycle() {
        if y == h {
            break;
        }
        let rows = c.min(h - y);
        let (m, r, n) = rows_of(
            level0,
            residual.unwrap_or(&zero),
            normals.unwrap_or(&empty),
            y,
            rows,
        );
        writer
            .push_rows(
                &m,
                if residual.is_some() { &r } else { &[] },
                normals.is_some().then_some(&n),
                &mut |p| phases.push(p),
            )
            .unwrap();
        y += rows;
        assert_eq!(writer.rows_done(), y);
    }
    assert!(phases.contains(&"write"));
    let m = manifest(w, h, wopts, filter, residual.is_some(), normals.is_some());
    let mut f = tempfile::tempfile().unwrap();
    let stats = writer.finish(&mut f, &m).unwrap();
    let bytes = file_bytes(f);
    assert_eq!(stats.bytes, bytes.len() as u64);
    bytes
}

#[test]
fn streamed_archive_is_the_whole_pyramids_to_the_byte() {
    // (width, height, tile size, border, row chunks)
    let cases: [(u32, u32, u32, u32, &[u32]); 7] = [
        (67, 45, 16, 1, &[8]),
        (67, 45, 20, 2, &[3, 5, 1]),
        (37, 29, 5, 1, &[1]),
        (41, 1, 16, 1, &[1]),
        (1, 33, 16, 1, &[8, 3]),
        (1, 1, 16, 1, &[1]),
        (130, 9, 32, 0, &[2, 7]),
    ];
    for (i, (w, h, ts, border, chunks)) in cases.into_iter().enumerate() {
        let (maps, residual, normals) = texture(w, h, 0x1234_5678 + i as u32);
        let wopts = WriteOptions {
            tile_size: ts,
            border,
            zstd_level: 1,
        };
        for filter in [MipFilter::Refactor, MipFilter::Naive] {
            for (with_r, with_n) in [(true, true), (true, false), (false, true), (false, false)] {
                let r = with_r.then_some(residual.as_slice());
                let n = with_n.then_some(&normals);
                let whole = whole_archive(&maps, r, n, &wopts, filter);
                let streamed = streamed_archive(&maps, r, n, &wopts, filter, chunks);
                assert!(
                    whole == streamed,
                    "{w}×{h} tiles {ts} border {border} {filter} residual {with_r} normals {with_n}: {} vs {} bytes",
                    whole.len(),
                    streamed.len()
                );
            }
        }
    }
}

#[test]
fn the_stream_writer_refuses_rows_that_do_not_fit() {
    let wopts = WriteOptions {
        tile_size: 16,
        border: 1,
        zstd_level: 1,
    };
    let ranges = TileRanges::uniform(Bits::B8);
    let new =
        || StreamWriter::new(10, 4, &wopts, MipFilter::Refactor, true, false, Bits::B8, &ranges).unwrap();
    let rows = |w: u32, h: u32| FloatMaps::zeros(w, h);
    let err = |e: archive::ArchiveError| e.to_string();
    // another width, too many rows, a residual missing, normals not asked for
    let mut w = new();
    assert_eq!(
        err(w
            .push_rows(&rows(9, 2), &[0.0; 18], None, &mut |_| {})
            .unwrap_err()),
        "cannot write texture archive: 9×2 rows after 0 of a 10×4 texture"
    );
    assert_eq!(
        err(w
            .push_rows(&rows(10, 5), &[0.0; 50], None, &mut |_| {})
            .unwrap_err()),
        "cannot write texture archive: 10×5 rows after 0 of a 10×4 texture"
    );
    assert_eq!(
        err(w.push_rows(&rows(10, 2), &[], None, &mut |_| {}).unwrap_err()),
        "cannot write texture archive: 0 residual values for 20 texels (the writer stores a residual)"
    );
    let n = CaptureNormals {
        width: 10,
        height: 2,
        normals: vec![[0.0, 0.0, 1.0]; 20],
        albedo: vec![0.0; 20],
        confidence: vec![0.0; 20],
        fallbacks: 0,
    };
    assert_eq!(
        err(w
            .push_rows(&rows(10, 2), &[0.0; 20], Some(&n), &mut |_| {})
            .unwrap_err()),
        "cannot write texture archive: the rows' normals do not match 20 texels of a writer without normals"
    );
    // half the rows, then finish: the texture is not complete
    w.push_rows(&rows(10, 2), &[0.0; 20], None, &mut |_| {}).unwrap();
    let m = manifest(10, 4, &wopts, MipFilter::Refactor, true, false);
    let mut f = tempfile::tempfile().unwrap();
    assert_eq!(
        err(w.finish(&mut f, &m).unwrap_err()),
        "cannot write texture archive: level 0 has 2 of its 4 rows: the texture is not complete"
    );
    // complete, but a manifest of another size or without the residual
    for (other, problem) in [
        (
            manifest(10, 5, &wopts, MipFilter::Refactor, true, false),
            "the manifest's levels differ from the writer's",
        ),
        (
            manifest(10, 4, &wopts, MipFilter::Refactor, false, false),
            "the manifest's residual and normal planes differ from the writer's",
        ),
    ] {
        let mut w = new();
        w.push_rows(&rows(10, 4), &[0.0; 40], None, &mut |_| {}).unwrap();
        assert_eq!(
            err(w.finish(&mut f, &other).unwrap_err()),
            format!("cannot write texture archive: {problem}")
        );
    }
    assert_eq!(
        err(
            StreamWriter::new(0, 4, &wopts, MipFilter::Refactor, true, false, Bits::B8, &ranges)
                .err()
                .unwrap()
        ),
        "cannot write texture archive: texture size 0×4 (each side must be 1 to 2^31)"
    );
}

/// Writes a `w`×`h` capture of the bump scene under the 40 default lights
/// (8-bit PNG), with an ambient photo when asked.
fn write_capture(dir: &Path, w: u32, h: u32, ambient: bool) {
    std::fs::create_dir_all(dir).unwrap();
    let scene = SceneData::new(Scene::Bumps, w, h, 3);
    let lights = default_lights();
    let mut lp = format!("{}\n", lights.len());
    let save = |name: &str, v: &[f32]| {
        let px = v
            .iter()
            .map(|&x| (x.clamp(0.0, 1.0) * 255.0).round() as u8)
            .collect();
        image::RgbImage::from_raw(w, h, px)
            .unwrap()
            .save_with_format(dir.join(name), image::ImageFormat::Png)
            .unwrap();
    };
    for (i, l) in lights.iter().enumerate() {
        let name = format!("p{i:02}.png");
        lp.push_str(&format!("{name} {} {} {}\n", l.x, l.y, l.z));
        save(&name, &scene.render(l));
    }
    std::fs::write(dir.join("lights.lp"), lp).unwrap();
    if ambient {
        save("ambient.png", &scene.render_ambient());
    }
}

#[test]
fn streamed_fit_writes_the_whole_fits_per_tile_archive_to_the_byte() {
    let tmp = tempfile::tempdir().unwrap();
    // (name, width, height, ambient, tile size)
    let cases: [(&str, u32, u32, bool, u32); 4] = [
        ("67x45_ambient", 67, 45, true, 20),
        ("37x29", 37, 29, false, 16),
        ("one_row_41x1", 41, 1, false, 16),
        ("one_column_1x33", 1, 33, false, 16),
    ];
    for (name, w, h, ambient, tile_size) in cases {
        let dir = tmp.path().join(name);
        write_capture(&dir, w, h, ambient);
        let cap = Capture::open(&dir, &CaptureLimits::default()).unwrap();
        for normals in [true, false] {
            let opts = FitOptions {
                normals,
                band_bytes: 1, // bands of 8 rows: several per tile row, not aligned with it
                tile_size,
                per_tile: true,
                ..FitOptions::default()
            };
            let ranges = TileRanges::uniform(opts.bits);
            let mut a = tempfile::tempfile().unwrap();
            let (ma, ra, sa, _) =
                pipeline::fit_capture_streamed(&cap, &opts, &ranges, &NoProgress, &mut a).unwrap();
            let mut b = tempfile::tempfile().unwrap();
            let (mb, rb, sb) =
                pipeline::fit_capture_per_tile_whole(&cap, &opts, &ranges, &NoProgress, &mut b).unwrap();
            assert_eq!(ma, mb, "{name}, normals {normals}");
            assert_eq!(
                serde_json::to_string(&ra).unwrap(),
                serde_json::to_string(&rb).unwrap()
            );
            assert_eq!(sa, sb);
            assert_eq!(ma.has_normals(), normals, "{name}");
            assert_eq!(ma.version, archive::FORMAT_VERSION_2);
            assert!(file_bytes(a) == file_bytes(b), "{name}, normals {normals}");
        }
    }
}

#[test]
fn fit_to_archive_streamed_writes_the_whole_fits_per_tile_archive() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("cap");
    write_capture(&dir, 45, 38, false);
    let opts = FitOptions {
        per_tile: true,
        ..FitOptions::default()
    };
    let mut out = Vec::new();
    let (_, report) = pipeline::fit_to_archive_streamed(
        &dir,
        &opts,
        &TileRanges::uniform(opts.bits),
        &NoProgress,
        &mut out,
    )
    .unwrap();
    let cap = Capture::open(&dir, &CaptureLimits::default()).unwrap();
    let mut whole = tempfile::tempfile().unwrap();
    let (_, whole_report, _) = pipeline::fit_capture_per_tile_whole(
        &cap,
        &opts,
        &TileRanges::uniform(opts.bits),
        &NoProgress,
        &mut whole,
    )
    .unwrap();
    assert_eq!((report.width, report.height), (45, 38));
    assert_eq!(report.training_rmse, whole_report.training_rmse);
    assert!(out == file_bytes(whole));
    // and it reads back: a version-2 archive with the fit's groups
    let index = archive::open(&out).unwrap();
    assert_eq!(index.manifest.version, archive::FORMAT_VERSION_2);
    assert!(index.manifest.has_normals());
}

#[test]
fn relume_fit_per_tile_writes_the_streamed_archive() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("cap");
    write_capture(&dir, 29, 17, false);
    let out = tmp.path().join("t.relume");
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_relume"))
        .arg("fit")
        .arg(&dir)
        .arg("-o")
        .arg(&out)
        .args(["--per-tile", "--tile", "16"])
        .output()
        .unwrap();
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    let opts = FitOptions {
        tile_size: 16,
        per_tile: true,
        ..FitOptions::default()
    };
    let mut want = Vec::new();
    pipeline::fit_to_archive_streamed(
        &dir,
        &opts,
        &TileRanges::uniform(opts.bits),
        &NoProgress,
        &mut want,
    )
    .unwrap();
    assert!(std::fs::read(&out).unwrap() == want);
    // with --lossless instead: version 1, as before
    let v1 = tmp.path().join("v1.relume");
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_relume"))
        .arg("fit")
        .arg("--lossless")
        .arg(&dir)
        .arg("-o")
        .arg(&v1)
        .output()
        .unwrap();
    assert!(status.status.success());
    let index = archive::open(&std::fs::read(&v1).unwrap()).unwrap();
    assert_eq!(index.manifest.version, archive::FORMAT_VERSION);
}
