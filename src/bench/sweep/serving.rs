//! The serve section: a relit tile in each output format, against the float
//! evaluator.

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
    let relit = relight(&q, region, &light, 1.0)?;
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
            std::hint::black_box(image_out::encode(&relit, ValueSpace::Encoded, format)?);
            floor.push(start.elapsed());
            let start = Instant::now();
            let img = relight(&q, region, &light, 1.0)?;
            bytes = image_out::encode(&img, ValueSpace::Encoded, format)?;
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
