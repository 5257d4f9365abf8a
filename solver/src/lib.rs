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
//! Three layers, with dependencies pointing one way (`spec` and `run` use
//! `core`; `run` uses `spec`; `core` uses neither):
//!
//! * [`spec`]: the input. The scene as the user writes it, its validation
//!   and overrides, the cost of a run ([`spec::plan`]), and the turning of a
//!   scene into the core's [`core::Setup`] ([`spec::build`]).
//! * [`core`]: the physics. The state of a simulation and the stages of one
//!   explicit step, one module each; [`core::Simulation::step_by`] lists
//!   them in order.
//! * [`run`]: the driver that steps a simulation to its end time, samples
//!   what the scene asks for and builds the report.
//!
//! [`error`] and [`wire`] are shared by all three.

#![warn(missing_docs)]
#![deny(unsafe_op_in_unsafe_fn)]
#![deny(clippy::undocumented_unsafe_blocks)]
#![deny(clippy::missing_safety_doc)]
// Loops over `0..D` index several arrays at once; written as the maths reads.
#![allow(clippy::needless_range_loop)]

pub mod core;
pub mod error;
pub mod run;
pub mod spec;
pub mod wire;

#[cfg(test)]
mod step_tests;

pub use crate::core::timing::{Stage, StageTimes};
pub use crate::core::Simulation;
pub use error::{CheckpointError, SceneError, SolverError};
pub use run::{
    run, run_simulation, run_with_checkpoints, CheckpointInfo, Checkpointing, FailureReport, Metric, Observer,
    Progress, Report, ResumedFrom, RunError, SectionSample, Silent, Snapshot,
};
pub use spec::{plan, Plan, Scene};
