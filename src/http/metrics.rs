//! Prometheus text metrics: requests and latency by route, jobs by state,
//! cache hits and misses, the CPU pool. Hand-rolled (a few counters and one
//! histogram family) to avoid a metrics framework for so little.

use std::collections::BTreeMap;
use std::fmt::Write;
use std::sync::Mutex;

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
}
