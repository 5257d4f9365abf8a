//! What a running simulation tells its caller while it runs: progress,
//! section samples and particle snapshots, through an [`Observer`].

use crate::core::mesh::Vector;
use crate::core::Simulation;
use crate::run::report::SectionSample;

/// Progress of a running simulation, as handed to an [`Observer`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    /// Steps taken.
    pub step: u64,
    /// Simulated time (s).
    pub time: f64,
    /// Simulated end time (s).
    pub end_time: f64,
    /// Last time step (s).
    pub dt: f64,
    /// Current number of points.
    pub particles: usize,
    /// Wall time since the start of stepping (s).
    pub wall_seconds: f64,
    /// Mean steps per wall second so far.
    pub steps_per_second: f64,
    /// Estimated wall seconds to the end.
    pub eta_seconds: f64,
}

impl Progress {
    /// Progress of `sim` towards `end_time` after `wall` seconds of stepping.
    pub fn of<const D: usize>(sim: &Simulation<D>, end_time: f64, wall: f64) -> Self {
        let (step, time) = (sim.steps(), sim.time());
        let sps = if wall > 0.0 { step as f64 / wall } else { 0.0 };
        let eta = if time > 0.0 { wall * (end_time - time).max(0.0) / time } else { f64::INFINITY };
        Progress {
            step,
            time,
            end_time,
            dt: sim.last_dt().0,
            particles: sim.particles().len(),
            wall_seconds: wall,
            steps_per_second: sps,
            eta_seconds: eta,
        }
    }
}

/// Particle state at a snapshot time, in 3-component form for writers.
#[derive(Debug, Clone)]
pub struct Snapshot {
    /// Snapshot number (0-based).
    pub index: usize,
    /// Simulated time (s).
    pub time: f64,
    /// Positions (z = 0 in 2D).
    pub positions: Vec<[f64; 3]>,
    /// Velocities.
    pub velocities: Vec<[f64; 3]>,
    /// Pressures (Pa).
    pub pressure: Vec<f64>,
    /// Densities (kg/m³).
    pub density: Vec<f64>,
}

impl Snapshot {
    /// The points of `sim` now.
    pub fn of<const D: usize>(sim: &Simulation<D>, index: usize) -> Self {
        let pad = |v: &Vector<D>| {
            let mut a = [0.0; 3];
            for d in 0..D {
                a[d] = v[d];
            }
            a
        };
        let (p, water) = (sim.particles(), sim.water());
        Snapshot {
            index,
            time: sim.time(),
            positions: p.x.iter().map(pad).collect(),
            velocities: p.v.iter().map(pad).collect(),
            pressure: p.density.iter().map(|&r| water.pressure(r)).collect(),
            density: p.density.clone(),
        }
    }
}

/// Receives what a run produces while it runs. Every method has a default
/// that ignores the event.
pub trait Observer {
    /// Called at a bounded rate (about five times per wall second) and at the end.
    fn progress(&mut self, _p: &Progress) {}
    /// Called when a section sample is taken; a run resumed from a
    /// checkpoint first calls it for each sample the checkpoint holds.
    fn section(&mut self, _s: &SectionSample) {}
    /// Whether snapshots should be built at all (they cost a copy of the points).
    fn wants_snapshots(&self) -> bool {
        false
    }
    /// Called at each snapshot time when [`Observer::wants_snapshots`] is true.
    fn snapshot(&mut self, _s: &Snapshot) {}
}

/// An observer that ignores everything.
pub struct Silent;
impl Observer for Silent {}
