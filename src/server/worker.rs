//! The worker pool: tasks that claim queued jobs and run the solver on them.
//!
//! A worker is an async task that loops: claim a job (one atomic statement,
//! see [`super::store`]), run it, write the outcome, repeat; with an empty
//! queue it sleeps until a submission wakes it (or a poll interval passes, so
//! a missed wake-up costs a second, never a job).
//!
//! The solver is synchronous and CPU-bound, so it never runs on the async
//! runtime: it goes to a blocking thread (`spawn_blocking`) which hands the
//! work to the server's rayon pool (`pool.install`), where the solver
//! parallelises each step. The async side only awaits the join handle. The
//! solver sees the job through two things:
//!
//! * a **cancel flag** (`AtomicBool`) that it checks every step; CancelJob and
//!   shutdown raise it, and the run returns `SolverError::Cancelled` within a
//!   step;
//! * an **observer** that receives progress (throttled here to the configured
//!   interval) and section samples, and publishes them on the job's watch
//!   channel (see [`super::live`]) for WatchJob.
//!
//! Outcomes: a report is written to `DATA_DIR/results/ID.json` (to a temporary
//! file, synced, then renamed, so a crash never leaves half a result) and the
//! job becomes SUCCEEDED with the path; a solver error makes it FAILED with
//! the solver's message; a cancel makes it CANCELLED, unless the cancel came
//! from a shutdown, in which case the job goes back to the queue.

use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use mpflow_solver::{Observer, Progress, Report, Scene, SectionSample, SolverError};
use tracing::{error, info, warn, Instrument};

use super::live::LiveJob;
use super::store::{JobRecord, State};
use super::Shared;

/// Runs jobs until shutdown. `n` numbers the worker in logs.
pub async fn worker(ctx: Arc<Shared>, n: usize) {
    let mut shutdown = ctx.shutdown.subscribe();
    loop {
        if *shutdown.borrow() {
            break;
        }
        match ctx.store.claim().await {
            Ok(Some(job)) => {
                let span = tracing::info_span!("job", id = job.id, case = %job.case_name, worker = n);
                run_job(&ctx, job).instrument(span).await;
            }
            Ok(None) => {
                tokio::select! {
                    _ = ctx.wake.notified() => {}
                    _ = tokio::time::sleep(ctx.config.poll_interval) => {}
                    _ = shutdown.changed() => {}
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
    /// The run finished and its report is stored at this path (relative to the data dir).
    Done { report: Box<Report>, path: String },
    /// The solver stopped with an error.
    Solver(SolverError),
    /// The run finished but its report could not be stored.
    Storage(String),
}

async fn run_job(ctx: &Arc<Shared>, job: JobRecord) {
    info!(attempt = job.attempts, "claimed");
    let live = ctx.hub.get_or_create(job.id);
    live.state.send_modify(|s| {
        s.running = true;
        s.ended = false;
        s.progress = None;
        s.sections.clear();
    });
    // A cancel may have arrived between the claim and the registration above.
    if let Ok(Some(now)) = ctx.store.get(job.id).await {
        if now.cancel_requested {
            live.user_cancel.store(true, Ordering::SeqCst);
            live.cancel.store(true, Ordering::SeqCst);
        }
    }
    // Shutdown raises the flags of registered jobs; this one may have been too late for that.
    if *ctx.shutdown.borrow() {
        live.cancel.store(true, Ordering::SeqCst);
    }
    let outcome = match Scene::from_toml_str(&job.scene_toml) {
        Err(e) => Outcome::Solver(e.into()),
        Ok(scene) => {
            let pool = ctx.pool.clone();
            let observer_live = live.clone();
            let interval = ctx.config.progress_interval;
            let results = ctx.config.data_dir.join("results");
            let id = job.id;
            let task = tokio::task::spawn_blocking(move || {
                let mut observer = JobObserver { live: observer_live, interval, last: None };
                let cancel = observer.live.cancel.clone();
                match pool.install(|| mpflow_solver::run(&scene, &mut observer, &cancel)) {
                    Ok(report) => match store_report(&results, id, &report) {
                        Ok(path) => Outcome::Done { report: Box::new(report), path },
                        Err(e) => Outcome::Storage(format!("storing the result: {e}")),
                    },
                    Err(e) => Outcome::Solver(e.error),
                }
            });
            match task.await {
                Ok(o) => o,
                Err(e) => Outcome::Storage(format!("the solver crashed: {e}")),
            }
        }
    };
    finish(ctx, &job, &live, outcome).await;
    live.state.send_modify(|s| {
        s.running = false;
        s.ended = true;
    });
}

async fn finish(ctx: &Shared, job: &JobRecord, live: &LiveJob, outcome: Outcome) {
    let stored = match outcome {
        Outcome::Done { report, path } => {
            info!(
                steps = report.steps,
                wall_seconds = report.wall_seconds,
                mps = report.particle_steps_per_second / 1e6,
                "succeeded"
            );
            ctx.record_throughput(report.particle_steps_per_second);
            ctx.store.finish(job.id, State::Succeeded, None, Some(&path)).await
        }
        Outcome::Solver(SolverError::Cancelled { step, time }) if !live.user_cancel.load(Ordering::SeqCst) => {
            info!(step, time, "stopped by shutdown; back in the queue");
            ctx.store.requeue(job.id).await
        }
        Outcome::Solver(e @ SolverError::Cancelled { .. }) => {
            info!("cancelled: {e}");
            ctx.store.finish(job.id, State::Cancelled, Some(&e.to_string()), None).await
        }
        Outcome::Solver(e) => {
            warn!("failed: {e}");
            ctx.store.finish(job.id, State::Failed, Some(&e.to_string()), None).await
        }
        Outcome::Storage(msg) => {
            error!("failed: {msg}");
            ctx.store.finish(job.id, State::Failed, Some(&msg), None).await
        }
    };
    match stored {
        Ok(Some(_)) => {}
        Ok(None) => warn!("job was no longer RUNNING when its outcome was stored"),
        Err(e) => error!("storing the outcome: {e}"),
    }
}

/// Writes the report atomically; returns its path relative to the data directory.
fn store_report(results: &Path, id: i64, report: &Report) -> std::io::Result<String> {
    use std::io::Write;
    std::fs::create_dir_all(results)?;
    let json = serde_json::to_vec(report).map_err(std::io::Error::other)?;
    let tmp: PathBuf = results.join(format!("{id}.json.tmp"));
    let mut f = std::fs::File::create(&tmp)?;
    f.write_all(&json)?;
    f.sync_all()?;
    std::fs::rename(&tmp, results.join(format!("{id}.json")))?;
    Ok(format!("results/{id}.json"))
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
            let p = *p;
            self.live.state.send_modify(|s| s.progress = Some(p));
        }
    }
    fn section(&mut self, s: &SectionSample) {
        let s = Arc::new(s.clone());
        self.live.state.send_modify(|st| st.sections.push(s));
    }
}
