//! What is known about a job only while it runs: its cancel flag, its latest
//! progress and the section profiles computed so far.
//!
//! Each live job has one [`tokio::sync::watch`] channel holding a
//! [`LiveState`]. A watch channel keeps only the latest value, which is what a
//! progress display wants: a slow watcher skips intermediate progress instead
//! of falling behind, and a watcher that subscribes late sees the current
//! value at once. Profiles must not be skipped, so the state keeps *all* of
//! them in an append-only list and each watcher remembers how many it has
//! sent.
//!
//! The [`Hub`] maps job ids to live jobs through weak references: an entry
//! lives exactly as long as someone (the worker running the job, or a
//! watcher waiting for it) holds it, so nothing has to be cleaned up when a
//! job ends. The database stays the source of truth; the hub only adds what
//! happens between two database writes.

use std::collections::HashMap;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex, Weak};

use mpflow_solver::{Progress, SectionSample};
use tokio::sync::watch;

/// The live part of a job.
#[derive(Debug, Clone, Default)]
pub struct LiveState {
    /// A worker has claimed the job.
    pub running: bool,
    /// Latest progress.
    pub progress: Option<Progress>,
    /// Every section sample so far, in order.
    pub sections: Vec<Arc<SectionSample>>,
    /// The job has left RUNNING (final, or back in the queue): read the store.
    pub ended: bool,
}

/// One live job.
#[derive(Debug)]
pub struct LiveJob {
    /// Raised to stop the solver at its next step.
    pub cancel: Arc<AtomicBool>,
    /// Raised with `cancel` by CancelJob: the stop is the client's, not a
    /// shutdown's, so the job ends CANCELLED instead of going back to the queue.
    pub user_cancel: AtomicBool,
    /// Latest state; watchers subscribe to it.
    pub state: watch::Sender<LiveState>,
}

impl LiveJob {
    fn new() -> LiveJob {
        LiveJob {
            cancel: Arc::new(AtomicBool::new(false)),
            user_cancel: AtomicBool::new(false),
            state: watch::Sender::new(LiveState::default()),
        }
    }
}

/// Live jobs by id.
#[derive(Debug, Default)]
pub struct Hub {
    jobs: Mutex<HashMap<i64, Weak<LiveJob>>>,
}

impl Hub {
    /// The live job of `id`, created if nobody holds one.
    pub fn get_or_create(&self, id: i64) -> Arc<LiveJob> {
        let mut jobs = self.jobs.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(job) = jobs.get(&id).and_then(Weak::upgrade) {
            return job;
        }
        if jobs.len() > 64 {
            jobs.retain(|_, w| w.strong_count() > 0);
        }
        let job = Arc::new(LiveJob::new());
        jobs.insert(id, Arc::downgrade(&job));
        job
    }

    /// The live job of `id`, if someone holds one.
    pub fn get(&self, id: i64) -> Option<Arc<LiveJob>> {
        self.jobs.lock().unwrap_or_else(|p| p.into_inner()).get(&id).and_then(Weak::upgrade)
    }

    /// Every live job that is running (for shutdown).
    pub fn running(&self) -> Vec<Arc<LiveJob>> {
        let jobs = self.jobs.lock().unwrap_or_else(|p| p.into_inner());
        jobs.values().filter_map(Weak::upgrade).filter(|j| j.state.borrow().running).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn entries_live_while_held() {
        let hub = Hub::default();
        let a = hub.get_or_create(1);
        assert!(Arc::ptr_eq(&a, &hub.get_or_create(1)));
        a.state.send_modify(|s| s.running = true);
        assert_eq!(hub.running().len(), 1);
        drop(a);
        assert!(hub.get(1).is_none());
        assert!(hub.running().is_empty());
    }
}
