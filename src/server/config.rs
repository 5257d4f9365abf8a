//! Settings of `mpflow serve`: command-line flags, each also read from an
//! environment variable (flags win), gathered into one [`Config`].

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use clap::Args;

use super::store::Database;

/// Flags of `mpflow serve`.
#[derive(Args, Debug, Clone)]
pub struct ServeArgs {
    /// Address to listen on (gRPC over HTTP/2; plaintext unless --tls-cert is given).
    #[arg(long, env = "MPFLOW_LISTEN", default_value = "127.0.0.1:50051")]
    pub listen: SocketAddr,
    /// Directory for the database and the result files.
    #[arg(long, env = "MPFLOW_DATA_DIR", default_value = "mpflow-data")]
    pub data_dir: PathBuf,
    /// The job database: an SQLite file (default: DATA_DIR/mpflow.db), or a
    /// `postgres://USER:PASSWORD@HOST:PORT/DB?sslmode=…` URL whose queue any
    /// number of servers on any machines share.
    #[arg(long, env = "MPFLOW_DB", hide_env_values = true)]
    pub db: Option<String>,
    /// Jobs run at the same time. The default, 1, runs one job at a time on
    /// all cores: the solver already spreads each step over every core, so two
    /// jobs side by side each run at half speed and both finish later than
    /// they would one after the other.
    #[arg(long, env = "MPFLOW_WORKERS", default_value_t = 1)]
    pub workers: usize,
    /// Solver threads, split evenly between the workers (default: all cores).
    #[arg(long, env = "MPFLOW_THREADS")]
    pub threads: Option<usize>,
    /// Most jobs waiting in the queue; more submissions get RESOURCE_EXHAUSTED.
    #[arg(long, env = "MPFLOW_QUEUE_LIMIT", default_value_t = 1000)]
    pub queue_limit: u64,
    /// Per-job limit on the estimated peak number of material points.
    #[arg(long, env = "MPFLOW_MAX_PARTICLES", default_value_t = 5_000_000)]
    pub max_particles: u64,
    /// Per-job limit on the estimated memory, in MiB.
    #[arg(long, env = "MPFLOW_MAX_MEMORY_MB", default_value_t = 4096)]
    pub max_memory_mb: u64,
    /// Per-job limit on the simulated time `time.end`, in seconds.
    #[arg(long, env = "MPFLOW_MAX_SIM_TIME", default_value_t = 60.0)]
    pub max_sim_time: f64,
    /// Attempts per job: a job found RUNNING after a crash this many times fails.
    #[arg(long, env = "MPFLOW_MAX_ATTEMPTS", default_value_t = 3)]
    pub max_attempts: u32,
    /// Require `authorization: Bearer TOKEN` on the Simulations API (health
    /// and reflection stay open).
    #[arg(long, env = "MPFLOW_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Shortest interval between two progress events of a job, in milliseconds.
    #[arg(long, env = "MPFLOW_PROGRESS_INTERVAL_MS", default_value_t = 200)]
    pub progress_interval_ms: u64,
    /// Lease of a running job, in seconds: the server renews it by a heartbeat;
    /// once it expires (the server died) any server re-queues the job.
    #[arg(long, env = "MPFLOW_LEASE_SECONDS", default_value_t = 10.0, value_parser = lease_seconds)]
    pub lease_seconds: f64,
    /// This server's name in the job database (must differ between live
    /// servers sharing it). With a fixed id, a restart re-queues the jobs it
    /// held at once; by default every process gets a new id (HOST-PID-RANDOM)
    /// and its jobs are re-queued when their leases expire.
    #[arg(long, env = "MPFLOW_SERVER_ID")]
    pub server_id: Option<String>,
    /// Wall seconds between two checkpoints of a running job, saved to the
    /// database; a job whose server died resumes from its last one (0: off).
    #[arg(long, env = "MPFLOW_CHECKPOINT_INTERVAL", default_value_t = 30.0, value_parser = checkpoint_seconds)]
    pub checkpoint_interval: f64,
    /// PEM certificate chain: serve gRPC over TLS (with --tls-key).
    #[arg(long, env = "MPFLOW_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// PEM private key of --tls-cert.
    #[arg(long, env = "MPFLOW_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
}

/// `--checkpoint-interval`: 0 (off) to 86400 s.
fn checkpoint_seconds(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if (0.0..=86400.0).contains(&v) => Ok(v),
        _ => Err(format!("expected seconds between 0 (off) and 86400, got `{s}`")),
    }
}

/// `--lease-seconds`: 1 to 86400 s.
fn lease_seconds(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if (1.0..=86_400.0).contains(&v) => Ok(v),
        _ => Err("expected seconds, 1 to 86400".into()),
    }
}

/// Certificate and key files for TLS.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TlsFiles {
    /// PEM certificate chain.
    pub cert: PathBuf,
    /// PEM private key.
    pub key: PathBuf,
}

/// Per-job limits, checked at submission against the solver's plan.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Estimated peak points.
    pub max_particles: u64,
    /// Estimated memory (bytes).
    pub max_memory_bytes: u64,
    /// Simulated end time (s).
    pub max_sim_time: f64,
}

/// Everything the server needs to start.
#[derive(Debug, Clone)]
pub struct Config {
    /// Listen address (used by [`crate::server::run_blocking`]; tests bind their own).
    pub listen: SocketAddr,
    /// The job database.
    pub db: Database,
    /// Directory of result files.
    pub data_dir: PathBuf,
    /// Concurrent jobs.
    pub workers: usize,
    /// Solver threads (None: all cores).
    pub threads: Option<usize>,
    /// Queue limit.
    pub queue_limit: u64,
    /// Per-job limits.
    pub limits: Limits,
    /// Attempts before a job that keeps crashing the server fails.
    pub max_attempts: u32,
    /// Bearer token, if one is required.
    pub token: Option<String>,
    /// Shortest interval between progress events.
    pub progress_interval: Duration,
    /// How often idle workers look at the queue even without a wake-up.
    pub poll_interval: Duration,
    /// How long shutdown waits for running jobs to stop.
    pub shutdown_grace: Duration,
    /// Lease of a running job (renewed every [`Config::heartbeat`]).
    pub lease: Duration,
    /// This server's id in the database (None: a new one per process).
    pub server_id: Option<String>,
    /// How often a watcher polls the store for a job another server runs.
    pub watch_poll: Duration,
    /// Dry runs planned at once (each on a blocking thread); more wait.
    pub planners: usize,
    /// How long a dry run waits for a planning slot before RESOURCE_EXHAUSTED.
    pub planning_wait: Duration,
    /// TLS certificate and key, when serving over TLS.
    pub tls: Option<TlsFiles>,
    /// Wall time between two checkpoints of a running job (None: none are saved).
    pub checkpoint_interval: Option<Duration>,
}

impl Config {
    /// Defaults for a server keeping its files in `data_dir` (as the flags' defaults).
    pub fn new(data_dir: impl Into<PathBuf>) -> Config {
        let data_dir = data_dir.into();
        Config {
            listen: ([127, 0, 0, 1], 50051).into(),
            db: Database::Sqlite(data_dir.join("mpflow.db")),
            data_dir,
            workers: 1,
            threads: None,
            queue_limit: 1000,
            limits: Limits { max_particles: 5_000_000, max_memory_bytes: 4096 << 20, max_sim_time: 60.0 },
            max_attempts: 3,
            token: None,
            progress_interval: Duration::from_millis(200),
            poll_interval: Duration::from_secs(1),
            shutdown_grace: Duration::from_secs(5),
            lease: Duration::from_secs(10),
            server_id: None,
            watch_poll: Duration::from_millis(100),
            planners: 2,
            planning_wait: Duration::from_secs(2),
            tls: None,
            checkpoint_interval: Some(Duration::from_secs(30)),
        }
    }

    /// How often the leases of running jobs are renewed (and expired ones
    /// looked for): a third of the lease, at most a second, so a cancel
    /// requested on another server is seen within a second.
    pub fn heartbeat(&self) -> Duration {
        (self.lease / 3).min(Duration::from_secs(1)).max(Duration::from_millis(50))
    }
}

impl From<ServeArgs> for Config {
    fn from(a: ServeArgs) -> Config {
        let mut c = Config::new(a.data_dir.clone());
        c.listen = a.listen;
        c.db = a.db.as_deref().map_or_else(|| Database::Sqlite(a.data_dir.join("mpflow.db")), Database::parse);
        c.workers = a.workers.max(1);
        c.threads = a.threads.filter(|&n| n > 0);
        c.queue_limit = a.queue_limit;
        c.limits = Limits {
            max_particles: a.max_particles,
            max_memory_bytes: a.max_memory_mb.saturating_mul(1 << 20),
            max_sim_time: a.max_sim_time,
        };
        c.max_attempts = a.max_attempts.max(1);
        c.token = a.token.filter(|t| !t.is_empty());
        c.progress_interval = Duration::from_millis(a.progress_interval_ms);
        c.lease = Duration::from_secs_f64(a.lease_seconds);
        c.server_id = a.server_id.filter(|s| !s.trim().is_empty());
        c.checkpoint_interval = (a.checkpoint_interval > 0.0).then(|| Duration::from_secs_f64(a.checkpoint_interval));
        c.tls = a.tls_cert.zip(a.tls_key).map(|(cert, key)| TlsFiles { cert, key });
        c
    }
}
