//! The serving benchmark's code path on a tiny texture with very short phases,
//! so that it cannot rot. Timings are not asserted, only that every phase ran
//! its requests without errors and the report names every target.

#[test]
fn the_serving_benchmark_runs_on_a_tiny_texture() {
    let work = tempfile::tempdir().unwrap();
    let bench = relume::bench::serve::ServeBench {
        size: 64,
        tile: 32,
        preview_large: 128,
        preview_small: 32,
        preview_width: 32,
        lights: 6,
        quality: 90,
        phase: std::time::Duration::from_millis(300),
        clients: 3,
        work: work.path().to_path_buf(),
    };
    let r = relume::bench::serve::run(&bench).unwrap();
    for (phase, l) in [
        ("cold tile", &r.cold_tile),
        ("cold", &r.cold),
        ("warm", &r.warm),
        ("concurrent", &r.concurrent),
    ] {
        assert!(l.requests > 0, "{phase}: no requests");
        assert_eq!(l.errors, 0, "{phase}");
        assert!(l.p50_ms > 0.0 && l.p99_ms >= l.p50_ms, "{phase}: {l:?}");
    }
    assert!(r.floor_ms > 0.0 && r.evaluate_ms > 0.0);
    assert!(r.preview_large_ms > 0.0 && r.preview_small_ms > 0.0);
    // The server runs in this process: its resident memory is measured.
    if cfg!(target_os = "linux") {
        assert!(r.rss_mib > 0.0 && r.peak_rss_mib >= r.rss_mib, "{r:?}");
    }
    assert_eq!((r.clients, r.size, r.tile), (3, 64, 32));
    let targets = relume::bench::serve::targets(&r);
    assert_eq!(targets.len(), 4);
    let md = relume::bench::serve::markdown(&r);
    for t in &targets {
        assert!(md.contains(&t.name), "{md}");
    }
    assert_eq!(
        md.matches("**MET**").count() + md.matches("**MISSED**").count(),
        4,
        "{md}"
    );
    // The captures were written to the work folder (reused by later runs).
    assert_eq!(std::fs::read_dir(work.path()).unwrap().count(), 3);
}
