//! The bounded pool for CPU-heavy request work (decoding tiles, relighting,
//! encoding images): at most `threads` tasks run at once on tokio's blocking
//! threads, at most `queue` more wait; past that, requests are refused at once
//! (503 `overloaded`) instead of queueing without bound. A flood of relight
//! requests therefore raises latency up to a point, then sheds load, and
//! memory stays bounded by (threads + queue) × the per-request limits: waiting
//! requests hold no buffers yet.

use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;

use tokio::sync::Semaphore;

/// Why a task did not run to completion.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CpuError {
    /// Every thread is busy and the wait queue is full.
    #[error("the server is busy ({running} running, {waiting} waiting); retry shortly")]
    Overloaded { running: usize, waiting: usize },
    /// The task panicked (a bug); the panic message is logged.
    #[error("a request task failed unexpectedly")]
    Panicked,
}

struct Inner {
    permits: Semaphore,
    threads: usize,
    queue: usize,
    /// Tasks admitted (running or waiting).
    admitted: AtomicUsize,
    rejected: AtomicU64,
}

/// Cheap to clone; all clones share the limits.
#[derive(Clone)]
pub struct CpuPool {
    inner: Arc<Inner>,
}

/// Returns the admission slot when the task ends or its request is dropped.
struct Admission<'a>(&'a Inner);

impl Drop for Admission<'_> {
    fn drop(&mut self) {
        self.0.admitted.fetch_sub(1, Ordering::AcqRel);
    }
}

impl CpuPool {
    pub fn new(threads: usize, queue: usize) -> CpuPool {
        let threads = threads.max(1);
        CpuPool {
            inner: Arc::new(Inner {
                permits: Semaphore::new(threads),
                threads,
                queue,
                admitted: AtomicUsize::new(0),
                rejected: AtomicU64::new(0),
            }),
        }
    }

    /// Runs `task` on a blocking thread once a permit is free.
    pub async fn run<T, F>(&self, task: F) -> Result<T, CpuError>
    where
        T: Send + 'static,
        F: FnOnce() -> T + Send + 'static,
    {
        let inner = &*self.inner;
        let before = inner.admitted.fetch_add(1, Ordering::AcqRel);
        let admission = Admission(inner);
        if before >= inner.threads + inner.queue {
            inner.rejected.fetch_add(1, Ordering::Relaxed);
            let running = inner.threads - inner.permits.available_permits();
            return Err(CpuError::Overloaded {
                running,
                waiting: before.saturating_sub(running),
            });
        }
        let permit = inner.permits.acquire().await.map_err(|_| CpuError::Panicked)?;
        let result = tokio::task::spawn_blocking(task).await;
        drop(permit);
        drop(admission);
        result.map_err(|e| {
            tracing::error!(error = %e, "CPU task panicked");
            CpuError::Panicked
        })
    }

    /// (running, admitted, rejected so far), for metrics.
    pub fn stats(&self) -> (usize, usize, u64) {
        let inner = &*self.inner;
        (
            inner.threads - inner.permits.available_permits(),
            inner.admitted.load(Ordering::Relaxed),
            inner.rejected.load(Ordering::Relaxed),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn runs_tasks_and_sheds_load_past_the_queue() {
        let pool = CpuPool::new(1, 1);
        assert_eq!(pool.run(|| 6 * 7).await, Ok(42));

        // Hold the only thread and the only queue slot, then ask for a third.
        let (release_tx, release_rx) = std::sync::mpsc::channel::<()>();
        let (started_tx, started_rx) = tokio::sync::oneshot::channel::<()>();
        let p = pool.clone();
        let first = tokio::spawn(async move {
            p.run(move || {
                let _ = started_tx.send(());
                release_rx.recv().unwrap();
                1
            })
            .await
        });
        started_rx.await.unwrap();
        let p = pool.clone();
        let second = tokio::spawn(async move { p.run(|| 2).await });
        // Wait until the second task is admitted (it waits for the permit).
        while pool.stats().1 < 2 {
            tokio::task::yield_now().await;
        }
        let third = pool.run(|| 3).await;
        assert_eq!(
            third,
            Err(CpuError::Overloaded {
                running: 1,
                waiting: 1
            })
        );
        release_tx.send(()).unwrap();
        assert_eq!(first.await.unwrap(), Ok(1));
        assert_eq!(second.await.unwrap(), Ok(2));
        assert_eq!(pool.stats(), (0, 0, 1));
        // Capacity is back.
        assert_eq!(pool.run(|| 4).await, Ok(4));
    }

    #[tokio::test]
    async fn a_panicking_task_is_an_error_not_a_crash() {
        let pool = CpuPool::new(1, 0);
        let r: Result<(), _> = pool.run(|| panic!("boom")).await;
        assert_eq!(r, Err(CpuError::Panicked));
        assert_eq!(pool.run(|| 1).await, Ok(1));
    }
}
