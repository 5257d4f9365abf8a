//! Optional wall-clock timing of the stages of a step, for the throughput
//! benchmark and `docs/PERFORMANCE.md`.
//!
//! Off by default: [`StageClock::lap`] is then two branches and no clock read,
//! so a run that does not ask for it pays nothing measurable.

use std::time::Instant;

/// The stages of [`crate::Simulation::step`] as the timing splits them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Step 1: the sums of the per-thread mapping buffers (the points were
    /// mapped by the previous step's position pass) with the nodal
    /// velocities, and the element classification.
    Mapping,
    /// Nodal accelerations with wall and inflow conditions, outflow
    /// tractions (steps 2–3 on the nodes).
    Boundaries,
    /// Step 2: internal force with mixed integration.
    InternalForce,
    /// Steps 4–5 on the nodes: the remapped momentum and the nodal velocities
    /// from it (the point velocities are updated in the position pass).
    VelocityUpdate,
    /// Step 6: volumetric strain increments and their smoothing.
    Smoothing,
    /// Steps 4 and 7 on the points: velocities, positions, density,
    /// free-surface and cavitation rules, and the mapping of the moved points
    /// for the next step.
    PositionUpdate,
    /// Step 8 and the rest: monitor, point removal and creation, sorting.
    Other,
}

impl Stage {
    /// Every stage, in step order.
    pub const ALL: [Stage; 7] = [
        Stage::Mapping,
        Stage::Boundaries,
        Stage::InternalForce,
        Stage::VelocityUpdate,
        Stage::Smoothing,
        Stage::PositionUpdate,
        Stage::Other,
    ];

    /// Short name for tables.
    pub fn name(self) -> &'static str {
        match self {
            Stage::Mapping => "mapping",
            Stage::Boundaries => "boundaries",
            Stage::InternalForce => "internal_force",
            Stage::VelocityUpdate => "velocity_update",
            Stage::Smoothing => "smoothing",
            Stage::PositionUpdate => "position_update",
            Stage::Other => "other",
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
