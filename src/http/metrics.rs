//! Prometheus text metrics: requests and latency by route, jobs by state,
//! cache hits and misses, the CPU pool. Hand-rolled (a few counters and one
//! histogram family) to avoid a metrics framework for so little.

use std::collections::BTreeMap;
use std::fmt::Write;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::Duration;

use super::cache::ByteLru;
use crate::store::JobState;

/// Upper bounds (seconds) of the latency histogram buckets.
const BUCKETS: [f64; 12] = [
    0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 10.0,
];

#[derive(Default)]
struct Histogram {
    counts: [u64; BUCKETS.len()],
    count: u64,
    sum: f64,
}

#[derive(Default)]
struct Inner {
    /// (route, method, status) → requests.
    requests: BTreeMap<(String, String, u16), u64>,
    /// route → latency.
    latency: BTreeMap<String, Histogram>,
}

/// The counters of one server.
#[derive(Default)]
pub struct Metrics {
    inner: Mutex<Inner>,
    /// Where the time of biquadratic relit responses goes.
    pub relit: RelitStages,
}

/// Which path a relit response took: `Cold` decoded at least one stored
/// tile, `Decoded` found every core in the decoded-tile cache.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RelitPath {
    Cold = 0,
    Decoded = 1,
}

impl RelitPath {
    const ALL: [RelitPath; 2] = [RelitPath::Cold, RelitPath::Decoded];
    fn name(self) -> &'static str {
        match self {
            RelitPath::Cold => "cold",
            RelitPath::Decoded => "decoded",
        }
    }
}

/// The stages of a computed relit response (`http::render::relit`), in order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RelitStage {
    /// Claiming the tiles: decoded-cache lookups, single-flight registration,
    /// the stored payloads' reads when the store is remote.
    Claim = 0,
    /// From the CPU task's creation to its start (pool admission, a thread).
    Queue = 1,
    /// Reading (a local file) and decoding the tiles this request leads.
    Decode = 2,
    /// Relighting the cores into samples.
    Relight = 3,
    /// Encoding the samples (JPEG, PNG, WebP, EXR).
    Encode = 4,
    /// Hashing the body for its ETag.
    Hash = 5,
}

impl RelitStage {
    /// Every stage, in the order of their indexes.
    pub const ALL: [RelitStage; 6] = [
        RelitStage::Claim,
        RelitStage::Queue,
        RelitStage::Decode,
        RelitStage::Relight,
        RelitStage::Encode,
        RelitStage::Hash,
    ];
    fn name(self) -> &'static str {
        match self {
            RelitStage::Claim => "claim",
            RelitStage::Queue => "queue",
            RelitStage::Decode => "decode",
            RelitStage::Relight => "relight",
            RelitStage::Encode => "encode",
            RelitStage::Hash => "hash",
        }
    }
}

/// Total time per path and stage of the relit responses computed (not
/// those answered from the relit cache), with their counts: the server's
/// own profile of a relit tile (README, "Serving"), lock-free so that
/// measuring costs a few atomic adds per response.
#[derive(Default)]
pub struct RelitStages {
    nanos: [[AtomicU64; RelitStage::ALL.len()]; RelitPath::ALL.len()],
    responses: [AtomicU64; RelitPath::ALL.len()],
}

/// A copy of [`RelitStages`] at one moment; differences of two give a phase's share.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RelitStagesSnapshot {
    pub nanos: [[u64; RelitStage::ALL.len()]; RelitPath::ALL.len()],
    pub responses: [u64; RelitPath::ALL.len()],
}

impl RelitStages {
    /// Adds one computed response's stage times.
    pub fn record(&self, path: RelitPath, stages: &[(RelitStage, Duration)]) {
        let row = &self.nanos[path as usize];
        for &(stage, d) in stages {
            row[stage as usize].fetch_add(d.as_nanos().min(u64::MAX as u128) as u64, Ordering::Relaxed);
        }
        self.responses[path as usize].fetch_add(1, Ordering::Relaxed);
    }

    pub fn snapshot(&self) -> RelitStagesSnapshot {
        let mut s = RelitStagesSnapshot::default();
        for (p, row) in self.nanos.iter().enumerate() {
            for (i, n) in row.iter().enumerate() {
                s.nanos[p][i] = n.load(Ordering::Relaxed);
            }
            s.responses[p] = self.responses[p].load(Ordering::Relaxed);
        }
        s
    }
}

impl RelitStagesSnapshot {
    /// What happened between `earlier` and this snapshot.
    pub fn since(&self, earlier: &RelitStagesSnapshot) -> RelitStagesSnapshot {
        let mut d = *self;
        for p in 0..d.nanos.len() {
            for i in 0..d.nanos[p].len() {
                d.nanos[p][i] = d.nanos[p][i].saturating_sub(earlier.nanos[p][i]);
            }
            d.responses[p] = d.responses[p].saturating_sub(earlier.responses[p]);
        }
        d
    }

    /// Responses of a path.
    pub fn responses(&self, path: RelitPath) -> u64 {
        self.responses[path as usize]
    }

    /// Mean milliseconds per response of one stage on one path (0 without responses).
    pub fn mean_ms(&self, path: RelitPath, stage: RelitStage) -> f64 {
        let n = self.responses[path as usize];
        if n == 0 {
            return 0.0;
        }
        self.nanos[path as usize][stage as usize] as f64 / n as f64 / 1e6
    }

    /// Mean milliseconds per response of every stage of a path, in stage order.
    pub fn stage_means_ms(&self, path: RelitPath) -> Vec<(&'static str, f64)> {
        RelitStage::ALL
            .iter()
            .map(|&s| (s.name(), self.mean_ms(path, s)))
            .collect()
    }
}

/// What a cache reports.
pub trait CacheStats {
    fn stats(&self) -> (&'static str, u64, u64, usize, u64, u64);
}

impl<K: Clone + Eq + std::hash::Hash, V: Clone> CacheStats for ByteLru<K, V> {
    /// (name, hits, misses, entries, bytes, capacity)
    fn stats(&self) -> (&'static str, u64, u64, usize, u64, u64) {
        let (entries, bytes) = self.usage();
        (
            self.name(),
            self.hits(),
            self.misses(),
            entries,
            bytes,
            self.capacity(),
        )
    }
}

impl CacheStats for crate::relit::SparePlanes {
    /// (name, spares taken, decodes that found none, spares, bytes, budget)
    fn stats(&self) -> (&'static str, u64, u64, usize, u64, u64) {
        let (spares, bytes) = self.usage();
        (
            "spare_cores",
            self.taken(),
            self.missed(),
            spares,
            bytes as u64,
            self.budget() as u64,
        )
    }
}

/// Escapes a label value.
fn label(v: &str) -> String {
    v.replace('\\', "\\\\").replace('"', "\\\"").replace('\n', "\\n")
}

impl Metrics {
    pub fn record(&self, route: &str, method: &str, status: u16, seconds: f64) {
        let mut inner = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        *inner
            .requests
            .entry((route.to_string(), method.to_string(), status))
            .or_default() += 1;
        let h = inner.latency.entry(route.to_string()).or_default();
        for (i, bound) in BUCKETS.iter().enumerate() {
            if seconds <= *bound {
                h.counts[i] += 1;
            }
        }
        h.count += 1;
        h.sum += seconds;
    }

    /// The exposition text. `jobs` is `None` when the database could not
    /// count them: then `relume_database_up` is 0 and no job gauge is written.
    pub fn render(
        &self,
        jobs: Option<&[(JobState, u64)]>,
        caches: &[&dyn CacheStats],
        cpu: (usize, usize, u64),
    ) -> String {
        let mut out = String::new();
        let inner = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        out.push_str("# HELP relume_http_requests_total HTTP requests by route, method and status.\n");
        out.push_str("# TYPE relume_http_requests_total counter\n");
        for ((route, method, status), n) in &inner.requests {
            let _ = writeln!(
                out,
                "relume_http_requests_total{{route=\"{}\",method=\"{}\",status=\"{status}\"}} {n}",
                label(route),
                label(method)
            );
        }
        out.push_str("# HELP relume_http_request_duration_seconds Latency of HTTP requests by route.\n");
        out.push_str("# TYPE relume_http_request_duration_seconds histogram\n");
        for (route, h) in &inner.latency {
            let r = label(route);
            for (i, bound) in BUCKETS.iter().enumerate() {
                let _ = writeln!(
                    out,
                    "relume_http_request_duration_seconds_bucket{{route=\"{r}\",le=\"{bound}\"}} {}",
                    h.counts[i]
                );
            }
            let _ = writeln!(
                out,
                "relume_http_request_duration_seconds_bucket{{route=\"{r}\",le=\"+Inf\"}} {}",
                h.count
            );
            let _ = writeln!(
                out,
                "relume_http_request_duration_seconds_sum{{route=\"{r}\"}} {}",
                h.sum
            );
            let _ = writeln!(
                out,
                "relume_http_request_duration_seconds_count{{route=\"{r}\"}} {}",
                h.count
            );
        }
        drop(inner);
        out.push_str(
            "# HELP relume_database_up 1 if the metadata database answered this scrape, else 0.\n\
             # TYPE relume_database_up gauge\n",
        );
        let _ = writeln!(out, "relume_database_up {}", u8::from(jobs.is_some()));
        if let Some(jobs) = jobs {
            out.push_str("# HELP relume_jobs Fit jobs by state.\n# TYPE relume_jobs gauge\n");
            for state in JobState::ALL {
                let n = jobs.iter().find(|(s, _)| *s == state).map_or(0, |(_, n)| *n);
                let _ = writeln!(out, "relume_jobs{{state=\"{}\"}} {n}", state.as_str());
            }
        }
        out.push_str("# HELP relume_cache_hits_total Cache hits.\n# TYPE relume_cache_hits_total counter\n");
        let stats: Vec<_> = caches.iter().map(|c| c.stats()).collect();
        for (name, hits, ..) in &stats {
            let _ = writeln!(out, "relume_cache_hits_total{{cache=\"{name}\"}} {hits}");
        }
        out.push_str(
            "# HELP relume_cache_misses_total Cache misses.\n# TYPE relume_cache_misses_total counter\n",
        );
        for (name, _, misses, ..) in &stats {
            let _ = writeln!(out, "relume_cache_misses_total{{cache=\"{name}\"}} {misses}");
        }
        out.push_str(
            "# HELP relume_cache_bytes Bytes held by each cache.\n# TYPE relume_cache_bytes gauge\n",
        );
        for (name, _, _, _, bytes, _) in &stats {
            let _ = writeln!(out, "relume_cache_bytes{{cache=\"{name}\"}} {bytes}");
        }
        out.push_str(
            "# HELP relume_cache_entries Entries held by each cache.\n# TYPE relume_cache_entries gauge\n",
        );
        for (name, _, _, entries, ..) in &stats {
            let _ = writeln!(out, "relume_cache_entries{{cache=\"{name}\"}} {entries}");
        }
        let (running, admitted, rejected) = cpu;
        out.push_str(
            "# HELP relume_cpu_tasks_running CPU tasks running.\n# TYPE relume_cpu_tasks_running gauge\n",
        );
        let _ = writeln!(out, "relume_cpu_tasks_running {running}");
        out.push_str(
            "# HELP relume_cpu_tasks_waiting CPU tasks waiting for a thread.\n# TYPE relume_cpu_tasks_waiting gauge\n",
        );
        let _ = writeln!(
            out,
            "relume_cpu_tasks_waiting {}",
            admitted.saturating_sub(running)
        );
        out.push_str(
            "# HELP relume_overloaded_total Requests refused because the CPU pool was full.\n\
             # TYPE relume_overloaded_total counter\n",
        );
        let _ = writeln!(out, "relume_overloaded_total {rejected}");
        let relit = self.relit.snapshot();
        out.push_str(
            "# HELP relume_relit_stage_seconds_total Time of computed relit responses by path \
             (cold: decoded a stored tile; decoded: every tile cached) and stage.\n\
             # TYPE relume_relit_stage_seconds_total counter\n",
        );
        for path in RelitPath::ALL {
            for stage in RelitStage::ALL {
                let _ = writeln!(
                    out,
                    "relume_relit_stage_seconds_total{{path=\"{}\",stage=\"{}\"}} {}",
                    path.name(),
                    stage.name(),
                    relit.nanos[path as usize][stage as usize] as f64 / 1e9
                );
            }
        }
        out.push_str(
            "# HELP relume_relit_responses_total Computed relit responses by path.\n\
             # TYPE relume_relit_responses_total counter\n",
        );
        for path in RelitPath::ALL {
            let _ = writeln!(
                out,
                "relume_relit_responses_total{{path=\"{}\"}} {}",
                path.name(),
                relit.responses[path as usize]
            );
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn renders_counters_histograms_and_gauges() {
        let m = Metrics::default();
        m.record("/v1/jobs/{id}", "GET", 200, 0.003);
        m.record("/v1/jobs/{id}", "GET", 200, 0.2);
        m.record("/v1/jobs/{id}", "GET", 404, 20.0);
        let cache: ByteLru<u32, u32> = ByteLru::new("relit", 100);
        cache.insert(1, 1, 10);
        cache.get(&1);
        cache.get(&2);
        let text = m.render(Some(&[(JobState::Running, 2)]), &[&cache], (1, 3, 4));
        let has = |line: &str| assert!(text.lines().any(|l| l == line), "missing {line}\n{text}");
        has("relume_http_requests_total{route=\"/v1/jobs/{id}\",method=\"GET\",status=\"200\"} 2");
        has("relume_http_requests_total{route=\"/v1/jobs/{id}\",method=\"GET\",status=\"404\"} 1");
        has("relume_http_request_duration_seconds_bucket{route=\"/v1/jobs/{id}\",le=\"0.0025\"} 0");
        has("relume_http_request_duration_seconds_bucket{route=\"/v1/jobs/{id}\",le=\"0.005\"} 1");
        has("relume_http_request_duration_seconds_bucket{route=\"/v1/jobs/{id}\",le=\"0.25\"} 2");
        has("relume_http_request_duration_seconds_bucket{route=\"/v1/jobs/{id}\",le=\"10\"} 2");
        has("relume_http_request_duration_seconds_bucket{route=\"/v1/jobs/{id}\",le=\"+Inf\"} 3");
        has("relume_http_request_duration_seconds_count{route=\"/v1/jobs/{id}\"} 3");
        has("relume_jobs{state=\"running\"} 2");
        has("relume_jobs{state=\"queued\"} 0");
        has("relume_cache_hits_total{cache=\"relit\"} 1");
        has("relume_cache_misses_total{cache=\"relit\"} 1");
        has("relume_cache_bytes{cache=\"relit\"} 10");
        has("relume_cpu_tasks_running 1");
        has("relume_cpu_tasks_waiting 2");
        has("relume_overloaded_total 4");
        has("relume_database_up 1");
    }

    #[test]
    fn a_failed_job_count_says_so_instead_of_zero_jobs() {
        let m = Metrics::default();
        let text = m.render(None, &[], (0, 0, 0));
        assert!(text.lines().any(|l| l == "relume_database_up 0"), "{text}");
        assert!(!text.contains("relume_jobs"), "{text}");
        assert!(text.lines().any(|l| l == "relume_overloaded_total 0"), "{text}");
    }

    #[test]
    fn relit_stages_add_up_per_path_and_render_in_seconds() {
        let m = Metrics::default();
        let ms = Duration::from_millis;
        m.relit.record(
            RelitPath::Cold,
            &[(RelitStage::Decode, ms(3)), (RelitStage::Encode, ms(1))],
        );
        let before = m.relit.snapshot();
        m.relit.record(
            RelitPath::Cold,
            &[(RelitStage::Decode, ms(5)), (RelitStage::Relight, ms(2))],
        );
        m.relit.record(RelitPath::Decoded, &[(RelitStage::Encode, ms(4))]);
        let all = m.relit.snapshot();
        assert_eq!(all.responses(RelitPath::Cold), 2);
        assert_eq!(all.mean_ms(RelitPath::Cold, RelitStage::Decode), 4.0);
        assert_eq!(all.mean_ms(RelitPath::Cold, RelitStage::Encode), 0.5);
        assert_eq!(all.mean_ms(RelitPath::Cold, RelitStage::Hash), 0.0);
        let phase = all.since(&before);
        assert_eq!(phase.responses(RelitPath::Cold), 1);
        assert_eq!(phase.mean_ms(RelitPath::Cold, RelitStage::Decode), 5.0);
        assert_eq!(phase.mean_ms(RelitPath::Cold, RelitStage::Encode), 0.0);
        assert_eq!(phase.mean_ms(RelitPath::Decoded, RelitStage::Encode), 4.0);
        assert_eq!(
            phase.stage_means_ms(RelitPath::Decoded),
            vec![
                ("claim", 0.0),
                ("queue", 0.0),
                ("decode", 0.0),
                ("relight", 0.0),
                ("encode", 4.0),
                ("hash", 0.0)
            ]
        );
        // no responses: means are 0, not NaN
        assert_eq!(
            before.since(&all).mean_ms(RelitPath::Decoded, RelitStage::Encode),
            0.0
        );
        let text = m.render(None, &[], (0, 0, 0));
        let has = |line: &str| assert!(text.lines().any(|l| l == line), "missing {line}\n{text}");
        has("relume_relit_stage_seconds_total{path=\"cold\",stage=\"decode\"} 0.008");
        has("relume_relit_stage_seconds_total{path=\"decoded\",stage=\"encode\"} 0.004");
        has("relume_relit_stage_seconds_total{path=\"decoded\",stage=\"claim\"} 0");
        has("relume_relit_responses_total{path=\"cold\"} 2");
        has("relume_relit_responses_total{path=\"decoded\"} 1");
    }
}
