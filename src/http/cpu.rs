//! The bounded pool for CPU-heavy request work (decoding tiles, relighting,
//! encoding images): at most `threads` tasks run at once on tokio's blocking
//! threads, at most `queue` more wait; past that, requests are refused at once
//! (503 `overloaded`) instead of queueing without bound. A flood of relight
//! requests therefore raises latency up to a point, then sheds load, and
//! memory stays bounded by (threads + queue) × the per-request limits: waiting
//! requests hold no buffers yet. Tasks of one tile run in place on the
//! runtime worker instead ([`CpuPool::run_short`]), under the same limits.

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
        self.run_as(task, false).await
    }

    /// As [`CpuPool::run`] (the same admission and permit), for a task of one
    /// tile (a relit tile: well under a millisecond): run in place on the
    /// runtime worker that polls the request (`block_in_place`, which moves
    /// that worker's other tasks to a new worker thread), on a blocking
    /// thread when the runtime has one thread only. This saves the two
    /// hand-overs of `spawn_blocking`, a blocking thread's wake-up and then
    /// the request's: the decoded-tile p50 fell from 0.466 to 0.359 ms
    /// (medians of 3 alternating runs of `relume bench serve --size 4096`,
    /// README "Serving"), about 0.1 ms of the 0.157 ms the profile found
    /// beside HTTP.
    pub async fn run_short<T, F>(&self, task: F) -> Result<T, CpuError>
    where
        T: Send + 'static,
        F: FnOnce() -> T + Send + 'static,
    {
        self.run_as(task, true).await
    }

    async fn run_as<T, F>(&self, task: F, in_place: bool) -> Result<T, CpuError>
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
        let in_place = in_place
            && matches!(
                tokio::runtime::Handle::try_current().map(|h| h.runtime_flavor()),
                Ok(tokio::runtime::RuntimeFlavor::MultiThread)
            );
        let result = if in_place {
            tokio::task::block_in_place(|| {
                std::panic::catch_unwind(std::panic::AssertUnwindSafe(task)).map_err(|_| {
                    tracing::error!("CPU task panicked");
                    CpuError::Panicked
                })
            })
        } else {
            tokio::task::spawn_blocking(task).await.map_err(|e| {
                tracing::error!(error = %e, "CPU task panicked");
                CpuError::Panicked
            })
        };
        drop(permit);
        drop(admission);
        result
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

    /// Runs a task on `pool` that holds its thread until the returned sender
    /// is sent to (then it returns 1); returns once the task has started.
    async fn hold_the_thread(
        pool: &CpuPool,
    ) -> (
        std::sync::mpsc::Sender<()>,
        tokio::task::JoinHandle<Result<i32, CpuError>>,
    ) {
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
        (release_tx, first)
    }

    #[tokio::test]
    async fn runs_tasks_and_sheds_load_past_the_queue() {
        let pool = CpuPool::new(1, 1);
        assert_eq!(pool.run(|| 6 * 7).await, Ok(42));

        // Hold the only thread and the only queue slot, then ask for a third.
        let (release_tx, first) = hold_the_thread(&pool).await;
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

    /// Short tasks in place (a multi-thread runtime) and on a blocking
    /// thread (a current-thread one): the same answers, the same admission,
    /// a panic an error.
    #[test]
    fn short_tasks_run_in_place_under_the_same_limits() {
        for multi in [true, false] {
            let rt = if multi {
                tokio::runtime::Builder::new_multi_thread()
                    .worker_threads(2)
                    .build()
            } else {
                tokio::runtime::Builder::new_current_thread().build()
            }
            .unwrap();
            rt.block_on(async {
                let pool = CpuPool::new(1, 0);
                // on a runtime worker, as a request's handler is
                let p = pool.clone();
                tokio::spawn(async move {
                    assert_eq!(p.run_short(|| 6 * 7).await, Ok(42), "multi {multi}");
                    let r: Result<(), _> = p.run_short(|| panic!("boom")).await;
                    assert_eq!(r, Err(CpuError::Panicked), "multi {multi}");
                })
                .await
                .unwrap();
                // hold the only thread: a short task is refused as any other
                let (release_tx, first) = hold_the_thread(&pool).await;
                assert_eq!(
                    pool.run_short(|| 2).await,
                    Err(CpuError::Overloaded {
                        running: 1,
                        waiting: 0
                    }),
                    "multi {multi}"
                );
                release_tx.send(()).unwrap();
                assert_eq!(first.await.unwrap(), Ok(1));
                assert_eq!(pool.stats(), (0, 0, 1), "multi {multi}");
            });
        }
    }

    #[tokio::test]
    async fn a_panicking_task_is_an_error_not_a_crash() {
        let pool = CpuPool::new(1, 0);
        let r: Result<(), _> = pool.run(|| panic!("boom")).await;
        assert_eq!(r, Err(CpuError::Panicked));
        assert_eq!(pool.run(|| 1).await, Ok(1));
    }
}
