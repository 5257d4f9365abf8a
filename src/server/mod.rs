//! `mpflow serve`: the gRPC job service around the solver.
//!
//! One concern per module, in the order a request meets them:
//!
//! | module | concern |
//! |---|---|
//! | [`config`] | flags and environment → [`Config`] |
//! | [`tls`] | the certificate and key of `--tls-cert` / `--tls-key` |
//! | [`auth`] | optional bearer token (an interceptor) |
//! | [`service`] | the `mpflow.v1.Simulations` RPCs |
//! | [`limits`] | size limits on every request field |
//! | [`case_spec`], [`scene_message`] | a request's case → a checked, costed scene |
//! | [`store`] | jobs in SQLite or PostgreSQL: durable state, atomic claims, leases, results |
//! | [`worker`] | the pool that claims jobs and runs the solver off the async runtime |
//! | [`lease`] | the heartbeat: leases, cancels from other servers, jobs of dead servers |
//! | [`live`] | progress, profiles and cancel flags of jobs being watched or run |
//! | [`relay`] | live state across servers, through the store |
//! | [`convert`] | solver and store types → API messages |
//! | [`status`] | errors → gRPC statuses, with echoed input capped |
//! | [`echo`] | how much of a client's input a reply may quote |
//! | [`shutdown`] | SIGINT / SIGTERM and the [`shutdown::Shutdown`] listener |
//! | [`health_probe`] | `mpflow health`, the container's health check |
//!
//! [`serve`] wires them together: open the store and re-queue the jobs this
//! server held in an earlier life, start the workers and the heartbeat,
//! serve Simulations + health + reflection until the shutdown future
//! resolves, then stop in order ([`Shared::begin_shutdown`]: refuse new work,
//! cancel and re-queue running jobs, end watch streams; then close the database).
//!
//! Any number of servers may share one database (PostgreSQL on any machines,
//! an SQLite file on one): each claims jobs under its own id with a lease
//! that its heartbeat renews, and a job whose server dies goes back to the
//! queue when the lease expires.

pub mod auth;
pub mod case_spec;
pub mod config;
pub mod convert;
pub mod echo;
pub mod health_probe;
pub mod lease;
pub mod limits;
pub mod live;
pub mod relay;
pub mod scene_message;
pub mod service;
pub mod shutdown;
pub mod status;
pub mod store;
pub mod tls;
pub mod worker;

use std::future::Future;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};

use tokio::net::TcpListener;
use tokio::sync::{Notify, Semaphore};
use tokio_stream::wrappers::TcpListenerStream;
use tracing::{info, warn};

pub use config::{Config, Limits, ServeArgs};

/// The generated messages, client and server of `proto/mpflow/v1/simulations.proto`.
#[allow(missing_docs, clippy::all, clippy::pedantic)]
pub mod proto {
    tonic::include_proto!("mpflow.v1");
    /// Encoded descriptors of the API, for server reflection.
    pub const FILE_DESCRIPTOR_SET: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/mpflow_descriptor.bin"));
}

/// Errors that stop the server from starting or running.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// The data directory could not be created.
    #[error("creating the data directory {path}: {source}")]
    DataDir {
        /// The directory.
        path: std::path::PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The database could not be opened or migrated.
    #[error(transparent)]
    Store(#[from] store::StoreError),
    /// The solver thread pool could not start.
    #[error("starting the solver threads: {0}")]
    Pool(#[from] rayon::ThreadPoolBuildError),
    /// Reflection could not read the descriptors.
    #[error("server reflection: {0}")]
    Reflection(#[from] tonic_reflection::server::Error),
    /// The transport failed.
    #[error("gRPC transport: {0}")]
    Transport(#[from] tonic::transport::Error),
    /// The TLS certificate or key could not be read.
    #[error(transparent)]
    Tls(#[from] tls::TlsError),
    /// The server id is not usable.
    #[error("--server-id {0:?}: expected 1 to 128 bytes")]
    ServerId(String),
}

/// State shared by the service and the workers.
pub struct Shared {
    /// Settings.
    pub config: Config,
    /// The job database (shared with any other servers on it).
    pub store: store::Store,
    /// Live jobs.
    pub hub: live::Hub,
    /// Wakes an idle worker when a job is queued.
    pub wake: Notify,
    /// This server's id in the store (the owner of the leases it holds).
    pub server_id: String,
    /// Permits to plan a case (bounds the dry runs running at once).
    pub planning: Arc<Semaphore>,
    /// Begins shutdown (see [`Shared::begin_shutdown`]).
    shutdown: shutdown::Trigger,
    /// The solver's threads: one pool per worker (see [`solver_pools`]).
    pub pools: Vec<Arc<rayon::ThreadPool>>,
    /// Particle-steps per second, 2D and 3D: measured at start, then
    /// following the runs that finish here.
    throughput: Mutex<[f64; 2]>,
}

impl Shared {
    /// The state of a server `server_id` on `store`, with no job live yet.
    /// `pools` holds at least one pool; worker `n` runs on `pools[n % len]`.
    pub fn new(config: Config, store: store::Store, server_id: String, pools: Vec<Arc<rayon::ThreadPool>>) -> Shared {
        // A job runs on one worker's pool: that is the rate its estimate needs.
        let rates = calibrate(&pools[0]);
        Shared {
            store,
            hub: live::Hub::default(),
            wake: Notify::new(),
            server_id,
            planning: Arc::new(Semaphore::new(config.planners.max(1))),
            shutdown: shutdown::Trigger::default(),
            pools,
            throughput: Mutex::new(rates),
            config,
        }
    }

    /// A listener for shutdown.
    pub fn shutdown(&self) -> shutdown::Shutdown {
        self.shutdown.subscribe()
    }

    /// Begins shutdown, the one place that does: new submissions are refused,
    /// watch streams end, workers stop claiming, and every job running here
    /// is stopped through its cancel flag (the workers re-queue them).
    pub fn begin_shutdown(&self) {
        if self.shutdown.fire() {
            info!("shutting down: stopping running jobs");
        }
        for job in self.hub.running() {
            job.cancel.store(true, Ordering::SeqCst);
        }
    }

    /// Particle-steps per second of recent runs of this dimension (for
    /// run-time estimates).
    pub fn throughput(&self, dimension: usize) -> f64 {
        self.throughput.lock().unwrap_or_else(|p| p.into_inner())[usize::from(dimension == 3)]
    }
    /// Folds a finished run's throughput into the estimate of its dimension.
    pub fn record_throughput(&self, dimension: usize, rate: f64) {
        if rate.is_finite() && rate > 0.0 {
            let mut t = self.throughput.lock().unwrap_or_else(|p| p.into_inner());
            let t = &mut t[usize::from(dimension == 3)];
            *t = 0.7 * *t + 0.3 * rate;
        }
    }
}

/// Throughput of this machine on the solver's threads, 2D and 3D, from a
/// short run of a water column in each (about 0.1 s in all): the first
/// estimates a server gives are then this machine's, not a guess.
fn calibrate(pool: &rayon::ThreadPool) -> [f64; 2] {
    const FALLBACK: f64 = 2.0e6;
    let measure = |dimension: usize, cell: &str, end: &str| {
        let Some(text) = crate::case::preset("hydrostatic-column") else { return FALLBACK };
        let overrides = [format!("dimension={dimension}"), format!("mesh.cell={cell}"), format!("time.end={end}")];
        let scene = match mpflow_solver::Scene::from_toml_str(text).and_then(|s| s.with_overrides(&overrides)) {
            Ok(s) => s,
            Err(_) => return FALLBACK,
        };
        let stop = std::sync::atomic::AtomicBool::new(false);
        match pool.install(|| mpflow_solver::run(&scene, &mut mpflow_solver::Silent, &stop)) {
            Ok(r) if r.particle_steps_per_second > 0.0 => r.particle_steps_per_second,
            _ => FALLBACK,
        }
    };
    // The first run of a process pays for warming its threads and pages.
    let _ = measure(2, "0.02", "0.01");
    let rates = [measure(2, "0.01", "0.03"), measure(3, "0.02", "0.02")];
    info!(rate_2d = rates[0], rate_3d = rates[1], "throughput measured for run-time estimates");
    rates
}

/// A new server id: this host's name, the process id and a random part.
fn default_server_id() -> String {
    use std::hash::{BuildHasher, Hasher};
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "host".into());
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u128(std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default().as_nanos());
    format!("{}-{}-{:06x}", echo::truncate(&host, 64), std::process::id(), h.finish() & 0xff_ffff)
}

/// Runs the server on `listener` until `stop` resolves, then shuts down.
pub async fn serve(
    config: Config,
    listener: TcpListener,
    stop: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ServeError> {
    let server_id = config.server_id.clone().unwrap_or_else(default_server_id);
    if server_id.is_empty() || server_id.len() > 128 {
        return Err(ServeError::ServerId(echo::truncate(&server_id, 64)));
    }
    let tls = config.tls.as_ref().map(tls::load).transpose()?;
    if let store::Database::Sqlite(path) = &config.db {
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(|source| ServeError::DataDir { path: parent.into(), source })?;
        }
    }
    let store = store::Store::open(&config.db).await?;
    // Jobs this server id held when its previous process died; the jobs of
    // other live servers are theirs (their leases are renewed), those of dead
    // ones go back once their leases expire.
    let mine = store.release_owned(&server_id, config.max_attempts).await?;
    let expired = store.reap(config.max_attempts).await?;
    if mine.requeued + mine.failed + expired.requeued + expired.failed > 0 {
        warn!(
            requeued = mine.requeued + expired.requeued,
            failed = mine.failed + expired.failed,
            max_attempts = config.max_attempts,
            "jobs left RUNNING by a server process that died"
        );
    }
    let pools: Vec<_> = solver_pools(config.threads, config.workers)?.into_iter().map(Arc::new).collect();
    let solver_threads: usize = pools.iter().map(|p| p.current_num_threads()).sum();
    let ctx = Arc::new(Shared::new(config, store.clone(), server_id, pools));
    let addr = listener.local_addr().ok();
    info!(
        ?addr,
        server_id = %ctx.server_id,
        db = %ctx.config.db.describe(),
        workers = ctx.config.workers,
        solver_threads,
        auth = ctx.config.token.is_some(),
        tls = tls.is_some(),
        lease_seconds = ctx.config.lease.as_secs_f64(),
        "serving"
    );

    let keeper = tokio::spawn(lease::keeper(ctx.clone()));
    let mut workers = tokio::task::JoinSet::new();
    for n in 0..ctx.config.workers {
        workers.spawn(worker::worker(ctx.clone(), n));
    }

    let (health, health_service) = tonic_health::server::health_reporter();
    health.set_service_status("mpflow.v1.Simulations", tonic_health::ServingStatus::Serving).await;
    let reflection = || {
        // Both reflection versions list every service, themselves included.
        tonic_reflection::server::Builder::configure()
            .include_reflection_service(false)
            .register_encoded_file_descriptor_set(proto::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_reflection::pb::v1::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_reflection::pb::v1alpha::FILE_DESCRIPTOR_SET)
    };
    let reflection_v1 = reflection().build_v1()?;
    let reflection_v1alpha = reflection().build_v1alpha()?;
    let api = proto::simulations_server::SimulationsServer::with_interceptor(
        service::Simulations::new(ctx.clone()),
        auth::BearerAuth::new(ctx.config.token.as_deref()),
    );

    // On the stop signal: begin shutdown (refuse new work, stop the running
    // jobs, end watch streams) and report NOT_SERVING; the transport then
    // drains and returns.
    let stopper = {
        let ctx = ctx.clone();
        let health = health.clone();
        tokio::spawn(async move {
            stop.await;
            ctx.begin_shutdown();
            health.set_service_status("", tonic_health::ServingStatus::NotServing).await;
            health.set_service_status("mpflow.v1.Simulations", tonic_health::ServingStatus::NotServing).await;
        })
    };
    let mut stopped = ctx.shutdown();
    let mut builder = tonic::transport::Server::builder();
    if let Some(identity) = tls {
        builder = builder.tls_config(tonic::transport::ServerTlsConfig::new().identity(identity))?;
    }
    let transport = builder
        .add_service(health_service)
        .add_service(reflection_v1)
        .add_service(reflection_v1alpha)
        .add_service(api)
        .serve_with_incoming_shutdown(TcpListenerStream::new(listener), async move { stopped.recv().await });
    let grace = ctx.config.shutdown_grace;
    let result = transport.await;
    // The transport returns once shutdown began (or it failed: stop the jobs too).
    ctx.begin_shutdown();
    stopper.abort();
    let drained = tokio::time::timeout(grace, async { while workers.join_next().await.is_some() {} }).await;
    if drained.is_err() {
        warn!(
            grace_seconds = grace.as_secs_f64(),
            "jobs did not stop in time; they are re-queued when their leases expire"
        );
    }
    // Leases are kept until the workers have re-queued their jobs.
    keeper.abort();
    store.close().await;
    info!("stopped");
    Ok(result?)
}

/// The rayon pools the solver runs on, one per worker: all cores unless
/// `threads` is given, split evenly between the workers, at least one
/// thread each.
///
/// Jobs must not share a pool. A rayon thread that waits for its part of
/// one job's parallel step may pick up another job's whole run from the
/// pool's queue and execute it before returning, so the first job stalls
/// until the second has finished (`tests/service.rs` saw a job make no
/// progress for 21 s while another ran).
fn solver_pools(threads: Option<usize>, workers: usize) -> Result<Vec<rayon::ThreadPool>, rayon::ThreadPoolBuildError> {
    let total = threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let workers = workers.max(1);
    (0..workers)
        .map(|w| {
            let n = (total / workers + usize::from(w < total % workers)).max(1);
            rayon::ThreadPoolBuilder::new().thread_name(move |i| format!("solver-{w}-{i}")).num_threads(n).build()
        })
        .collect()
}

/// `mpflow serve`: sets up logging and the runtime, binds the listen address
/// and serves until SIGINT or SIGTERM.
pub fn run_blocking(args: ServeArgs) -> anyhow::Result<()> {
    use anyhow::Context;
    let filter = tracing_subscriber::EnvFilter::try_from_env("MPFLOW_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let _ = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).with_ansi(ansi).try_init();
    let config = Config::from(args);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("rpc")
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    let result = runtime.block_on(async {
        let listener =
            TcpListener::bind(config.listen).await.with_context(|| format!("listening on {}", config.listen))?;
        serve(config, listener, shutdown::signal()).await.context("serving")
    });
    // Blocking solver threads have seen their cancel flags; do not wait on them forever.
    runtime.shutdown_timeout(std::time::Duration::from_secs(1));
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_solver_threads_are_split_between_the_workers() {
        let sizes = |threads, workers| -> Vec<usize> {
            solver_pools(threads, workers).unwrap().iter().map(|p| p.current_num_threads()).collect()
        };
        assert_eq!(sizes(Some(5), 2), [3, 2]);
        assert_eq!(sizes(Some(4), 1), [4]);
        // Never a worker without a thread, even with fewer threads than workers.
        assert_eq!(sizes(Some(1), 3), [1, 1, 1]);
        assert_eq!(sizes(Some(2), 0), [2]);
    }
}
