//! In-process notification that a job row changed, so that progress streams
//! (Server-Sent Events) re-read the row at once instead of polling fast. The
//! row in the database stays the truth: a listener that misses notifications
//! (lagging, or a job run by another process) still re-reads it on a timer.

use tokio::sync::broadcast;
use uuid::Uuid;

/// Broadcasts the ids of jobs whose rows changed.
#[derive(Clone)]
pub struct JobEvents {
    tx: broadcast::Sender<Uuid>,
}

impl Default for JobEvents {
    fn default() -> Self {
        JobEvents::new()
    }
}

impl JobEvents {
    pub fn new() -> JobEvents {
        // Bounded: a slow listener lags and re-reads, it never holds memory.
        let (tx, _) = broadcast::channel(256);
        JobEvents { tx }
    }

    pub fn notify(&self, job: Uuid) {
        let _ = self.tx.send(job);
    }

    pub fn subscribe(&self) -> broadcast::Receiver<Uuid> {
        self.tx.subscribe()
    }
}
