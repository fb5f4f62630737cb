//! The serve section: a relit tile in each output format, against the float
//! evaluator, timed along the server's path (README, "Serving"): the tile's
//! core decoded once from its stored payload (what the decoded-tile cache
//! holds), then per request the fused 8-bit evaluator (`relit::rgb8_plan`)
//! and the encoder; the floor is encoding the same 8-bit samples alone.

use super::*;

pub(super) fn serve_section(o: &SweepOptions, r: &Reference, rows: &mut Vec<Row>) -> Result<()> {
    let q = r.maps.quantise(Bits::B8);
    let region = Region {
        x: 0,
        y: 0,
        w: o.tile.min(q.width),
        h: o.tile.min(q.height),
    };
    let light = held_out_lights(1, SEED + 1, &spread_lights(o.reference_lights))[0];
    let float = relight_float(&r.maps, region, &light, 1.0)?;
    let geom =
        TileGeometry::for_tile(q.width, q.height, o.tile, 1, 0, 0).context("the scene has no tile (0, 0)")?;
    let payload = tile::encode_tile(&q, None, &geom, 1)?;
    let core = crate::relit::TileCore::decode(
        &payload,
        &geom,
        geom.stored_width() as usize * geom.stored_height() as usize,
    )?;
    let plan = crate::relit::RelightPlan {
        level: 0,
        source: core.region,
        width: core.region.w,
        height: core.region.h,
    };
    let rgb8 = || crate::relit::rgb8_plan(&[&core], &plan, &q.params, &light, 1.0, ValueSpace::Encoded);
    let relit = rgb8();
    let (w, h) = (plan.width, plan.height);
    let formats = [
        ("png", OutputFormat::Png8),
        ("jpeg q75", OutputFormat::Jpeg { quality: 75 }),
        ("jpeg q90", OutputFormat::Jpeg { quality: 90 }),
        ("jpeg q95", OutputFormat::Jpeg { quality: 95 }),
        ("webp lossless", OutputFormat::Webp),
    ];
    // Cheap work: more repetitions steady the medians.
    let reps = (o.reps * 3).max(1);
    for (name, format) in formats {
        let mut full = Vec::new();
        let mut floor = Vec::new();
        let mut bytes = Vec::new();
        for _ in 0..reps {
            let start = Instant::now();
            std::hint::black_box(image_out::encode_rgb8(&relit, w, h, format)?);
            floor.push(start.elapsed());
            let start = Instant::now();
            bytes = image_out::encode_rgb8(&rgb8(), w, h, format)?;
            full.push(start.elapsed());
        }
        let decoded = image::load_from_memory(&bytes)
            .with_context(|| format!("decoding the {name} tile"))?
            .to_rgb8();
        let out: Vec<f32> = decoded.as_raw().iter().map(|&v| v as f32 / 255.0).collect();
        let mut e = ErrorSum::default();
        e.add(&out, &float.rgb);
        let mut row = Row::new(
            "serve",
            r.scene.name(),
            q.width,
            o.reference_lights,
            format!("format={name} tile={}x{}", region.w, region.h),
        )
        .timed("encode-only", median(full), median(floor), reps)
        .error(&e);
        row.bytes_per_texel = bytes.len() as f64 / region.texels() as f64;
        rows.push(row);
    }
    Ok(())
}
