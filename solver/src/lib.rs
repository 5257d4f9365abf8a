//! # mpflow-solver
//!
//! Explicit Material Point Method for free-surface water: a weakly compressible
//! Newtonian fluid on linear simplex elements (triangles in 2D, tetrahedra in
//! 3D), with mixed integration, strain and pressure smoothing, a CFL time step,
//! and the inflow (points added, velocity prescribed) and outflow (points
//! removed, pressure prescribed) boundaries of Zhao et al., *Computers &
//! Fluids* 2018.
//!
//! The crate is pure computation: no I/O beyond what a caller asks for, no
//! async runtime. A run is:
//!
//! ```no_run
//! use std::sync::atomic::AtomicBool;
//! let scene = mpflow_solver::Scene::from_toml_str(&std::fs::read_to_string("cases/dam-break.toml")?)?;
//! let report = mpflow_solver::run(&scene, &mut mpflow_solver::Silent, &AtomicBool::new(false))?;
//! println!("{} steps, {:.1} Mparticle-steps/s", report.steps, report.particle_steps_per_second / 1e6);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! One module per stage of the algorithm:
//! [`mesh`] (grid and simplices), [`geometry`] (domain and boundary layers),
//! [`seeding`] and [`particles`] (material points), [`transfer`] (point ↔ grid
//! mapping), [`integration`] (internal force), [`constitutive`] (water),
//! [`smoothing`] (strain smoothing), [`boundary`] (walls, inflow, outflow),
//! [`timestep`] (CFL), [`outputs`] (sections, series, metrics, report), and
//! [`simulation`], whose `step` lists the stages in order.

#![warn(missing_docs)]
// Loops over `0..D` index several arrays at once; written as the maths reads.
#![allow(clippy::needless_range_loop)]

pub mod boundary;
pub mod constitutive;
pub mod error;
pub mod geometry;
pub mod grid;
pub mod integration;
pub mod mesh;
pub mod outputs;
pub mod particles;
pub mod scene;
pub mod seeding;
pub mod simulation;
pub mod smoothing;
pub mod stages;
pub mod timestep;
pub mod transfer;

use std::sync::atomic::AtomicBool;

pub use error::{SceneError, SolverError};
pub use outputs::{Metric, Report, SectionSample};
pub use scene::Scene;
pub use simulation::{Observer, Progress, Silent, Simulation, Snapshot};
pub use stages::{Stage, StageTimes};

/// Runs a scene to its end time in the dimension it asks for.
///
/// `observer` receives progress, section samples and snapshots as they
/// happen; `cancel` is checked every step. Runs on the current rayon pool.
pub fn run(scene: &Scene, observer: &mut dyn Observer, cancel: &AtomicBool) -> Result<Report, SolverError> {
    match scene.dimension {
        2 => Simulation::<2>::new(scene)?.run(observer, cancel),
        3 => Simulation::<3>::new(scene)?.run(observer, cancel),
        d => {
            Err(SceneError::Invalid { field: "dimension".into(), value: d.to_string(), allowed: "2 or 3".into() }
                .into())
        }
    }
}

/// What a run would cost, without running it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Plan {
    /// Dimension of the run.
    pub dimension: usize,
    /// Elements in the domain and layers.
    pub elements: usize,
    /// Grid nodes.
    pub nodes: usize,
    /// Initial time step (s).
    pub dt: f64,
    /// Which bound sets it.
    pub dt_limit: String,
    /// Estimated steps to the end time (at the initial step).
    pub steps: u64,
    /// Points at t = 0.
    pub initial_particles: usize,
    /// Estimated peak point count (the domain filled where inflow can fill it).
    pub peak_particles: usize,
    /// Estimated memory (bytes).
    pub memory_bytes: u64,
    /// Estimated particle-steps (a proxy for run time).
    pub particle_steps: f64,
}

/// Builds the simulation of a scene (which checks everything) and estimates its cost.
pub fn plan(scene: &Scene) -> Result<Plan, SolverError> {
    fn of<const D: usize>(scene: &Scene) -> Result<Plan, SolverError> {
        let sim = Simulation::<D>::new(scene)?;
        let mesh = sim.mesh();
        let (dt, limit) = sim.initial_dt();
        let present = (0..mesh.cell_count()).filter(|&c| mesh.kind(c).present()).count();
        let ns = mesh::simplices_per_cell(D);
        let n0 = sim.particles().len();
        let peak = if scene.inflow.is_empty() { n0 } else { (present * ns * scene.particles.per_element).max(n0) };
        let steps = (scene.time.end / dt).ceil() as u64;
        let per_point = (2 * D + 2) * 8 * 3;
        let per_node = (4 * D + 4) * 8;
        let threads = rayon::current_num_threads() as u64;
        let memory = peak as u64 * per_point as u64
            + mesh.node_count() as u64 * per_node as u64 * (1 + threads)
            + mesh.element_slots() as u64 * 32 * (1 + threads);
        Ok(Plan {
            dimension: D,
            elements: present * ns,
            nodes: mesh.node_count(),
            dt,
            dt_limit: format!("{limit:?}").to_lowercase(),
            steps,
            initial_particles: n0,
            peak_particles: peak,
            memory_bytes: memory,
            particle_steps: steps as f64 * 0.5 * (n0 + peak) as f64,
        })
    }
    match scene.dimension {
        2 => of::<2>(scene),
        3 => of::<3>(scene),
        d => {
            Err(SceneError::Invalid { field: "dimension".into(), value: d.to_string(), allowed: "2 or 3".into() }
                .into())
        }
    }
}
