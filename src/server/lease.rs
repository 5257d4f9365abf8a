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
