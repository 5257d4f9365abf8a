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
//!
//! The state is fed by this server's worker when the job runs here, or by a
//! follower ([`super::follow`]) that polls the store when another server runs
//! it: watchers read the same channel either way.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, Weak};

use tokio::sync::watch;

use super::proto as pb;

/// The live part of a job.
#[derive(Debug, Clone, Default)]
pub struct LiveState {
    /// Counts the runs of the job seen here: a new run starts a new generation
    /// (its sections start from none), so watchers never mix two runs.
    pub generation: u64,
    /// A worker (here or on another server) has claimed the job.
    pub running: bool,
    /// Latest progress.
    pub progress: Option<pb::Progress>,
    /// Every section profile of the current run so far, in order.
    pub sections: Vec<Arc<pb::SectionProfile>>,
    /// The job has left RUNNING (final, or back in the queue): read the store.
    pub ended: bool,
}

/// One live job.
#[derive(Debug)]
pub struct LiveJob {
    /// Job id.
    pub id: i64,
    /// Raised to stop the solver at its next step.
    pub cancel: Arc<AtomicBool>,
    /// Raised with `cancel` by a cancel request (here or through the store):
    /// the stop is the client's, not a shutdown's, so the job ends CANCELLED
    /// instead of going back to the queue.
    pub user_cancel: AtomicBool,
    /// Raised with `cancel` when this server lost the job's lease (another
    /// server now runs it): the stopped run stores nothing.
    pub lost: AtomicBool,
    /// A worker of this server runs the job.
    pub local: AtomicBool,
    /// A follower task feeds [`LiveJob::state`] from the store.
    pub following: AtomicBool,
    /// Latest state; watchers subscribe to it.
    pub state: watch::Sender<LiveState>,
}

impl LiveJob {
    fn new(id: i64) -> LiveJob {
        LiveJob {
            id,
            cancel: Arc::new(AtomicBool::new(false)),
            user_cancel: AtomicBool::new(false),
            lost: AtomicBool::new(false),
            local: AtomicBool::new(false),
            following: AtomicBool::new(false),
            state: watch::Sender::new(LiveState::default()),
        }
    }

    /// Stops the run at its next step because a client cancelled it.
    pub fn cancel_by_client(&self) {
        self.user_cancel.store(true, Ordering::SeqCst);
        self.cancel.store(true, Ordering::SeqCst);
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
        let job = Arc::new(LiveJob::new(id));
        jobs.insert(id, Arc::downgrade(&job));
        job
    }

    /// The live job of `id`, if someone holds one.
    pub fn get(&self, id: i64) -> Option<Arc<LiveJob>> {
        self.jobs.lock().unwrap_or_else(|p| p.into_inner()).get(&id).and_then(Weak::upgrade)
    }

    /// Every job a worker of this server runs (for shutdown and the heartbeat).
    pub fn running(&self) -> Vec<Arc<LiveJob>> {
        let jobs = self.jobs.lock().unwrap_or_else(|p| p.into_inner());
        jobs.values().filter_map(Weak::upgrade).filter(|j| j.local.load(Ordering::SeqCst)).collect()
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
        assert!(hub.running().is_empty(), "running elsewhere is not running here");
        a.local.store(true, Ordering::SeqCst);
        assert_eq!(hub.running().len(), 1);
        drop(a);
        assert!(hub.get(1).is_none());
        assert!(hub.running().is_empty());
    }
}
