//! What `relume upload` shows while it works: on a terminal, a bar per
//! capture (bytes hashed, bytes sent, then the fit's progress and stage) and
//! one for the batch (indicatif); otherwise plain lines on stderr, one per
//! step, so logs of unattended runs stay readable.

use std::io::IsTerminal;
use std::sync::Arc;
use std::time::Duration;

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};

/// The batch's display.
#[derive(Clone)]
pub struct Reporter {
    multi: Option<MultiProgress>,
    batch: Option<ProgressBar>,
    /// Plain lines on stderr (not a terminal), unless quiet.
    plain: bool,
}

/// One capture's display.
pub struct CaptureBar {
    bar: Option<ProgressBar>,
    label: String,
    plain: bool,
    multi: Option<MultiProgress>,
    /// Last fit percentage printed as a plain line (every 25%).
    last_step: Arc<std::sync::atomic::AtomicU64>,
}

fn bytes_style() -> ProgressStyle {
    ProgressStyle::with_template(
        "{spinner} {prefix:30!} {msg:9} [{bar:30}] {bytes}/{total_bytes} {bytes_per_sec}",
    )
    .expect("static template")
    .progress_chars("=> ")
}

fn fit_style() -> ProgressStyle {
    ProgressStyle::with_template("{spinner} {prefix:30!} {msg:9} [{bar:30}] {percent:>3}%")
        .expect("static template")
        .progress_chars("=> ")
}

impl Reporter {
    /// Bars when stderr is a terminal (and `quiet` is false), else plain lines
    /// (none when `quiet`).
    pub fn new(captures: usize, quiet: bool) -> Reporter {
        if std::io::stderr().is_terminal() && !quiet {
            let multi = MultiProgress::with_draw_target(ProgressDrawTarget::stderr());
            let batch = multi.add(ProgressBar::new(captures as u64));
            batch.set_style(
                ProgressStyle::with_template("{prefix:32} [{bar:30}] {pos}/{len} captures {msg}")
                    .expect("static template")
                    .progress_chars("##-"),
            );
            batch.set_prefix("batch");
            Reporter {
                multi: Some(multi),
                batch: Some(batch),
                plain: false,
            }
        } else {
            Reporter {
                multi: None,
                batch: None,
                plain: !quiet,
            }
        }
    }

    /// A silent reporter (library use, tests).
    pub fn silent() -> Reporter {
        Reporter {
            multi: None,
            batch: None,
            plain: false,
        }
    }

    pub fn capture(&self, label: &str) -> CaptureBar {
        let bar = self.multi.as_ref().map(|m| {
            let b = m.insert_from_back(1, ProgressBar::new(0));
            b.set_style(bytes_style());
            b.set_prefix(label.to_string());
            b.enable_steady_tick(Duration::from_millis(200));
            b
        });
        CaptureBar {
            bar,
            label: label.to_string(),
            plain: self.plain,
            multi: self.multi.clone(),
            last_step: Arc::new(std::sync::atomic::AtomicU64::new(0)),
        }
    }

    /// A message above the bars (or a plain line).
    pub fn line(&self, text: &str) {
        match &self.multi {
            Some(m) => {
                let _ = m.println(text);
            }
            None if self.plain => eprintln!("{text}"),
            None => {}
        }
    }

    /// One capture is done; `summary` is the batch bar's message.
    pub fn done(&self, summary: &str) {
        if let Some(b) = &self.batch {
            b.inc(1);
            b.set_message(summary.to_string());
        }
    }

    pub fn finish(&self) {
        if let Some(b) = &self.batch {
            b.finish_and_clear();
        }
    }

    /// Runs `f` (which prints) with the bars hidden.
    pub fn suspend<R>(&self, f: impl FnOnce() -> R) -> R {
        match &self.multi {
            Some(m) => m.suspend(f),
            None => f(),
        }
    }

    /// The final line on stderr (also when not a terminal).
    pub fn summary(&self, text: &str) {
        if self.multi.is_some() || self.plain {
            eprintln!("{text}");
        }
    }
}

impl CaptureBar {
    fn plain_line(&self, text: &str) {
        if self.plain {
            eprintln!("{}: {text}", self.label);
        }
    }

    /// A byte phase (`hashing`, `uploading`) of `total` bytes begins.
    pub fn bytes_phase(&self, what: &str, total: u64) {
        if let Some(b) = &self.bar {
            b.set_style(bytes_style());
            b.set_message(what.to_string());
            b.set_length(total);
            b.set_position(0);
        }
        self.plain_line(&format!("{what} {total} bytes"));
    }

    /// `n` more bytes of the phase.
    pub fn inc(&self, n: u64) {
        if let Some(b) = &self.bar {
            b.inc(n);
        }
    }

    /// A progress handle that can move to a blocking task.
    pub fn incrementer(&self) -> impl FnMut(u64) + Send + 'static {
        let bar = self.bar.clone();
        move |n| {
            if let Some(b) = &bar {
                b.inc(n);
            }
        }
    }

    /// A state of the fit job.
    pub fn job(&self, state: &str, stage: &str, progress: f64) {
        if let Some(b) = &self.bar {
            b.set_style(fit_style());
            b.set_length(1000);
            b.set_position((progress.clamp(0.0, 1.0) * 1000.0) as u64);
            b.set_message(if state == "running" {
                stage.to_string()
            } else {
                state.to_string()
            });
        }
        if self.plain {
            use std::sync::atomic::Ordering;
            // A line on each change of state and every quarter of progress.
            let step = if state == "running" {
                1 + (progress.clamp(0.0, 1.0) * 4.0).floor() as u64
            } else {
                0
            };
            let key = step * 10 + state.len() as u64;
            if self.last_step.swap(key, Ordering::Relaxed) != key {
                self.plain_line(&format!("job {state} {stage} {:.0}%", progress * 100.0));
            }
        }
    }

    /// A retry is coming.
    pub fn retry(&self, what: &str, wait: Duration) {
        let text = format!("{what}; retrying in {:.1} s", wait.as_secs_f64());
        match (&self.bar, &self.multi) {
            (Some(_), Some(m)) => {
                let _ = m.println(format!("{}: {text}", self.label));
            }
            _ => self.plain_line(&text),
        }
    }

    /// The capture is done: its bar goes, its result line stays.
    pub fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
            if let Some(m) = &self.multi {
                m.remove(b);
            }
        }
    }
}
