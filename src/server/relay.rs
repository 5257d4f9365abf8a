//! Live state across servers, through the store.
//!
//! A job runs on one server, but a client may watch it on any other. The
//! running server [`publish`]es what its worker puts on the job's live channel
//! (latest progress, each section profile) to the store; a server whose
//! client watches (or cancels) a job it does not run [`follow`]s the store
//! and feeds the same live channel, so [`super::service`]'s watcher reads one
//! channel whoever runs the job.
//!
//! Following is polling: every [`super::Config::watch_poll`] (100 ms) a
//! follower reads the job's row (one indexed read) and, while it runs, the
//! profiles it has not seen. The publisher writes at most once per progress
//! interval. A watcher on another server therefore sees an event about one
//! poll interval plus one progress interval after it happened (measured by
//! `tests/cluster.rs`). Polling works the same on SQLite and PostgreSQL and
//! costs a few reads per second per watched job; PostgreSQL's LISTEN/NOTIFY
//! would save those reads but not the store writes, and it needs a
//! connection held per server for notifications that can still be lost on a
//! reconnect, so the poll would stay as the fallback anyway.

use std::sync::atomic::Ordering;
use std::sync::{Arc, Weak};
use std::time::Duration;

use tokio::sync::oneshot;
use tracing::{debug, warn};

use super::live::LiveJob;
use super::store::State;
use super::Shared;

/// Writes the live state of a job this server runs to the store until `stop`
/// fires, then writes what is left and returns.
pub async fn publish(ctx: Arc<Shared>, live: Arc<LiveJob>, mut stop: oneshot::Receiver<()>) {
    let mut rx = live.state.subscribe();
    let generation = rx.borrow().generation;
    let mut last_step = None;
    let mut sent = 0usize;
    let gap = ctx.config.progress_interval.max(Duration::from_millis(100));
    loop {
        let stopping = tokio::select! {
            changed = rx.changed() => changed.is_err(),
            _ = &mut stop => true,
        };
        let (progress, new) = {
            let s = rx.borrow_and_update();
            if s.generation != generation {
                return; // a later run of the job has its own publisher
            }
            (s.progress, s.sections.iter().skip(sent).cloned().collect::<Vec<_>>())
        };
        for p in new {
            if let Err(e) = ctx.store.add_profile(live.id, sent as i64, &p).await {
                warn!(id = live.id, "publishing a profile: {e}");
            }
            sent += 1;
        }
        if let Some(p) = progress.filter(|p| Some(p.step) != last_step) {
            last_step = Some(p.step);
            if let Err(e) = ctx.store.publish_progress(live.id, &ctx.server_id, &p).await {
                warn!(id = live.id, "publishing progress: {e}");
            }
        }
        if stopping {
            return;
        }
        tokio::select! {
            _ = tokio::time::sleep(gap) => {}
            _ = &mut stop => {
                // One last pass for what arrived during the pause.
                let (progress, new) = {
                    let s = rx.borrow_and_update();
                    (s.progress, s.sections.iter().skip(sent).cloned().collect::<Vec<_>>())
                };
                for p in new {
                    let _ = ctx.store.add_profile(live.id, sent as i64, &p).await;
                    sent += 1;
                }
                if let Some(p) = progress.filter(|p| Some(p.step) != last_step) {
                    let _ = ctx.store.publish_progress(live.id, &ctx.server_id, &p).await;
                }
                return;
            }
        }
    }
}

/// Starts a follower for `live` unless one runs: while somebody holds the
/// live job (a watcher, a waiting CancelJob) and another server runs it, the
/// follower feeds its live channel from the store.
pub fn follow(ctx: &Arc<Shared>, live: &Arc<LiveJob>) {
    if live.following.swap(true, Ordering::SeqCst) {
        return;
    }
    let weak = Arc::downgrade(live);
    tokio::spawn(follower(ctx.clone(), weak));
}

async fn follower(ctx: Arc<Shared>, weak: Weak<LiveJob>) {
    let mut shutdown = ctx.shutdown();
    // The remote run being followed (attempt, start) and its profiles seen.
    let mut run: Option<(u32, Option<i64>)> = None;
    let mut seen = 0usize;
    loop {
        let Some(live) = weak.upgrade() else { return };
        let done = match ctx.store.get(live.id).await {
            Ok(Some(r)) => {
                let here = live.local.load(Ordering::SeqCst) || r.owner.as_deref() == Some(ctx.server_id.as_str());
                match r.state {
                    // This server's worker feeds the channel itself.
                    _ if here && !r.state.is_final() => false,
                    State::Running => {
                        let this = (r.attempts, r.started_ms);
                        let new_run = run != Some(this);
                        if new_run {
                            run = Some(this);
                            seen = 0;
                        }
                        let profiles = ctx.store.profiles(live.id, seen as i64).await.unwrap_or_default();
                        seen += profiles.len();
                        live.state.send_modify(|s| {
                            if new_run {
                                s.generation += 1;
                                s.sections.clear();
                                s.progress = None;
                            }
                            s.running = true;
                            s.ended = false;
                            if r.progress.is_some() {
                                s.progress = r.progress;
                            }
                            s.sections.extend(profiles.into_iter().map(Arc::new));
                        });
                        false
                    }
                    State::Queued => {
                        if run.take().is_some() {
                            // The remote run stopped without a final state: back in the queue.
                            live.state.send_modify(|s| {
                                s.running = false;
                                s.ended = true;
                            });
                        }
                        false
                    }
                    _ => {
                        if run.is_some() {
                            let profiles = ctx.store.profiles(live.id, seen as i64).await.unwrap_or_default();
                            live.state.send_modify(|s| s.sections.extend(profiles.into_iter().map(Arc::new)));
                        }
                        live.state.send_modify(|s| {
                            s.running = false;
                            s.ended = true;
                        });
                        true
                    }
                }
            }
            Ok(None) => true,
            Err(e) => {
                debug!(id = live.id, "following: {e}");
                false
            }
        };
        if done {
            live.following.store(false, Ordering::SeqCst);
            return;
        }
        drop(live);
        tokio::select! {
            _ = tokio::time::sleep(ctx.config.watch_poll) => {}
            _ = shutdown.recv() => {
                if let Some(live) = weak.upgrade() {
                    live.following.store(false, Ordering::SeqCst);
                }
                return;
            }
        }
    }
}
