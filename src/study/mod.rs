//! `mpflow study`: runs of a case over a matrix of settings, with a table,
//! a CSV, a JSON list of rows and a plot.
//!
//! * [`convergence`]: error against run time over cell sizes and PPE.
//! * [`stability`]: stiff and extreme variants of the shipped cases.
//! * [`throughput`]: particle-steps per second and where the step spends them.

pub mod convergence;
pub mod stability;
pub mod throughput;

use std::sync::atomic::AtomicBool;

use clap::Subcommand;
use mpflow_solver::{Report, Scene, Silent, SolverError};

/// The studies.
#[derive(Subcommand, Debug)]
pub enum Study {
    /// Error against run time over cell sizes and points per element.
    Convergence(convergence::Args),
    /// Stiff and extreme variants: stable or not, and why.
    Stability(stability::Args),
    /// Particle-steps per second of one step, 2D and 3D, by size and threads.
    Throughput(throughput::Args),
}

/// Runs a study.
pub fn run(study: Study) -> anyhow::Result<()> {
    match study {
        Study::Convergence(a) => convergence::run(a),
        Study::Stability(a) => stability::run(a),
        Study::Throughput(a) => throughput::run(a),
    }
}

/// Runs one scene on a pool of `threads` threads (all cores when `None`).
pub fn run_scene(scene: &Scene, threads: Option<usize>) -> anyhow::Result<Result<Report, SolverError>> {
    let mut b = rayon::ThreadPoolBuilder::new();
    if let Some(n) = threads {
        b = b.num_threads(n);
    }
    let pool = b.build()?;
    Ok(pool.install(|| mpflow_solver::run(scene, &mut Silent, &AtomicBool::new(false))).map_err(|e| e.error))
}

/// Writes `text` to `path`, creating parent folders.
pub fn write(path: &std::path::Path, text: &str) -> anyhow::Result<()> {
    if let Some(p) = path.parent() {
        std::fs::create_dir_all(p)?;
    }
    std::fs::write(path, text)?;
    Ok(())
}
