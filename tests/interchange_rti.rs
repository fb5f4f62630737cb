//! HSH `.rti` import: synthetic files written byte by byte from the format
//! description (docs/INTERCHANGE.md §4), the HSH evaluated here from the
//! basis formulas, compared with the imported biquadratic; bad files refused
//! by name, with no output.

use std::path::Path;
use std::process::Command;

use rand::{Rng, SeedableRng};
use relume::interchange::rti::{self, RtiError};
use relume::model::LightDir;

/// The HSH basis written out from the formulas (RTIViewer's normalisation),
/// independent of relume's copy.
fn hsh(terms: usize, x: f64, y: f64, z: f64) -> Vec<f64> {
    use std::f64::consts::PI;
    let t = z.acos();
    let p = y.atan2(x);
    let c = t.cos();
    let r = (c - c * c).sqrt();
    let mut v = vec![
        1.0 / (2.0 * PI).sqrt(),
        (6.0 / PI).sqrt() * p.cos() * r,
        (3.0 / (2.0 * PI)).sqrt() * (2.0 * c - 1.0),
        (6.0 / PI).sqrt() * p.sin() * r,
    ];
    if terms >= 9 {
        v.extend([
            (30.0 / PI).sqrt() * (2.0 * p).cos() * (c * c - c),
            (30.0 / PI).sqrt() * p.cos() * (2.0 * c - 1.0) * r,
            (5.0 / (2.0 * PI)).sqrt() * (1.0 - 6.0 * c + 6.0 * c * c),
            (30.0 / PI).sqrt() * p.sin() * (2.0 * c - 1.0) * r,
            (30.0 / PI).sqrt() * (2.0 * p).sin() * (c * c - c),
        ]);
    }
    if terms >= 16 {
        let q = 1.0 - 5.0 * c + 5.0 * c * c;
        v.extend([
            2.0 * (35.0 / PI).sqrt() * (3.0 * p).cos() * r.powi(3),
            (210.0 / PI).sqrt() * (2.0 * p).cos() * (2.0 * c - 1.0) * (c * c - c),
            2.0 * (21.0 / PI).sqrt() * p.cos() * r * q,
            (7.0 / (2.0 * PI)).sqrt() * (-1.0 + 12.0 * c - 30.0 * c * c + 20.0 * c * c * c),
            2.0 * (21.0 / PI).sqrt() * p.sin() * r * q,
            (210.0 / PI).sqrt() * (2.0 * p).sin() * (2.0 * c - 1.0) * (c * c - c),
            2.0 * (35.0 / PI).sqrt() * (3.0 * p).sin() * r.powi(3),
        ]);
    }
    v
}

/// A synthetic HSH texture: codes[(file_row · w + x) · 3·terms + c·terms + k].
struct Synthetic {
    w: u32,
    h: u32,
    terms: usize,
    scale: Vec<f32>,
    bias: Vec<f32>,
    codes: Vec<u8>,
}

impl Synthetic {
    fn bytes(&self) -> Vec<u8> {
        let mut b = format!(
            "#HSH1.2\n# written by the relume test\n3\n{} {} 3\n{} 2 1\n",
            self.w, self.h, self.terms
        )
        .into_bytes();
        for v in self.scale.iter().chain(&self.bias) {
            b.extend_from_slice(&v.to_le_bytes());
        }
        b.extend_from_slice(&self.codes);
        b
    }

    /// The HSH value of relume texel (x, y) (row 0 at the top; the file
    /// stores the bottom row first), channel c, at light l, in [0, 1].
    fn eval(&self, x: u32, y: u32, c: usize, l: &LightDir) -> f64 {
        let row = (self.h - 1 - y) as usize;
        let n = self.terms;
        let at = (row * self.w as usize + x as usize) * 3 * n + c * n;
        let basis = hsh(n, l.x, l.y, l.z);
        (0..n)
            .map(|k| {
                (self.codes[at + k] as f64 / 255.0 * self.scale[k] as f64 + self.bias[k] as f64) * basis[k]
            })
            .sum()
    }
}

/// A random HSH with coefficient ranges typical of RTIBuilder output (the
/// constant term dominant, higher orders smaller), values mostly in [0, 1];
/// `grey`: the three channels share their codes (a colour × luminance
/// texture, so only the HSH → biquadratic loss remains).
fn random(w: u32, h: u32, terms: usize, seed: u64, grey: bool) -> Synthetic {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut scale = vec![0.4f32; terms];
    let mut bias = vec![-0.2f32; terms];
    scale[0] = 1.2;
    bias[0] = 0.4;
    for k in 4..terms {
        scale[k] = 0.2;
        bias[k] = -0.1;
    }
    let mut codes: Vec<u8> = (0..w as usize * h as usize * 3 * terms)
        .map(|_| rng.gen())
        .collect();
    if grey {
        for texel in codes.chunks_mut(3 * terms) {
            let (r, gb) = texel.split_at_mut(terms);
            gb[..terms].copy_from_slice(r);
            gb[terms..].copy_from_slice(r);
        }
    }
    Synthetic {
        w,
        h,
        terms,
        scale,
        bias,
        codes,
    }
}

/// Test lights: a grid in azimuth and elevation (10° … 90°), unlike the
/// importer's spiral.
fn grid_lights() -> Vec<LightDir> {
    let mut v = Vec::new();
    for el in (10..=90).step_by(10) {
        for az in (0..360).step_by(15) {
            v.push(LightDir::from_azimuth_elevation(az as f64, el as f64).unwrap());
        }
    }
    v
}

/// (RMSE, max |error|) in 8-bit units of the imported maps vs the HSH over the grid.
fn relit_error(s: &Synthetic, imported: &rti::HshImport) -> (f64, f64) {
    let m = &imported.maps;
    assert_eq!((m.width, m.height), (s.w, s.h));
    let (mut sse, mut max, mut n) = (0.0f64, 0.0f64, 0usize);
    for l in grid_lights() {
        let b = [l.x * l.x, l.y * l.y, l.x * l.y, l.x, l.y, 1.0];
        for y in 0..s.h {
            for x in 0..s.w {
                let t = (y * s.w + x) as usize;
                let f: f64 = (0..6).map(|j| m.coef[t * 6 + j] as f64 * b[j]).sum();
                for c in 0..3 {
                    let got = m.color[t * 3 + c] as f64 * f;
                    let e = 255.0 * (got - s.eval(x, y, c, &l));
                    sse += e * e;
                    max = max.max(e.abs());
                    n += 1;
                }
            }
        }
    }
    ((sse / n as f64).sqrt(), max)
}

// bounds (RMSE, max) in 8-bit units, ~1.2× the measured values: grey 4 terms
// 3.62 / 20.1, 9 terms 9.73 / 47.8, 16 terms 19.6 / 83.1; independent
// channels 4 terms 15.3 / 59.5, 9 terms 20.6 / 78.2 (uniform random codes are
// far rougher than real captures)
const GREY4: (f64, f64) = (4.5, 25.0);
const GREY9: (f64, f64) = (12.0, 60.0);
const GREY16: (f64, f64) = (24.0, 100.0);
const COLOR4: (f64, f64) = (19.0, 72.0);
const COLOR9: (f64, f64) = (25.0, 95.0);

#[test]
fn constant_hsh_comes_back_exactly() {
    // Only the constant term, different per texel and channel: a colour times
    // a constant luminance, which the biquadratic holds exactly.
    let mut s = random(7, 5, 4, 1, false);
    s.scale = vec![1.5, 0.0, 0.0, 0.0];
    s.bias = vec![0.0; 4];
    let imported = rti::read(&s.bytes()).unwrap();
    assert_eq!(imported.terms, 4);
    assert_eq!(imported.origin(), "rti:hsh4");
    let (rmse, max) = relit_error(&s, &imported);
    eprintln!(
        "constant HSH: relit RMSE {rmse:.2e}, max {max:.2e}, reported {:.2e} (8-bit units)",
        imported.rmse_8bit
    );
    assert!(max < 1e-3, "max error {max}");
    assert!(imported.rmse_8bit < 1e-3, "reported {}", imported.rmse_8bit);
}

#[test]
fn order_two_three_and_four_hsh_within_the_measured_bounds() {
    // (terms, grey, RMSE bound, max bound): the measured values (8-bit units,
    // printed) with some margin. Grey textures show the HSH → biquadratic
    // loss alone; independent random channels add the colour × luminance
    // split's loss. The reported RMSE (spiral lights) must agree with the
    // test's (az/el grid lights).
    let cases = [
        (4, true, GREY4),
        (9, true, GREY9),
        (16, true, GREY16),
        (4, false, COLOR4),
        (9, false, COLOR9),
    ];
    for (terms, grey, (rmse_bound, max_bound)) in cases {
        let s = random(9, 6, terms, terms as u64, grey);
        let imported = rti::read(&s.bytes()).unwrap();
        assert_eq!(imported.origin(), format!("rti:hsh{terms}"));
        let (rmse, max) = relit_error(&s, &imported);
        eprintln!(
            "HSH {terms} terms, grey {grey}: relit RMSE {rmse:.3}, max {max:.3}, reported RMSE {:.3} (8-bit units)",
            imported.rmse_8bit
        );
        assert!(
            rmse < rmse_bound && max < max_bound,
            "{terms} terms: RMSE {rmse}, max {max}"
        );
        assert!(
            rmse > 0.05,
            "{terms} terms: a random HSH cannot be a biquadratic (RMSE {rmse})"
        );
        let ratio = imported.rmse_8bit / rmse;
        assert!(
            (0.7..1.3).contains(&ratio),
            "{terms} terms: reported {} vs measured {rmse}",
            imported.rmse_8bit
        );
    }
}

#[test]
fn rows_are_stored_bottom_first() {
    // Top relume row bright, the rest dark: in the file that is the LAST row.
    let mut s = random(3, 4, 4, 7, false);
    s.scale = vec![1.0, 0.0, 0.0, 0.0];
    s.bias = vec![0.0; 4];
    for (i, code) in s.codes.iter_mut().enumerate() {
        let file_row = i / (3 * 3 * 4);
        *code = if i % 4 == 0 && file_row == 3 { 255 } else { 0 };
    }
    let m = rti::read(&s.bytes()).unwrap().maps;
    let f_top: f32 = m.coef[..6].iter().sum::<f32>() * m.color[0];
    let expected = 1.0 / (2.0 * std::f64::consts::PI).sqrt();
    assert!((f_top as f64 - expected).abs() < 1e-4, "{f_top}");
    let t_bottom = 3 * 3;
    assert_eq!(m.color[t_bottom * 3], 0.0);
}

fn import(input: &Path, out: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_relume"))
        .arg("import")
        .arg(input)
        .arg("-o")
        .arg(out)
        .output()
        .unwrap()
}

#[test]
fn cli_import_prints_and_records_the_rmse() {
    let dir = tempfile::tempdir().unwrap();
    let s = random(20, 12, 9, 3, false);
    let input = dir.path().join("old tablet.rti");
    std::fs::write(&input, s.bytes()).unwrap();
    let out = dir.path().join("old tablet.relume");
    let res = import(&input, &out);
    let stderr = String::from_utf8_lossy(&res.stderr);
    assert!(res.status.success(), "{stderr}");
    assert!(stderr.contains("RMSE"), "{stderr}");
    let f = std::fs::File::open(&out).unwrap();
    let index = relume::archive::open(&f).unwrap();
    assert_eq!(index.manifest.imported_from.as_deref(), Some("rti:hsh9"));
    assert!(index.manifest.fit.is_none());
    let expected = rti::read(&s.bytes()).unwrap().rmse_8bit;
    let recorded = index.manifest.import_rmse.unwrap();
    assert!((recorded - expected).abs() < 1e-9, "{recorded} vs {expected}");
    assert!(stderr.contains(&format!("{expected:.3}")), "{stderr}");
    assert_eq!((index.manifest.width, index.manifest.height), (20, 12));
}

/// A file that is `good` with its header edited.
fn with_header(header: &str, s: &Synthetic) -> Vec<u8> {
    let good = s.bytes();
    let body_at = good.len() - s.codes.len() - 8 * s.terms;
    let mut b = header.as_bytes().to_vec();
    b.extend_from_slice(&good[body_at..]);
    b
}

#[test]
fn bad_files_are_refused_by_name() {
    let s = random(4, 3, 9, 5, false);
    let good = s.bytes();
    let mut nan = good.clone();
    let at = good.len() - s.codes.len() - 8 * 9;
    nan[at + 4..at + 8].copy_from_slice(&f32::NAN.to_le_bytes());
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("truncated", good[..good.len() - 1].to_vec(), "should be"),
        (
            "truncated header",
            b"#HSH1.2\n3\n4 3".to_vec(),
            "ends before the channel count",
        ),
        (
            "wrong magic",
            b"PTM_1.2\nPTM_FORMAT_LRGB\n".to_vec(),
            "not an RTI file",
        ),
        (
            "png",
            b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR".to_vec(),
            "not an RTI file",
        ),
        (
            "wrong type",
            with_header("#HSH1.2\n1\n4 3 3\n9 2 1\n", &s),
            "file type 1",
        ),
        (
            "lying size",
            with_header("#HSH1.2\n3\n400 300 3\n9 2 1\n", &s),
            "should be",
        ),
        (
            "too many texels",
            with_header("#HSH1.2\n3\n70000 70000 3\n9 2 1\n", &s),
            "70000×70000 is not accepted",
        ),
        (
            "terms",
            with_header("#HSH1.2\n3\n4 3 3\n6 2 1\n", &s),
            "6 basis terms",
        ),
        (
            "channels",
            with_header("#HSH1.2\n3\n4 3 1\n9 2 1\n", &s),
            "1 colour channels",
        ),
        (
            "element size",
            with_header("#HSH1.2\n3\n4 3 3\n9 2 4\n", &s),
            "element size 4",
        ),
        (
            "no line break",
            with_header("#HSH1.2\n3\n4 3 3\n9 2 1 ", &s),
            "line break",
        ),
        ("nan scale", nan, "scale of term 1"),
    ];
    let dir = tempfile::tempdir().unwrap();
    for (name, bytes, wanted) in cases {
        let err = rti::read(&bytes).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains(wanted), "{name}: '{msg}' lacks '{wanted}'");
        let input = dir.path().join(format!("{name}.rti"));
        std::fs::write(&input, &bytes).unwrap();
        let out = dir.path().join(format!("{name}.relume"));
        let res = import(&input, &out);
        let stderr = String::from_utf8_lossy(&res.stderr);
        assert!(!res.status.success(), "{name}");
        assert!(
            stderr.contains(wanted) && stderr.contains(&format!("{name}.rti")),
            "{name}: {stderr}"
        );
        assert!(!stderr.contains("panicked"), "{name}: {stderr}");
        assert_eq!(
            stderr.matches(msg.as_str()).count(),
            1,
            "{name}: said once: {stderr}"
        );
        assert!(!out.exists(), "{name}: output left");
    }
    // the exact variant for a lying size, checked before any allocation
    let err = rti::read(&with_header("#HSH1.2\n3\n400 300 3\n9 2 1\n", &s)).unwrap_err();
    assert!(
        matches!(
            err,
            RtiError::BodyLength {
                width: 400,
                height: 300,
                terms: 9,
                ..
            }
        ),
        "{err:?}"
    );
}

#[test]
fn grey_import_is_the_least_squares_biquadratic() {
    // For a grey texel (channels equal) the imported base · k must be the
    // least-squares biquadratic of the HSH over the importer's lights, solved
    // here by the normal equations.
    let s = random(3, 2, 9, 11, true);
    let imported = rti::read(&s.bytes()).unwrap();
    let lights = rti::resample_lights();
    let b = nalgebra::DMatrix::from_fn(lights.len(), 6, |i, j| {
        let l = &lights[i];
        [l.x * l.x, l.y * l.y, l.x * l.y, l.x, l.y, 1.0][j]
    });
    let normal = (b.transpose() * &b).cholesky().unwrap();
    let m = &imported.maps;
    for y in 0..s.h {
        for x in 0..s.w {
            let v = nalgebra::DVector::from_fn(lights.len(), |i, _| s.eval(x, y, 0, &lights[i]));
            let want = normal.solve(&(b.transpose() * v));
            let t = (y * s.w + x) as usize;
            for c in 0..3 {
                for j in 0..6 {
                    let got = m.color[t * 3 + c] as f64 * m.coef[t * 6 + j] as f64;
                    assert!(
                        (got - want[j]).abs() < 1e-4,
                        "texel {x},{y} c{c} k{j}: {got} vs {}",
                        want[j]
                    );
                }
            }
        }
    }
}

/// `relume import --model rgb` keeps the HSH as it is: a model-ladder
/// archive whose level-0 tiles are rung 4 in HSH order 3 (4 and 9 terms) or
/// 4 (16 terms), relit by the CPU reference as the HSH itself (clamped at 0)
/// within 16-bit planes' rounding; the coarser levels are the ptm rung.
#[test]
fn cli_import_model_rgb_keeps_the_hsh_as_it_is() {
    let dir = tempfile::tempdir().unwrap();
    for (terms, basis) in [(4, "hsh9"), (9, "hsh9"), (16, "hsh16")] {
        let s = random(37, 21, terms, 11 + terms as u64, false);
        let input = dir.path().join(format!("tablet {terms}.rti"));
        std::fs::write(&input, s.bytes()).unwrap();
        let out = dir.path().join(format!("tablet {terms}.relume"));
        let res = Command::new(env!("CARGO_BIN_EXE_relume"))
            .arg("import")
            .arg(&input)
            .args(["-o"])
            .arg(&out)
            .args(["--model", "rgb", "--lossless", "--bits", "16", "--tile", "16"])
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&res.stderr);
        assert!(res.status.success(), "{stderr}");
        assert!(stderr.contains("kept rti:hsh"), "{stderr}");
        let f = std::fs::File::open(&out).unwrap();
        let index = relume::archive::open(&f).unwrap();
        let m = &index.manifest;
        assert_eq!(m.version, 3);
        assert_eq!(
            m.imported_from.as_deref(),
            Some(format!("rti:hsh{terms}").as_str())
        );
        let model = m.model.as_ref().unwrap();
        assert_eq!(
            (model.basis.as_str(), model.choice.as_str()),
            (basis, format!("rgb-{basis}").as_str())
        );
        assert_eq!((model.levels[0].rgb, model.levels[0].total()), (6, 6));
        assert!(model.levels[1..].iter().all(|l| l.ptm == l.total()));
        let plan =
            relume::relit::plan(m, None, relume::relit::SizeRequest::Level(0), &Default::default()).unwrap();
        let mut worst = 0f64;
        for l in grid_lights().iter().step_by(7) {
            let img = relume::relit::render(&index, &f, &plan, l, 1.0).unwrap();
            assert_eq!((img.width, img.height), (37, 21));
            for y in 0..s.h {
                for x in 0..s.w {
                    for c in 0..3 {
                        let got = f64::from(img.rgb[((y * s.w + x) * 3) as usize + c]);
                        let want = s.eval(x, y, c, l).max(0.0);
                        worst = worst.max((got - want).abs());
                    }
                }
            }
        }
        eprintln!(
            "rti {terms} terms kept: worst |relit − HSH| {:.2e} (value units)",
            worst
        );
        assert!(worst < 1e-3, "{terms} terms: worst {worst}");
        // a coarser level relights (the ptm rung)
        let plan1 =
            relume::relit::plan(m, None, relume::relit::SizeRequest::Level(1), &Default::default()).unwrap();
        let img = relume::relit::render(&index, &f, &plan1, &grid_lights()[40], 1.0).unwrap();
        assert!(img.rgb.iter().all(|v| v.is_finite() && *v >= 0.0));
    }
    // a PTM source holds the paper's model: --model rgb is refused, nothing written
    let res = Command::new(env!("CARGO_BIN_EXE_relume"))
        .arg("import")
        .arg(dir.path().join("missing.ptm"))
        .args(["-o"])
        .arg(dir.path().join("no.relume"))
        .args(["--model", "rgb"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&res.stderr);
    assert!(!res.status.success());
    assert!(stderr.contains("--model rgb keeps an HSH source"), "{stderr}");
    assert!(!dir.path().join("no.relume").exists());
    // a tile size the archive cannot hold: named, no panic, nothing written
    let input = dir.path().join("tablet 9.rti");
    let res = Command::new(env!("CARGO_BIN_EXE_relume"))
        .arg("import")
        .arg(&input)
        .args(["-o"])
        .arg(dir.path().join("no.relume"))
        .args(["--model", "rgb", "--tile", "0"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&res.stderr);
    assert_eq!(res.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("--tile 0 is outside 16..4096"), "{stderr}");
    assert!(!dir.path().join("no.relume").exists());
}
