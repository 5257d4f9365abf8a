//! What a run reports: the run report (the JSON of `--report`), its metrics
//! and its section samples. Plain data: [`crate::run::recorder`] fills it.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// A scalar result against its reference.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Metric {
    /// Metric name.
    pub name: String,
    /// Measured value (NaN, written as JSON null, when it could not be measured).
    #[serde(serialize_with = "finite_or_none", deserialize_with = "nan_if_null")]
    pub value: f64,
    /// Reference value, when one is defined.
    pub reference: Option<f64>,
    /// |value − reference| / |reference|, when a non-zero reference exists.
    pub relative_error: Option<f64>,
    /// Averaging window at the end of the run (s), for windowed metrics.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub window: Option<f64>,
    /// Samples averaged over the window.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub samples: Option<usize>,
    /// Standard deviation of the samples.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spread: Option<f64>,
    /// Value at the end of the run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub last: Option<f64>,
    /// Least-squares slope of the samples over the window (per second): how
    /// fast the quantity still drifts (for `jump_toe`, the toe's speed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slope: Option<f64>,
}

/// Reads a number that JSON stores as null when it was NaN.
/// A number written as an optional one, none where not finite (as JSON
/// writes NaN anyway), so that every serde format reads it back.
fn finite_or_none<S: serde::Serializer>(x: &f64, s: S) -> Result<S::Ok, S::Error> {
    serde::Serialize::serialize(&x.is_finite().then_some(*x), s)
}

fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// Drifts written as optional numbers, none where not finite: JSON has no
/// NaN or infinity, and a binary checkpoint reads back what was written.
fn drifts_as_options<S: serde::Serializer>(v: &[(String, f64)], s: S) -> Result<S::Ok, S::Error> {
    use serde::ser::SerializeSeq;
    let mut seq = s.serialize_seq(Some(v.len()))?;
    for (k, x) in v {
        seq.serialize_element(&(k, x.is_finite().then_some(*x)))?;
    }
    seq.end()
}

/// Reads back [`drifts_as_options`]: none as NaN.
fn drifts_nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<(String, f64)>, D::Error> {
    let v = Vec::<(String, Option<f64>)>::deserialize(d)?;
    Ok(v.into_iter().map(|(k, x)| (k, x.unwrap_or(f64::NAN))).collect())
}

impl Metric {
    /// A metric with its error computed.
    pub fn new(name: &str, value: f64, reference: Option<f64>) -> Self {
        let relative_error = reference.filter(|r| *r != 0.0).map(|r| ((value - r) / r).abs());
        Metric {
            name: name.into(),
            value,
            reference,
            relative_error,
            window: None,
            samples: None,
            spread: None,
            last: None,
            slope: None,
        }
    }
}

/// Averages over one height bin of a section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProfileBin {
    /// Bin centre height above the bed (m).
    pub y: f64,
    /// Points in the bin.
    pub count: usize,
    /// Mean pressure (Pa).
    pub p: f64,
    /// Mean horizontal velocity (m/s).
    pub vx: f64,
    /// Mean vertical velocity (m/s).
    pub vy: f64,
}

/// Profiles in the paper's non-dimensional form: y/y_c, p/(γ y_c), |v|/v_c.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NonDimensional {
    /// Critical depth used (m).
    pub critical_depth: f64,
    /// Depth over y_c.
    pub depth: f64,
    /// Per point: [y/y_c, p/(γ y_c), |v|/v_c].
    pub points: Vec<[f64; 3]>,
}

/// Integrals over the depth of a section (per unit width).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SectionIntegrals {
    /// ∫ u dy (m²/s).
    pub discharge: f64,
    /// ∫ p dy (N/m).
    pub pressure_force: f64,
    /// ∫ ρ u² dy (N/m).
    pub momentum_flux: f64,
}

impl SectionIntegrals {
    /// Total momentum function ∫ (p + ρ u²) dy.
    pub fn momentum(&self) -> f64 {
        self.pressure_force + self.momentum_flux
    }
}

/// One sample of a section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SectionSample {
    /// Section name.
    pub name: String,
    /// Section position (m).
    pub x: f64,
    /// Sample time (s).
    pub t: f64,
    /// Bed level (m).
    pub bed: f64,
    /// Free-surface depth above the bed: water thickness through the section,
    /// from the point volume under a one-cell tent (see
    /// [`crate::run::probe::SectionProbe::depth`]) (m).
    pub depth: f64,
    /// Highest point in the slab above the bed (m).
    pub top: f64,
    /// Section integrals through x (tent-weighted like `depth`): discharge
    /// ∫u dy (m²/s), pressure force ∫p dy (N/m) and momentum flux ∫ρu² dy (N/m).
    pub integrals: SectionIntegrals,
    /// Points in the slab as [y − bed, p, vx, vy].
    pub points: Vec<[f64; 4]>,
    /// Averages over height bins.
    pub bins: Vec<ProfileBin>,
    /// Non-dimensional profiles, where the scene gives y_c.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub nondimensional: Option<NonDimensional>,
}

/// Everything a finished run reports (the JSON of `--report`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// Case name.
    pub case: String,
    /// Dimension the run used.
    pub dimension: usize,
    /// Mesh figures.
    pub mesh: MeshReport,
    /// Points per element.
    pub ppe: usize,
    /// Steps taken.
    pub steps: u64,
    /// Mean time step (s).
    pub dt: f64,
    /// Smallest time step (s).
    pub dt_min: f64,
    /// Largest time step (s).
    pub dt_max: f64,
    /// Which bound set the last step.
    pub dt_limit: String,
    /// Simulated time reached (s).
    pub end_time: f64,
    /// Wall time of the stepping loop (s).
    pub wall_seconds: f64,
    /// Worker threads.
    pub threads: usize,
    /// Σ (points × steps) / wall seconds.
    pub particle_steps_per_second: f64,
    /// Point counts.
    pub particles: ParticleReport,
    /// Mass balance.
    pub mass: MassReport,
    /// Stability figures.
    pub stability: StabilityReport,
    /// Mechanisms active in this run.
    pub features: Vec<String>,
    /// Scalar results.
    pub metrics: Vec<Metric>,
    /// Requested time series: name → [t, value] pairs.
    pub series: BTreeMap<String, Vec<[f64; 2]>>,
    /// Section samples, when the scene asks for sections.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub sections: Vec<SectionSample>,
    /// Free-surface profile at the end, when asked: [x, highest water y] per half cell.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub surface: Vec<[f64; 2]>,
    /// Domain box bounds moved onto the grid, and water body bounds that fell
    /// within 5 % of a cell of a grid line: field, given, used.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub snapped: Vec<(String, f64, f64)>,
    /// True when `time.max_steps` ended the run before `time.end`.
    #[serde(default)]
    pub stopped_early: bool,
    /// Simulated time at which the flow was found steady and the run ended,
    /// when the scene asks for `time.steady` and the flow got there.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub steady_at: Option<f64>,
    /// The last steadiness judgement, when the scene asks for `time.steady`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub steady: Option<SteadyReport>,
    /// Why the run stopped before its end, when it failed or was cancelled:
    /// the report then holds what was measured up to that step.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failure: Option<FailureReport>,
    /// Where the run was resumed from, when it continued a checkpoint
    /// ([`crate::run::run_with_checkpoints`]); everything else in the report
    /// covers the whole run from t = 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub resumed_from: Option<ResumedFrom>,
}

/// The point of a run a checkpoint held, as the report of the resumed run
/// names it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ResumedFrom {
    /// Steps taken before the checkpoint.
    pub step: u64,
    /// Simulated time of the checkpoint (s).
    pub time: f64,
}

/// A steadiness judgement over the last window.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SteadyReport {
    /// The window compared (s).
    pub window: f64,
    /// The relative tolerance.
    pub tolerance: f64,
    /// When the flow was found steady; none if it was not.
    pub at: Option<f64>,
    /// Outflow mass over inflow mass in the last window, for a scene with both.
    pub outflow_ratio: Option<f64>,
    /// For each windowed metric judged: the change of its mean from the
    /// window before, over its scale (null in JSON when there was no
    /// window to compare with).
    #[serde(serialize_with = "drifts_as_options", deserialize_with = "drifts_nan_if_null")]
    pub drifts: Vec<(String, f64)>,
}

/// How a run that did not reach its end stopped.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FailureReport {
    /// `unstable` or `cancelled`.
    pub kind: String,
    /// The solver's message, naming the step, time, point and cause.
    pub error: String,
    /// Step at which the run stopped.
    pub step: u64,
    /// Simulated time at which it stopped (s).
    pub time: f64,
}

/// Mesh figures of the report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MeshReport {
    /// Cell edge (m).
    pub cell: f64,
    /// Elements in the domain and the boundary layers.
    pub elements: usize,
    /// Nodes of those elements.
    pub nodes: usize,
}

/// Point counts of the report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParticleReport {
    /// At t = 0.
    pub initial: usize,
    /// At the end.
    pub r#final: usize,
    /// Largest count during the run.
    pub max: usize,
}

/// Mass balance of the report (kg; per metre of width in 2D).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MassReport {
    /// At t = 0 (including a pre-filled inflow layer).
    pub initial: f64,
    /// At the end.
    pub r#final: f64,
    /// Created by inflows after t = 0.
    pub inflow: f64,
    /// Removed by outflows.
    pub outflow: f64,
    /// |initial + inflow − outflow − final| / max(initial, inflow).
    pub balance_error: f64,
}

/// Stability figures of the report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StabilityReport {
    /// Largest point speed seen (m/s).
    pub max_speed: f64,
    /// Smallest point density seen (kg/m³).
    pub min_density: f64,
    /// Largest point density seen (kg/m³).
    pub max_density: f64,
    /// Compression wave speed c (m/s).
    pub wave_speed: f64,
    /// max_speed / c.
    pub max_mach: f64,
    /// Relative change of total energy from start to end (kinetic + potential +
    /// elastic); only for closed scenes (no inflow or outflow).
    pub energy_drift: Option<f64>,
    /// Points put back onto a wall after cutting a re-entrant corner.
    pub corner_projections: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nan_metric_round_trips_through_json() {
        let m = Metric::new("x", f64::NAN, Some(1.0));
        let text = serde_json::to_string(&m).unwrap();
        assert!(text.contains("\"value\":null"), "{text}");
        let back: Metric = serde_json::from_str(&text).unwrap();
        assert!(back.value.is_nan());
    }
}
