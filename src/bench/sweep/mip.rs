//! The mip section: refactor / naive filter against `pyramid::mip_error`.

use super::*;

pub(super) fn mip_section(o: &SweepOptions, refs: &[Reference], rows: &mut Vec<Row>) -> Result<()> {
    let held = held_out_lights(o.held, SEED, &spread_lights(o.reference_lights));
    for r in refs {
        // Interleaved, so neither filter alone pays for a cold cache or allocator.
        let (mut naive_t, mut refactor_t) = (Vec::new(), Vec::new());
        let (mut naive, mut refactor) = (None, None);
        for _ in 0..o.reps.max(1) {
            let (t, p) = timed(1, || Ok(pyramid::build(&r.maps, &r.residual, MipFilter::Naive)))?;
            naive_t.push(t);
            naive = Some(p);
            let (t, p) = timed(1, || {
                Ok(pyramid::build(&r.maps, &r.residual, MipFilter::Refactor))
            })?;
            refactor_t.push(t);
            refactor = Some(p);
        }
        let (naive_t, refactor_t) = (median(naive_t), median(refactor_t));
        let (naive, refactor) = (naive.expect("a rep"), refactor.expect("a rep"));
        for (filter, t, pyr) in [
            (MipFilter::Refactor, refactor_t, &refactor),
            (MipFilter::Naive, naive_t, &naive),
        ] {
            for level in 1..=4u32.min(pyr.levels.len() as u32 - 1) {
                let rmse = pyramid::mip_error(&pyr.levels, level, &held);
                let mut row = Row::new(
                    "mip",
                    r.scene.name(),
                    r.maps.width,
                    o.reference_lights,
                    format!("filter={filter} level={level}"),
                )
                .timed("naive pyramid", t, naive_t, o.reps.max(1));
                row.rmse = rmse;
                row.psnr_db = 20.0 * (255.0 / rmse).log10();
                rows.push(row);
            }
        }
    }
    Ok(())
}
