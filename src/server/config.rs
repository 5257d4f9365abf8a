//! Settings of `mpflow serve`: command-line flags, each also read from an
//! environment variable (flags win), gathered into one [`Config`].

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use clap::Args;

/// Flags of `mpflow serve`.
#[derive(Args, Debug, Clone)]
pub struct ServeArgs {
    /// Address to listen on (gRPC, plaintext HTTP/2).
    #[arg(long, env = "MPFLOW_LISTEN", default_value = "127.0.0.1:50051")]
    pub listen: SocketAddr,
    /// Directory for the database and the result files.
    #[arg(long, env = "MPFLOW_DATA_DIR", default_value = "mpflow-data")]
    pub data_dir: PathBuf,
    /// SQLite database file (default: DATA_DIR/mpflow.db).
    #[arg(long, env = "MPFLOW_DB")]
    pub db: Option<PathBuf>,
    /// Jobs run at the same time. The default, 1, runs one job at a time on
    /// all cores: the solver already spreads each step over every core, so two
    /// jobs side by side each run at half speed and both finish later than
    /// they would one after the other.
    #[arg(long, env = "MPFLOW_WORKERS", default_value_t = 1)]
    pub workers: usize,
    /// Solver threads shared by the running jobs (default: all cores).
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
    /// Database file.
    pub db_path: PathBuf,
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
}

impl Config {
    /// Defaults for a server keeping its files in `data_dir` (as the flags' defaults).
    pub fn new(data_dir: impl Into<PathBuf>) -> Config {
        let data_dir = data_dir.into();
        Config {
            listen: ([127, 0, 0, 1], 50051).into(),
            db_path: data_dir.join("mpflow.db"),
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
        }
    }
}

impl From<ServeArgs> for Config {
    fn from(a: ServeArgs) -> Config {
        let mut c = Config::new(a.data_dir.clone());
        c.listen = a.listen;
        c.db_path = a.db.unwrap_or_else(|| a.data_dir.join("mpflow.db"));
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
        c
    }
}
