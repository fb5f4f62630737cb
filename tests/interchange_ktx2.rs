//! KTX2 export (`relume export --format ktx2`), read back with the `ktx2`
//! crate (a reader relume did not write) and zstd: header, DFD, key/values,
//! every level equal to the archive's stored mip codes, relighting from the
//! file's data by the documented formula equal to the CPU evaluator within
//! ±1 code, the capture's stored normals in layer 2 equal to the archive's
//! codes (and decoding to its normals bit for bit), and refusals that leave
//! no file.

use std::path::{Path, PathBuf};
use std::process::Command;

use rand::{Rng, SeedableRng};
use relume::archive::{
    self, build_manifest, normal_from_xy, read_normal_codes, read_normals, read_region, write_to_file,
    ArchiveIndex, ManifestInput, WriteOptions,
};
use relume::interchange::ktx2::encode_ktx2;
use relume::model::{Bits, FloatMaps, LightDir, Region, ValueSpace};
use relume::pipeline::{relight_archive, LevelPick};
use relume::pyramid::{self, MipFilter};

/// Smooth random maps (base with max channel 1, a lit-from-above luminance).
fn maps(w: u32, h: u32, seed: u64) -> FloatMaps {
    let mut rng = rand::rngs::SmallRng::seed_from_u64(seed);
    let mut m = FloatMaps::zeros(w, h);
    for t in 0..m.texels() {
        let c = [rng.gen_range(0.2..1.0), rng.gen_range(0.2..1.0), 1.0f32];
        m.color[t * 3..t * 3 + 3].copy_from_slice(&c);
        let k = [
            rng.gen_range(-0.4..0.0),
            rng.gen_range(-0.4..0.0),
            rng.gen_range(-0.1..0.1),
            rng.gen_range(-0.3..0.3),
            rng.gen_range(-0.3..0.3),
            rng.gen_range(0.5..0.9),
        ];
        m.coef[t * 6..t * 6 + 6].copy_from_slice(&k);
    }
    m
}

/// Writes a texture archive of `maps` (all levels) to `dir/name`.
fn archive_file(dir: &Path, name: &str, maps: &FloatMaps, bits: Bits) -> PathBuf {
    let p = pyramid::build(maps, &[], MipFilter::Refactor);
    let manifest = build_manifest(ManifestInput {
        width: maps.width,
        height: maps.height,
        tile_size: 16,
        border: 1,
        value_space: ValueSpace::Encoded,
        quant: p.quant_params(bits),
        residual: None,
        lights: vec![LightDir::new(0.0, 0.0, 1.0).unwrap()],
        fit: None,
        title: None,
        source_sha256: None,
        mip_filter: MipFilter::Refactor,
    })
    .unwrap();
    let path = dir.join(name);
    let opts = WriteOptions {
        tile_size: 16,
        border: 1,
        zstd_level: 3,
    };
    // the writer reads its own output back (to store identical tiles once)
    let mut file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(true)
        .open(&path)
        .unwrap();
    write_to_file(&mut file, &manifest, &p.quantise(bits), &p.residual, &opts).unwrap();
    path
}

fn export(texture: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_relume"))
        .arg("export")
        .arg(texture)
        .args(["--format", "ktx2", "-o"])
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

fn open(path: &Path) -> (ArchiveIndex, std::fs::File) {
    let f = std::fs::File::open(path).unwrap();
    (archive::open(&f).unwrap(), f)
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().unwrap())
}

/// Exports a w × h texture and returns its archive and the KTX2 bytes.
fn exported(w: u32, h: u32, seed: u64) -> (tempfile::TempDir, ArchiveIndex, std::fs::File, Vec<u8>) {
    let dir = tempfile::tempdir().unwrap();
    let tex = archive_file(dir.path(), "a texture.relume", &maps(w, h, seed), Bits::B8);
    let out = dir.path().join("out file.ktx2");
    let run = export(&tex, &out, &[]);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let bytes = std::fs::read(&out).unwrap();
    let (index, file) = open(&tex);
    (dir, index, file, bytes)
}

#[test]
fn header_dfd_and_key_values_are_as_the_specification_says() {
    let (_dir, index, _file, bytes) = exported(37, 21, 1);
    let m = &index.manifest;
    assert_eq!(m.levels.len(), 7); // 37, 19, 10, 5, 3, 2, 1
    let r = ktx2::Reader::new(&bytes[..]).unwrap();
    let h = r.header();
    assert_eq!(h.format, Some(ktx2::Format::R8G8B8A8_UNORM));
    assert_eq!(bytes[12..16], 37u32.to_le_bytes());
    assert_eq!(h.type_size, 1);
    // padded to the next powers of two, so KTX's ⌊P/2^l⌋ levels hold relume's ⌈W/2^l⌉ ones
    assert_eq!((h.pixel_width, h.pixel_height, h.pixel_depth), (64, 32, 0));
    assert_eq!((h.layer_count, h.face_count, h.level_count), (3, 1, 7));
    assert_eq!(
        h.supercompression_scheme,
        Some(ktx2::SupercompressionScheme::Zstandard)
    );
    assert_eq!((h.index.sgd_byte_offset, h.index.sgd_byte_length), (0, 0));

    // DFD: exactly what the crate generates for R8G8B8A8_UNORM
    assert_eq!(r.dfd_blocks().len(), 1);
    let dfd = r.basic_dfd().unwrap();
    let (expected, type_size) = ktx2::dfd::Basic::from_format(ktx2::Format::R8G8B8A8_UNORM).unwrap();
    assert_eq!(dfd, &expected);
    assert_eq!(type_size, 1);
    assert_eq!(dfd.color_model, Some(ktx2::ColorModel::RGBSDA));
    assert_eq!(dfd.color_primaries, Some(ktx2::ColorPrimaries::BT709));
    assert_eq!(dfd.transfer_function, Some(ktx2::TransferFunction::Linear));
    assert!(dfd.flags.is_empty());
    assert_eq!(dfd.bytes_planes, [4, 0, 0, 0, 0, 0, 0, 0]);
    let samples: Vec<(u16, u8, u8, u32, u32)> = dfd
        .sample_information
        .iter()
        .map(|s| (s.bit_offset, s.bit_length.get(), s.channel_type, s.lower, s.upper))
        .collect();
    assert_eq!(
        samples,
        [
            (0, 8, 0, 0, 255),
            (8, 8, 1, 0, 255),
            (16, 8, 2, 0, 255),
            (24, 8, 15, 0, 255)
        ]
    );
    // dfdTotalSize = dfdByteLength = kvdByteOffset − dfdByteOffset
    let (dfd_off, dfd_len) = (h.index.dfd_byte_offset as usize, h.index.dfd_byte_length);
    assert_eq!(u32_at(&bytes, dfd_off), dfd_len);
    assert_eq!(h.index.kvd_byte_offset, h.index.dfd_byte_offset + dfd_len);
    assert_eq!(dfd_off, 80 + 24 * 7);

    // key/values: sorted, NUL-terminated strings, each padded to 4 bytes
    let kv: Vec<(&str, &[u8])> = r.key_value_data().collect();
    let keys: Vec<&str> = kv.iter().map(|p| p.0).collect();
    assert_eq!(keys, ["KTXorientation", "KTXwriter", "relume.planes"]);
    assert_eq!(kv[0].1, b"rd\0");
    assert!(kv[1].1.starts_with(b"relume ") && kv[1].1.ends_with(b"\0"));
    assert_eq!(
        r.writer(),
        Some(format!("relume {}\0", env!("CARGO_PKG_VERSION")).as_str())
    );
    let padded: usize = kv
        .iter()
        .map(|(k, v)| 4 + (k.len() + 1 + v.len()).next_multiple_of(4))
        .sum();
    assert_eq!(h.index.kvd_byte_length as usize, padded);
    let json = kv[2].1.strip_suffix(b"\0").unwrap();
    let info: serde_json::Value = serde_json::from_slice(json).unwrap();
    assert_eq!(info["version"], 1);
    assert_eq!(info["bits"], 8);
    assert_eq!(info["value_space"], "encoded");
    assert_eq!(
        (info["content_width"].as_u64(), info["content_height"].as_u64()),
        (Some(37), Some(21))
    );
    assert_eq!(
        (info["pixel_width"].as_u64(), info["pixel_height"].as_u64()),
        (Some(64), Some(32))
    );
    // a texture without stored normals: no normal entry, no nx/ny slots
    assert!(info.get("normal").is_none(), "{info}");
    let planes = info["planes"].as_array().unwrap();
    let slots: Vec<(String, u64, String)> = planes
        .iter()
        .map(|p| {
            let s = |k: &str| p[k].as_str().unwrap().to_string();
            (s("name"), p["layer"].as_u64().unwrap(), s("channel"))
        })
        .collect();
    let want = [
        ("color_r", 0, "r"),
        ("color_g", 0, "g"),
        ("color_b", 0, "b"),
        ("k0", 0, "a"),
        ("k1", 1, "r"),
        ("k2", 1, "g"),
        ("k3", 1, "b"),
        ("k4", 1, "a"),
        ("k5", 2, "r"),
    ];
    assert_eq!(
        slots,
        want.map(|(n, l, c)| (n.to_string(), l, c.to_string())).to_vec()
    );
    // scale/bias are the manifest's, as f32 numbers
    for p in planes {
        let mp = m
            .planes
            .iter()
            .find(|q| q.name == p["name"].as_str().unwrap())
            .unwrap();
        assert_eq!(p["scale"].as_f64().unwrap() as f32, mp.scale, "{}", mp.name);
        assert_eq!(p["bias"].as_f64().unwrap() as f32, mp.bias, "{}", mp.name);
    }

    // level index: level 0 first; data stored smallest first, back to back, to the end
    let idx: Vec<(u64, u64, u64)> = (0..7)
        .map(|l| {
            let at = 80 + 24 * l;
            let q = |o: usize| u64::from_le_bytes(bytes[at + o..at + o + 8].try_into().unwrap());
            (q(0), q(8), q(16))
        })
        .collect();
    let data_start = (h.index.kvd_byte_offset + h.index.kvd_byte_length) as u64;
    assert_eq!(idx[6].0, data_start);
    for l in (0..6).rev() {
        assert_eq!(
            idx[l].0,
            idx[l + 1].0 + idx[l + 1].1,
            "level {l} follows level {}",
            l + 1
        );
    }
    assert_eq!(idx[0].0 + idx[0].1, bytes.len() as u64);
    for (l, &(_, _, raw)) in idx.iter().enumerate() {
        let (pw, ph) = ((64u64 >> l).max(1), (32u64 >> l).max(1));
        assert_eq!(raw, 3 * pw * ph * 4, "level {l}");
    }
}

/// The decoded levels: (pixel width, pixel height, RGBA8 bytes of 3 layers).
fn decoded_levels(bytes: &[u8]) -> Vec<(usize, usize, Vec<u8>)> {
    let r = ktx2::Reader::new(bytes).unwrap();
    let h = r.header();
    r.levels()
        .enumerate()
        .map(|(l, level)| {
            // one zstd frame per level, nothing after it
            let frame = zstd::zstd_safe::find_frame_compressed_size(level.data).unwrap();
            assert_eq!(frame, level.data.len(), "level {l}");
            let raw = zstd::bulk::decompress(level.data, level.uncompressed_byte_length as usize).unwrap();
            assert_eq!(raw.len() as u64, level.uncompressed_byte_length);
            let pw = (h.pixel_width >> l).max(1) as usize;
            let ph = (h.pixel_height >> l).max(1) as usize;
            assert_eq!(raw.len(), 3 * pw * ph * 4);
            (pw, ph, raw)
        })
        .collect()
}

/// Checks every level against `read_region` of that level: the content texel
/// by texel, the padding as copies of the last column and row.
fn check_levels_equal_the_archive(w: u32, h: u32, seed: u64) {
    let (_dir, index, file, bytes) = exported(w, h, seed);
    let levels = decoded_levels(&bytes);
    assert_eq!(levels.len(), index.manifest.levels.len());
    for (l, (pw, ph, raw)) in levels.iter().enumerate() {
        let info = &index.manifest.levels[l];
        let q = read_region(&index, &file, l as u32, Region::full(info.width, info.height)).unwrap();
        let (cw, ch) = (info.width as usize, info.height as usize);
        let layer = pw * ph * 4;
        for y in 0..*ph {
            for x in 0..*pw {
                let t = y.min(ch - 1) * cw + x.min(cw - 1);
                let px = |layer_i: usize| &raw[layer_i * layer + (y * pw + x) * 4..][..4];
                let c = &q.color[t * 3..t * 3 + 3];
                let k = &q.coef[t * 6..t * 6 + 6];
                let want0 = [c[0], c[1], c[2], k[0]].map(|v| v as u8);
                let want1 = [k[1], k[2], k[3], k[4]].map(|v| v as u8);
                let want2 = [k[5] as u8, 0, 0, 0];
                assert_eq!(px(0), want0, "level {l} ({x}, {y}) layer 0");
                assert_eq!(px(1), want1, "level {l} ({x}, {y}) layer 1");
                assert_eq!(px(2), want2, "level {l} ({x}, {y}) layer 2");
            }
        }
    }
}

#[test]
fn every_level_decompresses_to_exactly_the_stored_mip_planes() {
    // a power-of-two texture: no padding, the levels are the archive's exactly
    check_levels_equal_the_archive(32, 16, 2);
    // odd sizes over several tiles: the content of each level, then clamp padding
    check_levels_equal_the_archive(37, 21, 3);
}

/// relume's output code of a value C (FORMAT.md §7.3, encoded textures).
fn code(c: f32) -> i32 {
    let x = c.clamp(0.0, 1.0) * 255.0;
    x.floor() as i32 + i32::from(x - x.floor() >= 0.5)
}

#[test]
fn relighting_from_the_ktx2_matches_the_cpu_evaluator_within_one_code() {
    let (_dir, index, file, bytes) = exported(37, 21, 4);
    let r = ktx2::Reader::new(&bytes[..]).unwrap();
    let (_, json) = r.key_value_data().find(|(k, _)| *k == "relume.planes").unwrap();
    let info: serde_json::Value = serde_json::from_slice(json.strip_suffix(b"\0").unwrap()).unwrap();
    let plane = |name: &str| {
        let p = info["planes"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["name"] == name)
            .unwrap();
        let ch = ["r", "g", "b", "a"]
            .iter()
            .position(|c| p["channel"] == *c)
            .unwrap();
        (
            p["layer"].as_u64().unwrap() as usize,
            ch,
            p["scale"].as_f64().unwrap() as f32,
            p["bias"].as_f64().unwrap() as f32,
        )
    };
    let color = ["color_r", "color_g", "color_b"].map(plane);
    let coef = ["k0", "k1", "k2", "k3", "k4", "k5"].map(plane);
    let levels = decoded_levels(&bytes);
    let mut worst = 0;
    let mut compared = 0usize;
    for light in ["0,0,1", "0.5,-0.3,0.8", "-0.9,0.2,0.1", "30:45", "0.3,0.4,-0.5"] {
        let l = LightDir::parse(light).unwrap();
        let b = [l.x * l.x, l.y * l.y, l.x * l.y, l.x, l.y, 1.0].map(|v| v as f32);
        for level in [0usize, 1, 3] {
            let info = &index.manifest.levels[level];
            let pick = LevelPick {
                level: level as u32,
                region: Region::full(info.width, info.height),
            };
            let cpu = relight_archive(&index, &file, pick, &l, 1.0).unwrap();
            let (pw, ph, raw) = &levels[level];
            // what a shader samples: the UNORM value q/255, as f32
            let sample = |layer: usize, ch: usize, x: usize, y: usize| {
                raw[layer * pw * ph * 4 + (y * pw + x) * 4 + ch] as f32 / 255.0
            };
            for y in 0..info.height as usize {
                for x in 0..info.width as usize {
                    // the documented formula: value = (255·sample − bias)·scale; C = base·f
                    let deq = |(layer, ch, scale, bias): (usize, usize, f32, f32)| {
                        (255.0 * sample(layer, ch, x, y) - bias) * scale
                    };
                    let f: f32 = (0..6).map(|j| deq(coef[j]) * b[j]).sum();
                    for (c, &slot) in color.iter().enumerate() {
                        let ours = code(deq(slot) * f);
                        let theirs = code(cpu.rgb[(y * info.width as usize + x) * 3 + c]);
                        let d = (ours - theirs).abs();
                        assert!(
                            d <= 1,
                            "{light} level {level} ({x}, {y}) c{c}: {ours} vs {theirs}"
                        );
                        worst = worst.max(d);
                        compared += 1;
                    }
                }
            }
        }
    }
    eprintln!("ktx2 relight vs relight_archive: {compared} codes, max |diff| = {worst}");
    assert!(compared > 10_000);
}

#[test]
fn a_16_bit_texture_is_refused_with_a_clear_error_and_no_file() {
    let dir = tempfile::tempdir().unwrap();
    let tex = archive_file(dir.path(), "deep.relume", &maps(20, 12, 5), Bits::B16);
    let out = dir.path().join("deep.ktx2");
    let run = export(&tex, &out, &[]);
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(
        err.contains("16-bit") && err.contains("8-bit") && err.contains("deep.ktx2"),
        "{err}"
    );
    assert!(!out.exists());
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["deep.relume"], "nothing else is left in the folder");

    // a level outside the texture: an error naming it, no file
    let tex8 = archive_file(dir.path(), "t.relume", &maps(20, 12, 6), Bits::B8);
    let run = export(&tex8, &out, &["--level", "9"]);
    assert!(!run.status.success());
    assert!(String::from_utf8_lossy(&run.stderr).contains("level 9"));
    assert!(!out.exists());
}

#[test]
fn exporting_from_a_coarser_level_writes_that_level_and_the_rest() {
    let (dir, index, file, _) = exported(20, 12, 7);
    let tex = dir.path().join("a texture.relume");
    let out = dir.path().join("from2.ktx2");
    let run = export(&tex, &out, &["--level", "2"]);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let bytes = std::fs::read(&out).unwrap();
    let h = ktx2::Reader::new(&bytes[..]).unwrap().header();
    // relume levels 2.. of 20×12: 5×3, 3×2, 2×1, 1×1; padded to 8×4
    assert_eq!((h.pixel_width, h.pixel_height, h.level_count), (8, 4, 4));
    let levels = decoded_levels(&bytes);
    let q = read_region(&index, &file, 2, Region::full(5, 3)).unwrap();
    assert_eq!(levels[0].2[0], q.color[0] as u8);
    assert_eq!(levels[0].2[3], q.coef[0] as u8);
}

#[test]
fn inconsistent_levels_are_refused_by_the_encoder() {
    let m = maps(6, 4, 8).quantise(Bits::B8);
    let file = Path::new("x.ktx2");
    let msg = |levels: &[relume::model::QuantMaps]| {
        encode_ktx2(levels, ValueSpace::Encoded, 3, file)
            .unwrap_err()
            .to_string()
    };
    assert!(msg(&[]).contains("no mip levels"));
    // level 1 of 6×4 must be 3×2
    let wrong = maps(2, 2, 9).quantise_with(m.params);
    assert!(msg(&[m.clone(), wrong]).contains("level 1 is 2×2, expected 3×2"));
    let mut bad = m.clone();
    bad.coef[5] = 300;
    assert!(msg(&[bad]).contains("code 300"));
    let mut short = m.clone();
    short.color.pop();
    assert!(msg(&[short]).contains("x.ktx2"));
    // a single level is a valid file
    assert!(encode_ktx2(&[m], ValueSpace::Encoded, 3, file).is_ok());
}

/// Runs the relume binary in `dir`; panics with its stderr on failure.
fn relume(args: &[&str], dir: &Path) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_relume"))
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "relume {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn the_capture_normals_in_the_ktx2_are_the_stored_codes_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // a fitted capture stores its normals (odd size: padding, partial tiles)
    relume(
        &[
            "synth", "--scene", "bumps", "--size", "37", "--held", "0", "-o", "c.zip",
        ],
        d,
    );
    // version 1: the stored normal codes are the texture's one quantisation
    relume(
        &["fit", "c.zip", "-o", "t.relume", "--tile", "16", "--lossless"],
        d,
    );
    relume(&["export", "t.relume", "--format", "ktx2", "-o", "t.ktx2"], d);
    let (index, file) = open(&d.join("t.relume"));
    let m = &index.manifest;
    assert!(m.has_normals());
    let bytes = std::fs::read(d.join("t.ktx2")).unwrap();

    // the container is the three-layer one, with nx and ny listed in layer 2's B and A
    let r = ktx2::Reader::new(&bytes[..]).unwrap();
    let h = r.header();
    assert_eq!((h.pixel_width, h.pixel_height, h.layer_count), (64, 64, 3));
    assert_eq!(h.level_count as usize, m.levels.len());
    let (_, json) = r.key_value_data().find(|(k, _)| *k == "relume.planes").unwrap();
    let info: serde_json::Value = serde_json::from_slice(json.strip_suffix(b"\0").unwrap()).unwrap();
    assert!(
        info["normal"]
            .as_str()
            .unwrap()
            .contains("sqrt(max(0, 1 − nx² − ny²))"),
        "{info}"
    );
    let planes = info["planes"].as_array().unwrap();
    assert_eq!(planes.len(), 11);
    let quant = m.normal_quant().unwrap();
    for (p, (name, channel, q)) in planes[9..]
        .iter()
        .zip([("nx", "b", quant[0]), ("ny", "a", quant[1])])
    {
        assert_eq!(
            (p["name"].as_str(), p["layer"].as_u64(), p["channel"].as_str()),
            (Some(name), Some(2), Some(channel))
        );
        assert_eq!(p["scale"].as_f64().unwrap() as f32, q.scale, "{name}");
        assert_eq!(p["bias"].as_f64().unwrap() as f32, q.bias, "{name}");
    }

    let levels = decoded_levels(&bytes);
    let mut checked = 0;
    for (l, (pw, ph, raw)) in levels.iter().enumerate() {
        let level = &m.levels[l];
        let region = Region::full(level.width, level.height);
        let codes = read_normal_codes(&index, &file, l as u32, region).unwrap();
        let stored = read_normals(&index, &file, l as u32, region).unwrap();
        let q = read_region(&index, &file, l as u32, region).unwrap();
        let (cw, ch) = (level.width as usize, level.height as usize);
        let layer2 = 2 * pw * ph * 4;
        for y in 0..*ph {
            for x in 0..*pw {
                let t = y.min(ch - 1) * cw + x.min(cw - 1);
                let px = &raw[layer2 + (y * pw + x) * 4..][..4];
                // k5 as before, the residual slot 0, then the stored nx and ny codes
                let want = [q.coef[t * 6 + 5], 0, codes[t * 3], codes[t * 3 + 1]].map(|v| v as u8);
                assert_eq!(px, want, "level {l} ({x}, {y})");
                if x < cw && y < ch {
                    // decoded by the JSON's numbers: the archive's normal, bit for bit
                    let value = |c: u8, p: &serde_json::Value| {
                        (f32::from(c) - p["bias"].as_f64().unwrap() as f32)
                            * p["scale"].as_f64().unwrap() as f32
                    };
                    let n = normal_from_xy(value(px[2], &planes[9]), value(px[3], &planes[10]));
                    assert_eq!(n, stored.normals[t], "level {l} ({x}, {y})");
                    checked += 1;
                }
            }
        }
    }
    // 37² + 19² + 10² + 5² + 3² + 2² + 1
    assert_eq!(checked, 1369 + 361 + 100 + 25 + 9 + 4 + 1);

    // --no-normals: the same coefficients, layer 2's B and A zero, no entry
    relume(
        &[
            "fit",
            "c.zip",
            "-o",
            "n.relume",
            "--tile",
            "16",
            "--no-normals",
            "--lossless",
        ],
        d,
    );
    relume(&["export", "n.relume", "--format", "ktx2", "-o", "n.ktx2"], d);
    let plain = std::fs::read(d.join("n.ktx2")).unwrap();
    let r = ktx2::Reader::new(&plain[..]).unwrap();
    let (_, json) = r.key_value_data().find(|(k, _)| *k == "relume.planes").unwrap();
    let info: serde_json::Value = serde_json::from_slice(json.strip_suffix(b"\0").unwrap()).unwrap();
    assert!(info.get("normal").is_none());
    assert_eq!(info["planes"].as_array().unwrap().len(), 9);
    for ((pw, ph, with), (_, _, without)) in levels.iter().zip(decoded_levels(&plain)) {
        assert_eq!(with.len(), without.len());
        for (i, (a, b)) in with.iter().zip(&without).enumerate() {
            let (layer, channel) = (i / (pw * ph * 4), i % 4);
            if layer == 2 && channel >= 2 {
                assert_eq!(*b, 0);
            } else {
                assert_eq!(a, b, "byte {i}");
            }
        }
    }
}
