//! The heartbeat: keeps this server's leases, hands on cancel requests, and
//! returns the jobs of dead servers to the queue.
//!
//! Every [`super::Config::heartbeat`] (a third of the lease, at most a
//! second) one task
//!
//! 1. renews the lease of every job this server runs ([`Store::heartbeat`]);
//!    the answer also carries each job's `cancel_requested`, so a CancelJob
//!    received by *another* server stops the run here within a heartbeat;
//! 2. stops any local run that is missing from the answer: its lease expired
//!    (this server stalled past it) and another server may already run the
//!    job, so this run's outcome must not be stored;
//! 3. re-queues (or fails, after `--max-attempts`) RUNNING jobs whose lease has
//!    expired: their server died ([`Store::reap`]); every server does this, and
//!    each re-queue is one atomic statement, so doing it twice is harmless.
//!
//! The task runs until the server has drained its workers, so the leases of
//! jobs being stopped by a shutdown stay held until they are re-queued.
//!
//! [`Store::heartbeat`]: super::store::Store::heartbeat
//! [`Store::reap`]: super::store::Store::reap

use std::sync::atomic::Ordering;
use std::sync::Arc;

use tracing::{error, info, warn};

use super::Shared;

/// Runs the heartbeat until the task is aborted.
pub async fn keeper(ctx: Arc<Shared>) {
    let mut tick = tokio::time::interval(ctx.config.heartbeat());
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tick.tick().await;
        beat(&ctx).await;
    }
}

/// One heartbeat.
pub async fn beat(ctx: &Shared) {
    // Which local runs to check: taken before the renewal, so a job claimed
    // in between (held, but not in this list) is not mistaken for a lost one.
    let local = ctx.hub.running();
    match ctx.store.heartbeat(&ctx.server_id, ctx.config.lease).await {
        Ok(held) => {
            for job in local {
                match held.iter().find(|h| h.id == job.id) {
                    Some(h) if h.cancel_requested && !job.user_cancel.load(Ordering::SeqCst) => {
                        info!(id = job.id, "cancel requested through the store");
                        job.cancel_by_client();
                    }
                    Some(_) => {}
                    None if job.local.load(Ordering::SeqCst) && !job.lost.load(Ordering::SeqCst) => {
                        warn!(id = job.id, "lost the lease of the job (this server stalled past it); stopping the run");
                        job.lost.store(true, Ordering::SeqCst);
                        job.cancel.store(true, Ordering::SeqCst);
                    }
                    None => {}
                }
            }
        }
        Err(e) => error!("renewing leases: {e}"),
    }
    match ctx.store.reap(ctx.config.max_attempts).await {
        Ok(r) if r.requeued + r.failed > 0 => {
            warn!(requeued = r.requeued, failed = r.failed, "jobs of a server whose lease expired");
            if r.requeued > 0 {
                ctx.wake.notify_waiters();
            }
        }
        Ok(_) => {}
        Err(e) => error!("re-queueing jobs with expired leases: {e}"),
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;
    use crate::server::store::{Database, Inserted, NewJob, Store};
    use crate::server::Config;

    fn job(name: &str) -> NewJob {
        NewJob {
            case_name: name.into(),
            source: "scene_toml".into(),
            overrides: vec![],
            scene_toml: format!("name = \"{name}\""),
            priority: 0,
            idempotency_key: None,
            planned_steps: 1,
            planned_peak: 1,
        }
    }

    #[tokio::test]
    async fn the_heartbeat_hands_on_cancels_and_stops_runs_whose_lease_was_lost() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(&Database::Sqlite(dir.path().join("jobs.db"))).await.unwrap();
        let pool = Arc::new(rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap());
        let ctx = Shared::new(Config::new(dir.path()), store.clone(), "A".into(), vec![pool]);
        let long = Duration::from_secs(30);
        let mut ids = Vec::new();
        for (name, lease) in [("kept", long), ("cancelled", long), ("lost", Duration::from_millis(1))] {
            assert!(matches!(store.insert(&job(name), 10).await.unwrap(), Inserted::Created(_)));
            ids.push(store.claim("A", lease).await.unwrap().unwrap().id);
        }
        let live: Vec<_> = ids.iter().map(|&id| ctx.hub.get_or_create(id)).collect();
        for l in &live {
            l.local.store(true, Ordering::SeqCst);
        }
        // A client cancels one job on another server; another server takes
        // over the job whose lease ran out while this one stalled.
        store.request_cancel(ids[1]).await.unwrap().unwrap();
        tokio::time::sleep(Duration::from_millis(10)).await;
        assert_eq!(store.reap(3).await.unwrap().requeued, 1);
        assert_eq!(store.claim("B", long).await.unwrap().unwrap().id, ids[2]);

        beat(&ctx).await;
        let flags = |l: &crate::server::live::LiveJob| {
            (l.cancel.load(Ordering::SeqCst), l.user_cancel.load(Ordering::SeqCst), l.lost.load(Ordering::SeqCst))
        };
        assert_eq!(flags(&live[0]), (false, false, false), "a held lease is only renewed");
        assert_eq!(flags(&live[1]), (true, true, false), "a cancel from the store stops the run as a client's");
        assert_eq!(flags(&live[2]), (true, false, true), "a lost lease stops the run, storing nothing");
        assert_eq!(store.get(ids[2]).await.unwrap().unwrap().owner.as_deref(), Some("B"));
        store.close().await;
    }
}
