//! The `mpflow.v1.Simulations` service: each RPC is a short function over the
//! store (durable state), the hub (live state) and the worker pool's wake-up.
//!
//! Every method runs in its own tracing span (`#[tracing::instrument]`), so a
//! log line says which request it belongs to, and every error passes through
//! [`bounded`], which caps what it echoes of the request.
//!
//! Authentication ([`super::auth`]) runs before any method. Planning a case
//! (the solver builds its mesh and points) is the one expensive step a
//! request can cause before it is queued, so it runs on a blocking thread
//! behind a semaphore of [`super::Config::planners`] permits: a request
//! waits up to [`super::Config::planning_wait`] for one, then gets
//! RESOURCE_EXHAUSTED.

use std::pin::Pin;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tokio_stream::Stream;
use tonic::{Request, Response, Status};
use tracing::{info, Instrument as _};

use super::echo::truncate;
use super::proto as pb;
use super::status::{bounded, internal, invalid_case, invalid_field, job_id, not_found, shutting_down, too_long};
use super::store::{Inserted, NewJob, State, StoredReport};
use super::{case_spec, convert, limits, relay, Shared};

/// The service implementation.
#[derive(Clone)]
pub struct Simulations {
    ctx: Arc<Shared>,
}

impl Simulations {
    /// A service over the shared server state.
    pub fn new(ctx: Arc<Shared>) -> Simulations {
        Simulations { ctx }
    }

    /// Parses, plans and limit-checks a case; planning runs on a blocking
    /// thread, at most [`super::Config::planners`] at once.
    async fn resolve(&self, spec: Option<&pb::CaseSpec>) -> Result<case_spec::Resolved, Status> {
        let limits = self.ctx.config.limits;
        let (scene, source) = case_spec::parse(spec, &limits).map_err(|e| invalid_case(&e))?;
        let wait = self.ctx.config.planning_wait;
        let permit = match tokio::time::timeout(wait, self.ctx.planning.clone().acquire_owned()).await {
            Ok(Ok(permit)) => permit,
            Ok(Err(_)) => return Err(shutting_down()),
            Err(_) => {
                return Err(Status::resource_exhausted(format!(
                    "the server is planning {} other cases; retry in a moment",
                    self.ctx.config.planners
                )))
            }
        };
        tokio::task::spawn_blocking(move || {
            let _permit = permit;
            case_spec::plan(scene, source, &limits)
        })
        .await
        .map_err(|e| Status::internal(format!("planning the case crashed: {e}")))?
        .map_err(|e| invalid_case(&e))
    }

    fn job_message(&self, r: &super::store::JobRecord) -> pb::Job {
        let live = self.ctx.hub.get(r.id).filter(|l| l.local.load(Ordering::SeqCst));
        let progress = live.as_ref().and_then(|l| l.state.borrow().progress).or(r.progress);
        convert::job(r, progress.as_ref())
    }

    async fn record(&self, id: &str) -> Result<super::store::JobRecord, Status> {
        let n = job_id(id)?;
        self.ctx.store.get(n).await.map_err(internal)?.ok_or_else(|| not_found(id))
    }
}

type EventStream = Pin<Box<dyn Stream<Item = Result<pb::JobEvent, Status>> + Send + 'static>>;

impl Simulations {
    #[tracing::instrument(name = "SubmitCase", skip_all)]
    async fn submit_case_inner(&self, req: Request<pb::SubmitCaseRequest>) -> Result<Response<pb::Job>, Status> {
        if self.ctx.shutdown().is_shutdown() {
            return Err(shutting_down());
        }
        let req = req.into_inner();
        limits::submit(&req).map_err(|e| too_long(&e))?;
        let resolved = self.resolve(req.case.as_ref()).await?;
        let key = Some(req.idempotency_key.trim().to_string()).filter(|k| !k.is_empty());
        let new = NewJob {
            case_name: resolved.scene.name.clone(),
            source: resolved.source,
            overrides: req.case.map(|c| c.overrides).unwrap_or_default(),
            scene_toml: resolved.scene_toml,
            priority: req.priority,
            idempotency_key: key,
            planned_steps: resolved.plan.steps,
            planned_peak: resolved.plan.peak_particles as u64,
        };
        match self.ctx.store.insert(&new, self.ctx.config.queue_limit).await.map_err(internal)? {
            Inserted::Created(job) => {
                info!(id = job.id, case = %job.case_name, steps = job.planned_steps, "queued");
                self.ctx.wake.notify_one();
                Ok(Response::new(self.job_message(&job)))
            }
            Inserted::Existing(job) => {
                info!(id = job.id, "same idempotency key: returning the existing job");
                Ok(Response::new(self.job_message(&job)))
            }
            Inserted::KeyConflict(job) => {
                let mut status = Status::already_exists(format!(
                    "idempotency_key {:?} belongs to job {}, submitted with a different case or priority; \
                     use a new key for a new case",
                    truncate(&req.idempotency_key, 64),
                    job.id
                ));
                status.metadata_mut().insert(super::status::FIELD_KEY, "idempotency_key".parse().expect("ASCII"));
                Err(status)
            }
            Inserted::QueueFull { limit } => Err(Status::resource_exhausted(format!(
                "the queue is full ({limit} jobs waiting, the server's --queue-limit); retry when jobs have finished"
            ))),
        }
    }

    #[tracing::instrument(name = "ValidateCase", skip_all)]
    async fn validate_case_inner(
        &self,
        req: Request<pb::ValidateCaseRequest>,
    ) -> Result<Response<pb::CasePlan>, Status> {
        let r = self.resolve(req.get_ref().case.as_ref()).await?;
        let rate = self.ctx.throughput(r.plan.dimension);
        Ok(Response::new(convert::plan(&r.scene.name, r.scene_toml, r.scene.time.end, &r.plan, rate)))
    }

    #[tracing::instrument(name = "GetJob", skip_all, fields(id = %truncate(&req.get_ref().id, 24)))]
    async fn get_job_inner(&self, req: Request<pb::GetJobRequest>) -> Result<Response<pb::Job>, Status> {
        let r = self.record(&req.get_ref().id).await?;
        Ok(Response::new(self.job_message(&r)))
    }

    #[tracing::instrument(name = "ListJobs", skip_all)]
    async fn list_jobs_inner(
        &self,
        req: Request<pb::ListJobsRequest>,
    ) -> Result<Response<pb::ListJobsResponse>, Status> {
        let req = req.into_inner();
        let state = pb::JobState::try_from(req.state)
            .map_err(|_| invalid_field("state", format!("state = {} is not a JobState (0 to 5)", req.state)))?;
        let size = match req.page_size {
            0 => 50,
            n @ 1..=500 => n,
            n => return Err(invalid_field("page_size", format!("page_size = {n} is not allowed: expected 0 to 500"))),
        };
        let before = match req.page_token.as_str() {
            "" => None,
            t => {
                let bad = || {
                    invalid_field(
                        "page_token",
                        format!(
                            "page_token = {:?} is not a token from ListJobsResponse.next_page_token \
                             (a job id, 1 or more; empty for the first page)",
                            truncate(t, 24)
                        ),
                    )
                };
                let n = t.parse::<i64>().map_err(|_| bad())?;
                if n < 1 || !t.bytes().all(|b| b.is_ascii_digit()) {
                    return Err(bad());
                }
                Some(n)
            }
        };
        let mut rows = self.ctx.store.list(convert::stored_state(state), before, size + 1).await.map_err(internal)?;
        let next_page_token = if rows.len() > size as usize {
            rows.truncate(size as usize);
            rows.last().map(|r| r.id.to_string()).unwrap_or_default()
        } else {
            String::new()
        };
        let jobs = rows.iter().map(|r| self.job_message(r)).collect();
        Ok(Response::new(pb::ListJobsResponse { jobs, next_page_token }))
    }

    #[tracing::instrument(name = "CancelJob", skip_all, fields(id = %truncate(&req.get_ref().id, 24)))]
    async fn cancel_job_inner(&self, req: Request<pb::CancelJobRequest>) -> Result<Response<pb::Job>, Status> {
        let id = &req.get_ref().id;
        let r = self.record(id).await?;
        let store = &self.ctx.store;
        if r.state == State::Queued {
            if let Some(done) = store.cancel_queued(r.id).await.map_err(internal)? {
                info!("cancelled while queued");
                if let Some(live) = self.ctx.hub.get(r.id) {
                    live.state.send_modify(|s| s.ended = true);
                }
                return Ok(Response::new(self.job_message(&done)));
            }
            // Claimed in the meantime: cancel it as a running job.
        }
        let current = store.get(r.id).await.map_err(internal)?.ok_or_else(|| not_found(id))?;
        match current.state {
            State::Cancelled => return Ok(Response::new(self.job_message(&current))),
            State::Succeeded | State::Failed => {
                return Err(Status::failed_precondition(format!(
                    "job {} already {}; only QUEUED and RUNNING jobs can be cancelled",
                    r.id,
                    current.state.as_str()
                )))
            }
            State::Queued | State::Running => {}
        }
        // Record the request durably first: the server running the job (this
        // one or another) sees it at its next heartbeat. Here, raise the flag
        // at once too; the worker re-reads the record after it registers, so
        // neither order of events loses it.
        store.request_cancel(r.id).await.map_err(internal)?;
        let live = self.ctx.hub.get_or_create(r.id);
        if live.local.load(Ordering::SeqCst) {
            live.cancel_by_client();
        } else {
            relay::follow(&self.ctx, &live);
        }
        info!("cancel requested");
        // The solver checks the flag every step: wait briefly for the outcome.
        let mut rx = live.state.subscribe();
        let _ = tokio::time::timeout(Duration::from_secs(3), rx.wait_for(|s| s.ended)).await;
        drop(rx);
        let now = store.get(r.id).await.map_err(internal)?.ok_or_else(|| not_found(id))?;
        Ok(Response::new(self.job_message(&now)))
    }

    #[tracing::instrument(name = "WatchJob", skip_all, fields(id = %truncate(&req.get_ref().id, 24)))]
    async fn watch_job_inner(&self, req: Request<pb::WatchJobRequest>) -> Result<Response<EventStream>, Status> {
        let id = job_id(&req.get_ref().id)?;
        // Subscribe before reading the store, so no change between the two is missed.
        let live = self.ctx.hub.get_or_create(id);
        let rx = live.state.subscribe();
        let first = self.ctx.store.get(id).await.map_err(internal)?.ok_or_else(|| not_found(&req.get_ref().id))?;
        if !first.state.is_final() {
            // Feeds the live channel from the store whenever another server runs the job.
            relay::follow(&self.ctx, &live);
        }
        let (tx, out) = mpsc::channel(32);
        let ctx = self.ctx.clone();
        tokio::spawn(watch(ctx, live, rx, first, tx).in_current_span());
        Ok(Response::new(Box::pin(ReceiverStream::new(out))))
    }

    #[tracing::instrument(name = "GetResult", skip_all, fields(id = %truncate(&req.get_ref().id, 24)))]
    async fn get_result_inner(&self, req: Request<pb::GetResultRequest>) -> Result<Response<pb::CaseResult>, Status> {
        let r = self.record(&req.get_ref().id).await?;
        // A run that failed or was cancelled keeps what it measured up to then
        // (`failure` set); one that never ran has no result.
        let stored = match r.state {
            State::Succeeded | State::Failed | State::Cancelled => {
                self.ctx.store.report(r.id).await.map_err(internal)?
            }
            _ => None,
        };
        match r.state {
            State::Succeeded => {}
            _ if stored.is_some() => {}
            State::Failed => {
                return Err(Status::failed_precondition(format!(
                    "job {} FAILED ({}); it has no result",
                    r.id,
                    r.error.as_deref().unwrap_or("no reason recorded")
                )))
            }
            state => {
                return Err(Status::failed_precondition(format!(
                    "job {} is {}; a result exists once it has SUCCEEDED (WatchJob follows it)",
                    r.id,
                    state.as_str()
                )))
            }
        }
        let id = r.id;
        let data_dir = self.ctx.config.data_dir.clone();
        let res = tokio::task::spawn_blocking(move || -> Result<pb::CaseResult, String> {
            let json = match stored {
                Some(StoredReport::Json(json)) => json,
                // A job finished by an earlier version: its report is a file.
                Some(StoredReport::File(p)) => {
                    let path = data_dir.join(p);
                    std::fs::read_to_string(&path).map_err(|e| format!("reading {}: {e}", path.display()))?
                }
                None => return Err("no report was stored".into()),
            };
            let report: mpflow_solver::Report = serde_json::from_str(&json).map_err(|e| format!("parsing it: {e}"))?;
            Ok(convert::result(id, &report, json))
        })
        .await
        .map_err(|e| Status::internal(e.to_string()))?;
        res.map(Response::new)
            .map_err(|e| Status::data_loss(format!("the stored result of job {id} is unreadable: {e}")))
    }
}

/// Every method's error passes through [`bounded`] (echoed input capped).
#[tonic::async_trait]
impl pb::simulations_server::Simulations for Simulations {
    async fn submit_case(&self, req: Request<pb::SubmitCaseRequest>) -> Result<Response<pb::Job>, Status> {
        self.submit_case_inner(req).await.map_err(bounded)
    }
    async fn validate_case(&self, req: Request<pb::ValidateCaseRequest>) -> Result<Response<pb::CasePlan>, Status> {
        self.validate_case_inner(req).await.map_err(bounded)
    }
    async fn get_job(&self, req: Request<pb::GetJobRequest>) -> Result<Response<pb::Job>, Status> {
        self.get_job_inner(req).await.map_err(bounded)
    }
    async fn list_jobs(&self, req: Request<pb::ListJobsRequest>) -> Result<Response<pb::ListJobsResponse>, Status> {
        self.list_jobs_inner(req).await.map_err(bounded)
    }
    async fn cancel_job(&self, req: Request<pb::CancelJobRequest>) -> Result<Response<pb::Job>, Status> {
        self.cancel_job_inner(req).await.map_err(bounded)
    }
    type WatchJobStream = EventStream;
    async fn watch_job(&self, req: Request<pb::WatchJobRequest>) -> Result<Response<EventStream>, Status> {
        self.watch_job_inner(req).await.map_err(bounded)
    }
    async fn get_result(&self, req: Request<pb::GetResultRequest>) -> Result<Response<pb::CaseResult>, Status> {
        self.get_result_inner(req).await.map_err(bounded)
    }
}

/// Feeds one WatchJob stream: the job now, then live events, then the final job.
async fn watch(
    ctx: Arc<Shared>,
    live: Arc<super::live::LiveJob>,
    mut rx: tokio::sync::watch::Receiver<super::live::LiveState>,
    first: super::store::JobRecord,
    tx: mpsc::Sender<Result<pb::JobEvent, Status>>,
) {
    use pb::job_event::Event;
    let job_id = first.id.to_string();
    let event = |e: Event| Ok(pb::JobEvent { job_id: job_id.clone(), event: Some(e) });
    let progress_now = live.state.borrow().progress.or(first.progress);
    if tx.send(event(Event::Job(convert::job(&first, progress_now.as_ref())))).await.is_err() {
        return;
    }
    if first.state.is_final() {
        let _ = tx.send(event(Event::Finished(convert::job(&first, None)))).await;
        return;
    }
    let mut shutdown = ctx.shutdown();
    let mut state = first.state;
    // The run the last Job event described (so a follower's first update of it sends no second one).
    let run_of = |r: &super::store::JobRecord| (r.attempts, r.started_ms);
    let mut told = (first.state == State::Running).then(|| run_of(&first));
    let mut generation = live.state.borrow().generation;
    let mut sent_sections = 0;
    let mut last_step = None;
    loop {
        let (running, progress, sections, ended, new_run) = {
            let s = rx.borrow_and_update();
            let new_run = s.generation != generation;
            if new_run {
                // Another run of the job (after a re-queue): its profiles start anew.
                generation = s.generation;
                sent_sections = 0;
            }
            let new: Vec<_> = s.sections.iter().skip(sent_sections).cloned().collect();
            (s.running, s.progress, new, s.ended, new_run)
        };
        if running && (state == State::Queued || new_run) {
            state = State::Running;
            if let Ok(Some(r)) = ctx.store.get(first.id).await {
                if r.state == State::Running && told != Some(run_of(&r)) {
                    told = Some(run_of(&r));
                    if tx.send(event(Event::Job(convert::job(&r, None)))).await.is_err() {
                        return;
                    }
                }
            }
        }
        for s in &sections {
            if tx.send(event(Event::Profile((**s).clone()))).await.is_err() {
                return;
            }
        }
        sent_sections += sections.len();
        if let Some(p) = progress.filter(|p| Some(p.step) != last_step) {
            last_step = Some(p.step);
            if tx.send(event(Event::Progress(p))).await.is_err() {
                return;
            }
        }
        if ended {
            match ctx.store.get(first.id).await {
                Ok(Some(r)) if r.state.is_final() => {
                    let _ = tx.send(event(Event::Finished(convert::job(&r, None)))).await;
                    return;
                }
                Ok(Some(r)) => {
                    // Back in the queue (a shutdown stopped it): follow it when it starts again.
                    state = r.state;
                    told = None;
                    sent_sections = 0;
                    let _ = tx.send(event(Event::Job(convert::job(&r, None)))).await;
                }
                Ok(None) => return,
                Err(e) => {
                    let _ = tx.send(Err(internal(e))).await;
                    return;
                }
            }
        }
        tokio::select! {
            changed = rx.changed() => if changed.is_err() { return },
            _ = shutdown.recv() => {
                let _ = tx.send(Err(shutting_down())).await;
                return;
            }
            _ = tx.closed() => return,
        }
    }
}
