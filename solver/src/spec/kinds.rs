//! What a scene can ask a run to measure: time series and end-of-run
//! metrics. The names are the serde spellings (snake case), the one list of
//! them; [`crate::wire::name`] gives the spelling back for the report.

use serde::{Deserialize, Serialize};

/// Time series a scene can ask for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SeriesKind {
    /// Largest x of water on the floor (within one cell of the lowest bed).
    FrontX,
    /// Height of the highest point within one cell of the left wall.
    BackHeight,
    /// Bed pressure under the water, extrapolated from the lowest cell row.
    BottomPressure,
    /// Number of points.
    Particles,
    /// Mass of all points.
    Mass,
    /// Largest point speed.
    MaxSpeed,
    /// Kinetic + potential + stored elastic energy.
    Energy,
    /// Mass created by inflows so far.
    InflowMass,
    /// Mass removed by outflows so far.
    OutflowMass,
    /// Time step.
    Dt,
    /// Water depth at every section of the scene (one series per section,
    /// named `section_depth.NAME`), measured like a section's depth.
    SectionDepth,
}

/// End-of-run scalar results a scene can ask for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MetricKind {
    /// Mean bed pressure under the water (extrapolated from the lowest row); reference ρ0 g h.
    BottomPressure,
    /// Front position (largest x on the floor).
    FrontX,
    /// Mean free-surface depth over `[from, to]`; reference the first inflow's depth.
    Depth,
    /// Volume-averaged horizontal velocity over `[from, to]`; reference the inflow velocity.
    MeanVelocity,
    /// Mean bed pressure over `[from, to]`; reference ρ0 g times the reference depth.
    BedPressure,
    /// Outflow mass rate over the last `window` seconds; reference the inflow mass rate.
    OutflowRate,
    /// Depth at a section at the end of the run; reference 0.715 y_c.
    BrinkDepth,
    /// Brink depth over y_c; reference 0.715 (Rouse).
    EndDepthRatio,
    /// Relative mass-balance error; reference 0.
    MassBalance,
    /// Momentum balance between a section `from` (default 3.5 y_c upstream) and
    /// the brink section: (M_up − M_brink) / M_up with M = ∫ (p + ρ u²) dy;
    /// reference 0 (a frictionless horizontal bed conserves it).
    MomentumResidual,
    /// Largest point speed now; reference 0 (water at rest).
    MaxSpeed,
    /// Largest relative error of the element pressures against ρ0 |g|
    /// (surface − y) at their points' mean height, over the elements deeper
    /// than a quarter of the first water body's depth (its `surface`, or
    /// its top); reference 0.
    HydrostaticError,
    /// Mean acceleration of the water's centroid along `direction` (default:
    /// gravity's) since the start of the run, 2 Δx·d / t².
    CentroidAcceleration,
    /// Energy head over a crest at `level` at a section: surface level −
    /// `level` + ū²/2g with ū the section's mean velocity; reference 1.5 y_c
    /// (a broad-crested weir).
    HeadOverCrest,
    /// Volume-averaged speed |v| of the points over `[from, to]`.
    MeanSpeed,
    /// Toe of a hydraulic jump: the first x in `[from, to]` where the depth
    /// rises above `level` (by default halfway between the inflow depth and
    /// the downstream level). Windowed, its slope is the toe's drift speed.
    JumpToe,
    /// Points' volume over the space they fill, in the cells over `[from,
    /// to]` whose neighbours all hold water; reference 1 (a volume error of
    /// the discretisation shows as its departure).
    Packing,
}

impl MetricKind {
    /// True for metrics that read a named section.
    pub fn needs_section(self) -> bool {
        matches!(
            self,
            MetricKind::BrinkDepth
                | MetricKind::EndDepthRatio
                | MetricKind::MomentumResidual
                | MetricKind::HeadOverCrest
        )
    }

    /// True for metrics averaged over a window at the end of the run (a rate
    /// or a balance is read once, at the end).
    pub fn windowed(self) -> bool {
        !matches!(
            self,
            MetricKind::OutflowRate | MetricKind::MassBalance | MetricKind::CentroidAcceleration | MetricKind::MaxSpeed
        )
    }
}
