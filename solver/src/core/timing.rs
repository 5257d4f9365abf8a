//! Optional wall-clock timing of the stages of a step, for the throughput
//! benchmark and `docs/PERFORMANCE.md`.
//!
//! Off by default: [`StageClock::lap`] is then two branches and no clock read,
//! so a run that does not ask for it pays nothing measurable.

use std::time::Instant;

/// The stages of [`crate::core::Simulation::step`], in the order it runs
/// them (docs/METHOD.md numbers the same steps).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// The sums of the per-thread mapping buffers (the previous step's point
    /// pass mapped the points), the nodal velocities, the element
    /// classification.
    Mapping,
    /// Internal force with mixed integration.
    InternalForce,
    /// Outflow tractions and the nodal accelerations with the wall and
    /// inflow conditions.
    NodalAcceleration,
    /// The updated momentum from the points' consistent mass matrix, and the
    /// nodal velocities from it.
    MomentumRemap,
    /// Volumetric strain increments, their smoothing, the element densities.
    Strain,
    /// The one pass over the points: velocities, positions, densities with
    /// the free-surface and cavitation rules, corner projections, and the
    /// mapping of the moved points for the next step.
    PointPass,
    /// The stability monitor, points removed at outflows, inflow batches,
    /// sorting.
    Bookkeeping,
}

impl Stage {
    /// Every stage, in step order.
    pub const ALL: [Stage; 7] = [
        Stage::Mapping,
        Stage::InternalForce,
        Stage::NodalAcceleration,
        Stage::MomentumRemap,
        Stage::Strain,
        Stage::PointPass,
        Stage::Bookkeeping,
    ];

    /// Short name for tables.
    pub fn name(self) -> &'static str {
        match self {
            Stage::Mapping => "mapping",
            Stage::InternalForce => "internal_force",
            Stage::NodalAcceleration => "nodal_acceleration",
            Stage::MomentumRemap => "momentum_remap",
            Stage::Strain => "strain",
            Stage::PointPass => "point_pass",
            Stage::Bookkeeping => "bookkeeping",
        }
    }
}

/// Accumulated wall seconds per stage since timing was switched on.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StageTimes {
    seconds: [f64; Stage::ALL.len()],
    /// Steps timed.
    pub steps: u64,
}

impl StageTimes {
    /// Seconds spent in `stage`.
    pub fn seconds(&self, stage: Stage) -> f64 {
        self.seconds[stage as usize]
    }
    /// Seconds over all stages.
    pub fn total(&self) -> f64 {
        self.seconds.iter().sum()
    }
    /// Share of the timed total spent in `stage` (0 when nothing was timed).
    pub fn share(&self, stage: Stage) -> f64 {
        let t = self.total();
        if t > 0.0 {
            self.seconds(stage) / t
        } else {
            0.0
        }
    }
}

/// Splits one step into stages; does nothing unless timing is on.
pub struct StageClock {
    last: Option<Instant>,
}

impl StageClock {
    /// Starts a step; reads the clock only when `times` is present.
    #[inline]
    pub fn start(times: &Option<StageTimes>) -> Self {
        StageClock { last: times.as_ref().map(|_| Instant::now()) }
    }

    /// Charges the time since the last lap to `stage`.
    #[inline]
    pub fn lap(&mut self, times: &mut Option<StageTimes>, stage: Stage) {
        if let (Some(t), Some(last)) = (times.as_mut(), self.last.as_mut()) {
            let now = Instant::now();
            t.seconds[stage as usize] += (now - *last).as_secs_f64();
            *last = now;
        }
    }

    /// Ends a step (counts it).
    #[inline]
    pub fn finish(&mut self, times: &mut Option<StageTimes>, stage: Stage) {
        self.lap(times, stage);
        if let Some(t) = times.as_mut() {
            t.steps += 1;
        }
    }
}
