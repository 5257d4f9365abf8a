//! The physics core: the state of a simulation and the stages of one explicit
//! step, each in its own module, on flat struct-of-arrays data.
//!
//! | module | what |
//! |---|---|
//! | [`simulation`] | the state and [`Simulation::step_by`], the list of stages |
//! | [`mapping`] | points → nodes and element sums |
//! | [`force`] | element classification and the internal force (mixed integration) |
//! | [`force_pressure`] | optional smoothing of the pressure the force uses |
//! | [`nodes`] | nodal velocity and acceleration with the wall and inflow conditions |
//! | [`remap`] | the updated momentum from the points' consistent mass matrix |
//! | [`strain`] | strain increments, their smoothing, element densities |
//! | [`node_means`] | element values averaged at the nodes, in parallel (both smoothings) |
//! | [`point_pass`] | the one pass over the points |
//! | [`shifting`] | point shifting: points move away from where they crowd |
//! | [`monitor`] | the stability monitor |
//! | [`boundary`] | walls, inflow and outflow openings |
//! | [`water`] | the fluid's rules: equation of state, cavitation, free surface, viscous stress |
//! | [`timestep`] | the CFL and viscous bounds |
//! | [`mesh`], [`geometry`] | the Kuhn-split grid; the domain and the boundary layers |
//! | [`solids`], [`clip`] | solid shapes and their queries; exact cut volumes of 3D elements |
//! | [`particles`], [`seeding`] | material points; where they start |
//! | [`fields`], [`locations`], [`unchecked`] | nodal and element fields, kept point locations, unchecked access |
//! | [`timing`] | optional wall-clock timing of the stages |
//! | [`state`] | the state a checkpoint keeps: save and restore |
//!
//! Nothing here reads a scene: the core is built from a [`Setup`] (the
//! scene is turned into one by [`crate::spec`]), and what a run records is
//! [`crate::run`]'s business.

pub mod boundary;
pub mod clip;
pub mod fields;
pub mod force;
pub mod force_pressure;
pub mod geometry;
pub mod locations;
pub mod mapping;
pub mod mesh;
pub mod monitor;
pub mod node_means;
pub mod nodes;
pub mod particles;
pub mod point_pass;
pub mod remap;
pub mod seeding;
pub mod shifting;
pub mod simulation;
pub mod solids;
pub mod state;
pub mod strain;
pub mod timestep;
pub mod timing;
pub mod unchecked;
pub mod water;

#[cfg(test)]
pub(crate) mod reference;

pub use simulation::{Options, Setup, Simulation, StepSummary};
