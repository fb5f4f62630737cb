//! The serving benchmark's code path on a tiny texture with very short phases,
//! so that it cannot rot. Only what the run measures is asserted: every phase
//! ran requests without errors, every figure is a finite positive number, the
//! report carries the settings it was given, and the Markdown shows each
//! figure. Whether a target is met depends on the machine, so no verdict is
//! asserted here (the verdict rule itself is tested on fixed reports in
//! `src/bench/serve.rs`). It runs once with the in-process clients and once
//! with wrk, the external load generator (`.ci/run` installs it; with `CI`
//! set a missing wrk fails the test instead of skipping it).

use relume::bench::serve::LoadGenerator;

fn positive(name: &str, v: f64) {
    assert!(v.is_finite() && v > 0.0, "{name} = {v}");
}

#[test]
fn the_serving_benchmark_runs_on_a_tiny_texture_with_in_process_clients() {
    run_tiny(LoadGenerator::InProcess);
}

#[test]
fn the_serving_benchmark_runs_on_a_tiny_texture_with_wrk() {
    match LoadGenerator::detect() {
        LoadGenerator::InProcess if std::env::var_os("CI").is_some() => {
            panic!("CI is set but wrk is not on the PATH (apt-get install wrk)")
        }
        LoadGenerator::InProcess => eprintln!("SKIPPED: no wrk on the PATH"),
        wrk => run_tiny(wrk),
    }
}

fn run_tiny(load: LoadGenerator) {
    let wrk = load != LoadGenerator::InProcess;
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
        cold_preview_width: 64,
        clients: 3,
        work: work.path().to_path_buf(),
        load,
        spare_bytes: relume::http::CacheSizes::default().spare_bytes,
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
        positive(&format!("{phase} p50"), l.p50_ms);
        positive(&format!("{phase} per second"), l.per_second);
        assert!(l.p99_ms.is_finite() && l.p99_ms >= l.p50_ms, "{phase}: {l:?}");
    }
    for (name, v) in [
        ("floor", r.floor_ms),
        ("evaluate", r.evaluate_ms),
        ("decode", r.decode_ms),
        ("decode, each tile once", r.decode_new_ms),
        ("decode, each tile once, into a spare", r.decode_spare_ms),
        ("zstd alone", r.zstd_ms),
        ("read", r.read_ms),
        ("relight8", r.relight8_ms),
        ("preview large", r.preview_large_ms),
        ("preview small", r.preview_small_ms),
        ("cold preview", r.cold_preview_ms),
        ("floor throughput", r.floor_throughput),
    ] {
        positive(name, v);
    }
    // The server runs in this process: its resident memory is measured.
    if cfg!(target_os = "linux") {
        assert!(r.rss_mib > 0.0 && r.peak_rss_mib >= r.rss_mib, "{r:?}");
    }
    assert_eq!(
        (r.clients, r.size, r.tile, r.quality, r.cores > 0),
        (3, 64, 32, 90, true)
    );
    assert_eq!((r.preview_large, r.preview_small, r.preview_width), (128, 32, 32));
    assert!((r.phase_seconds - 0.3).abs() < 1e-9, "{}", r.phase_seconds);
    // cores ÷ floor, as the report states
    let expected = r.cores as f64 / (r.floor_ms / 1e3);
    assert!((r.floor_throughput - expected).abs() <= 1e-9 * expected);

    // The server's own profile: every cold-tile response decoded (a new tile
    // each), every decoded-phase response found its core cached; in-flight
    // requests at a phase's end are computed but not counted by the client.
    for (phase, p, l) in [
        ("cold tile", &r.cold_tile_stages, &r.cold_tile),
        ("decoded", &r.cold_stages, &r.cold),
    ] {
        assert!(
            p.responses as usize >= l.requests - l.errors && p.responses > 0,
            "{phase}: {p:?} {l:?}"
        );
        let names: Vec<&str> = p.stages_ms.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(
            names,
            ["claim", "queue", "decode", "relight", "encode", "hash"],
            "{phase}"
        );
        for (n, ms) in &p.stages_ms {
            assert!(ms.is_finite() && *ms >= 0.0, "{phase} {n}: {ms}");
        }
        let stage = |n: &str| p.stages_ms.iter().find(|(m, _)| m == n).unwrap().1;
        assert!(stage("relight") > 0.0 && stage("encode") > 0.0, "{phase}: {p:?}");
    }
    let decode = |p: &relume::bench::serve::StageProfile| p.stages_ms[2].1;
    assert!(decode(&r.cold_tile_stages) > decode(&r.cold_stages), "{r:?}");

    let md = relume::bench::serve::markdown(&r);
    assert!(md.contains("| tiles never requested before | "), "{md}");
    for l in [&r.cold, &r.warm, &r.concurrent] {
        let row = format!(
            "| {} | {} | {:.3} | {:.3} |",
            l.requests, l.errors, l.p50_ms, l.p99_ms
        );
        assert!(md.contains(&row), "missing {row}\n{md}");
    }
    let targets = relume::bench::serve::targets(&r);
    assert_eq!(targets.len(), 5);
    assert_eq!(r.load_generator.starts_with("wrk"), wrk, "{}", r.load_generator);
    for t in &targets {
        assert!(
            md.contains(&format!("| {} | {} | {} |", t.name, t.measured, t.limit)),
            "{md}"
        );
    }
    // The captures were written to the work folder (reused by later runs),
    // and wrk's script beside them.
    assert_eq!(
        std::fs::read_dir(work.path()).unwrap().count(),
        if wrk { 4 } else { 3 }
    );
}
