//! The worker pool: tasks that claim queued jobs and run the solver on them.
//!
//! A worker is an async task that loops: claim a job (one atomic statement,
//! see [`super::store`]), run it, write the outcome, repeat; with an empty
//! queue it sleeps until a submission wakes it (or a poll interval passes, so
//! a missed wake-up costs a second, never a job).
//!
//! The solver is synchronous and CPU-bound, so it never runs on the async
//! runtime: it goes to a blocking thread (`spawn_blocking`) which hands the
//! work to its worker's own rayon pool (`pool.install`), where the solver
//! parallelises each step; workers do not share a pool, so one job's run
//! never waits inside another's. The async side only awaits the join handle. The
//! solver sees the job through two things:
//!
//! * a **cancel flag** (`AtomicBool`) that it checks every step; CancelJob and
//!   shutdown raise it, and the run returns `SolverError::Cancelled` within a
//!   step;
//! * an **observer** that receives progress (throttled here to the configured
//!   interval) and section samples, and publishes them on the job's watch
//!   channel (see [`super::live`]) for WatchJob.
//!
//! Outcomes: the report JSON is stored in the job's row together with the
//! state SUCCEEDED (one statement, so there is never a half result, and every
//! server sharing the database can serve it); a solver error makes the job
//! FAILED with the solver's message; a cancel makes it CANCELLED, unless the
//! cancel came from a shutdown (the job goes back to the queue) or from a
//! lost lease (another server runs the job now: nothing is stored).
//!
//! **Checkpoints.** Every `--checkpoint-interval` seconds the run hands out
//! its state ([`mpflow_solver::run::checkpoint`]); a task stores the latest
//! in the job's row of `job_checkpoints` while this server holds the lease.
//! A job claimed with a checkpoint (its last server died, or a shutdown
//! stopped it) resumes from it instead of t = 0; one that does not read or
//! does not fit the scene is logged and the run starts at t = 0. The
//! database drops the checkpoint when the job ends.
//!
//! While a job runs, [`super::relay::publish`] copies its progress and
//! profiles to the store for watchers on other servers, and the heartbeat
//! ([`super::lease`]) keeps its lease.

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use mpflow_solver::{Checkpointing, Observer, Progress, Report, RunError, Scene, SectionSample, SolverError};
use tracing::{debug, error, info, warn, Instrument};

use super::live::LiveJob;
use super::store::{JobRecord, State};
use super::{convert, relay, Shared};

/// Runs jobs until shutdown. `n` numbers the worker in logs.
pub async fn worker(ctx: Arc<Shared>, n: usize) {
    let mut shutdown = ctx.shutdown();
    loop {
        if shutdown.is_shutdown() {
            break;
        }
        match ctx.store.claim(&ctx.server_id, ctx.config.lease).await {
            Ok(Some(job)) => {
                let span = tracing::info_span!("job", id = job.id, case = %job.case_name, worker = n);
                run_job(&ctx, n, job).instrument(span).await;
            }
            Ok(None) => {
                tokio::select! {
                    _ = ctx.wake.notified() => {}
                    _ = tokio::time::sleep(ctx.config.poll_interval) => {}
                    _ = shutdown.recv() => {}
                }
            }
            Err(e) => {
                error!(worker = n, "claiming a job: {e}");
                tokio::time::sleep(ctx.config.poll_interval).await;
            }
        }
    }
}

/// What the blocking part of a job came back with.
enum Outcome {
    /// The run finished with this report (and its JSON).
    Done { report: Box<Report>, json: String },
    /// The solver stopped with an error; the JSON of the report of what it
    /// measured up to then, when there is one.
    Solver(SolverError, Option<String>),
    /// The run finished but its report could not be stored.
    Storage(String),
}

/// Runs `job` on worker `n`'s solver pool.
async fn run_job(ctx: &Arc<Shared>, n: usize, job: JobRecord) {
    info!(attempt = job.attempts, "claimed");
    let live = ctx.hub.get_or_create(job.id);
    for flag in [&*live.cancel, &live.user_cancel, &live.lost] {
        flag.store(false, Ordering::SeqCst);
    }
    live.local.store(true, Ordering::SeqCst);
    live.state.send_modify(|s| {
        s.generation += 1;
        s.running = true;
        s.ended = false;
        s.progress = None;
        s.sections.clear();
    });
    // A cancel may have arrived between the claim and the registration above.
    if let Ok(Some(now)) = ctx.store.get(job.id).await {
        if now.cancel_requested {
            live.cancel_by_client();
        }
    }
    // Shutdown raises the flags of registered jobs; this one may have been too late for that.
    if ctx.shutdown().is_shutdown() {
        live.cancel.store(true, Ordering::SeqCst);
    }
    let (stop_publisher, stopped) = tokio::sync::oneshot::channel();
    let publisher = tokio::spawn(relay::publish(ctx.clone(), live.clone(), stopped));
    // The last checkpoint of an earlier run of this job (its server died), if any.
    let resume = match ctx.store.checkpoint(job.id).await {
        Ok(c) => c,
        Err(e) => {
            warn!("reading the job's checkpoint: {e}; starting at t = 0");
            None
        }
    };
    let (checkpoints, saved) = tokio::sync::watch::channel(None);
    let saver = tokio::spawn(save_checkpoints(ctx.clone(), job.id, saved).in_current_span());
    let outcome = match Scene::from_toml_str(&job.scene_toml) {
        Err(e) => Outcome::Solver(e.into(), None),
        Ok(scene) => {
            let pool = ctx.pools[n % ctx.pools.len()].clone();
            let observer_live = live.clone();
            let interval = ctx.config.progress_interval;
            let every = ctx.config.checkpoint_interval;
            let span = tracing::Span::current();
            let task = tokio::task::spawn_blocking(move || {
                let _span = span.enter();
                let mut observer = JobObserver { live: observer_live, interval, last: None };
                let cancel = observer.live.cancel.clone();
                let resume = resume.filter(|bytes| match mpflow_solver::run::inspect(&scene, bytes) {
                    Ok(at) => {
                        info!(step = at.step, time = at.time, points = at.points, "resuming from the checkpoint");
                        true
                    }
                    Err(e) => {
                        warn!("the job's checkpoint cannot be resumed ({e}); starting at t = 0");
                        false
                    }
                });
                let mut run = |resume: Option<&[u8]>| {
                    let mut sink = |bytes: Vec<u8>| {
                        checkpoints.send_replace(Some(Arc::new(bytes)));
                    };
                    let checkpointing = every.map(|every| Checkpointing { every, sink: &mut sink });
                    pool.install(|| {
                        mpflow_solver::run_with_checkpoints(&scene, &mut observer, &cancel, resume, checkpointing)
                    })
                };
                let mut result = run(resume.as_deref());
                if let Err(RunError { error: SolverError::Checkpoint(e), report: None }) = &result {
                    warn!("the job's checkpoint does not fit its scene ({e}); starting at t = 0");
                    result = run(None);
                }
                match result {
                    Ok(report) => match serde_json::to_string(&report) {
                        Ok(json) => Outcome::Done { report: Box::new(report), json },
                        Err(e) => Outcome::Storage(format!("writing the report: {e}")),
                    },
                    Err(e) => {
                        let json = e.report.as_ref().and_then(|r| serde_json::to_string(r).ok());
                        Outcome::Solver(e.error, json)
                    }
                }
            });
            match task.await {
                Ok(o) => o,
                Err(e) => Outcome::Storage(format!("the solver crashed: {e}")),
            }
        }
    };
    // The last checkpoint (one is taken when a shutdown stops the run) is
    // stored before the job is re-queued or ended.
    let _ = saver.await;
    // Profiles reach the store before the final state, so a watcher elsewhere gets them all.
    let _ = stop_publisher.send(());
    let _ = publisher.await;
    finish(ctx, &job, &live, outcome).await;
    live.local.store(false, Ordering::SeqCst);
    live.state.send_modify(|s| {
        s.running = false;
        s.ended = true;
    });
}

/// The longest error text stored with a job (solver messages are far shorter).
const MAX_ERROR: usize = 2000;

async fn finish(ctx: &Shared, job: &JobRecord, live: &LiveJob, outcome: Outcome) {
    let me = ctx.server_id.as_str();
    let error = |e: &str| super::echo::truncate(e, MAX_ERROR);
    let stored = match outcome {
        _ if live.lost.load(Ordering::SeqCst) => {
            warn!("the lease was lost; this run's outcome is not stored (another server runs the job)");
            return;
        }
        Outcome::Done { report, json } => {
            info!(
                steps = report.steps,
                wall_seconds = report.wall_seconds,
                mps = report.particle_steps_per_second / 1e6,
                "succeeded"
            );
            ctx.record_throughput(report.dimension, report.particle_steps_per_second);
            ctx.store.finish(job.id, me, State::Succeeded, None, Some(&json)).await
        }
        Outcome::Solver(SolverError::Cancelled { step, time }, _) if !live.user_cancel.load(Ordering::SeqCst) => {
            info!(step, time, "stopped by shutdown; back in the queue");
            ctx.store.requeue(job.id, me).await
        }
        Outcome::Solver(e @ SolverError::Cancelled { .. }, json) => {
            info!("cancelled: {e}");
            ctx.store.finish(job.id, me, State::Cancelled, Some(&error(&e.to_string())), json.as_deref()).await
        }
        // What the run measured up to its failure is kept as its result.
        Outcome::Solver(e, json) => {
            warn!("failed: {e}");
            ctx.store.finish(job.id, me, State::Failed, Some(&error(&e.to_string())), json.as_deref()).await
        }
        Outcome::Storage(msg) => {
            error!("failed: {msg}");
            ctx.store.finish(job.id, me, State::Failed, Some(&error(&msg)), None).await
        }
    };
    match stored {
        Ok(Some(_)) => {}
        Ok(None) => warn!("job was no longer RUNNING under this server when its outcome was stored"),
        Err(e) => error!("storing the outcome: {e}"),
    }
}

/// Stores the checkpoints a run hands out, the latest whenever the store is
/// free (a slow database skips some, never holds the solver up), until the
/// run ends and drops its sender. Only while this server holds the job's
/// lease: a server that lost it writes nothing.
async fn save_checkpoints(ctx: Arc<Shared>, id: i64, mut saved: tokio::sync::watch::Receiver<Option<Arc<Vec<u8>>>>) {
    while saved.changed().await.is_ok() {
        let Some(bytes) = saved.borrow_and_update().clone() else { continue };
        let t = Instant::now();
        match ctx.store.save_checkpoint(id, &ctx.server_id, &bytes).await {
            Ok(true) => debug!(bytes = bytes.len(), ms = t.elapsed().as_millis() as u64, "checkpoint saved"),
            Ok(false) => debug!("checkpoint not saved: this server no longer runs the job"),
            Err(e) => warn!("saving a checkpoint: {e}"),
        }
    }
}

/// Publishes a run's progress and profiles on its watch channel.
struct JobObserver {
    live: Arc<LiveJob>,
    interval: Duration,
    last: Option<Instant>,
}

impl Observer for JobObserver {
    fn progress(&mut self, p: &Progress) {
        let due = match self.last {
            None => true,
            Some(t) => t.elapsed() >= self.interval || p.time >= p.end_time,
        };
        if due {
            self.last = Some(Instant::now());
            let p = convert::progress(p);
            self.live.state.send_modify(|s| s.progress = Some(p));
        }
    }
    fn section(&mut self, s: &SectionSample) {
        let s = Arc::new(convert::profile(s));
        self.live.state.send_modify(|st| st.sections.push(s));
    }
}
