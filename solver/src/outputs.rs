//! What a run reports: time series, section profiles, metrics and the run report.
//!
//! Only what the scene asks for is computed: a series is evaluated only when
//! named in `output.series`, a section only at its sampling times, a metric
//! only at the end.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::constitutive::Water;
use crate::mesh::Vector;
use crate::particles::Particles;

/// Time series a scene can ask for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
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
}

impl SeriesKind {
    /// Accepted names, in the scene's spelling.
    pub const NAMES: [&'static str; 10] = [
        "front_x",
        "back_height",
        "bottom_pressure",
        "particles",
        "mass",
        "max_speed",
        "energy",
        "inflow_mass",
        "outflow_mass",
        "dt",
    ];
    const ALL: [SeriesKind; 10] = [
        SeriesKind::FrontX,
        SeriesKind::BackHeight,
        SeriesKind::BottomPressure,
        SeriesKind::Particles,
        SeriesKind::Mass,
        SeriesKind::MaxSpeed,
        SeriesKind::Energy,
        SeriesKind::InflowMass,
        SeriesKind::OutflowMass,
        SeriesKind::Dt,
    ];
    /// Parses a scene name.
    pub fn parse(name: &str) -> Option<Self> {
        Self::NAMES.iter().position(|n| *n == name).map(|i| Self::ALL[i])
    }
    /// The scene name.
    pub fn name(self) -> &'static str {
        Self::NAMES[Self::ALL.iter().position(|k| *k == self).unwrap_or(0)]
    }
}

/// End-of-run scalar results a scene can ask for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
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
}

impl MetricKind {
    /// Accepted names.
    pub const NAMES: [&'static str; 10] = [
        "bottom_pressure",
        "front_x",
        "depth",
        "mean_velocity",
        "bed_pressure",
        "outflow_rate",
        "brink_depth",
        "end_depth_ratio",
        "mass_balance",
        "momentum_residual",
    ];
    const ALL: [MetricKind; 10] = [
        MetricKind::BottomPressure,
        MetricKind::FrontX,
        MetricKind::Depth,
        MetricKind::MeanVelocity,
        MetricKind::BedPressure,
        MetricKind::OutflowRate,
        MetricKind::BrinkDepth,
        MetricKind::EndDepthRatio,
        MetricKind::MassBalance,
        MetricKind::MomentumResidual,
    ];
    /// Parses a scene name.
    pub fn parse(name: &str) -> Option<Self> {
        Self::NAMES.iter().position(|n| *n == name).map(|i| Self::ALL[i])
    }
    /// True for metrics that read a named section.
    pub fn needs_section(self) -> bool {
        matches!(self, MetricKind::BrinkDepth | MetricKind::EndDepthRatio | MetricKind::MomentumResidual)
    }
}

/// A scalar result against its reference.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Metric {
    /// Metric name.
    pub name: String,
    /// Measured value (NaN, written as JSON null, when it could not be measured).
    #[serde(deserialize_with = "nan_if_null")]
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
}

/// Reads a number that JSON stores as null when it was NaN.
fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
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
    /// from the point volume under a one-cell tent (see [`SectionProbe::depth`]) (m).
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
    /// Box bounds moved onto the grid: field, given, used.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub snapped: Vec<(String, f64, f64)>,
    /// True when `time.max_steps` ended the run before `time.end`.
    #[serde(default)]
    pub stopped_early: bool,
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

/// Section sampling over the current points.
pub struct SectionProbe<'a, const D: usize> {
    /// Points.
    pub parts: &'a Particles<D>,
    /// Material (for pressure).
    pub water: &'a Water,
    /// Cell edge (m).
    pub cell: f64,
    /// z extent in 3D, 1 in 2D.
    pub thickness: f64,
    /// Domain x range.
    pub x_range: (f64, f64),
}

impl<const D: usize> SectionProbe<'_, D> {
    /// Water thickness in the vertical through `x`: the point volume weighted
    /// by a tent of half-width one cell centred on `x`, divided by the tent's
    /// area (one cell) and the z extent. The tent makes the value continuous in
    /// the point positions (a box window jumps by a point's volume whenever a
    /// point crosses its edge). Over a bed this is the free-surface depth.
    pub fn depth(&self, x: f64) -> f64 {
        let h = self.cell;
        let mut vol = 0.0;
        let mut weight_area = 0.0;
        // The tent's area inside the domain (it is cut at the domain's ends).
        let steps = 16;
        for k in 0..steps {
            let s = -h + (k as f64 + 0.5) * 2.0 * h / steps as f64;
            if x + s >= self.x_range.0 && x + s <= self.x_range.1 {
                weight_area += (1.0 - s.abs() / h) * 2.0 * h / steps as f64;
            }
        }
        for i in 0..self.parts.len() {
            let w = 1.0 - (self.parts.x[i][0] - x).abs() / h;
            if w > 0.0 {
                vol += w * self.parts.volume(i);
            }
        }
        vol / (weight_area * self.thickness)
    }

    /// Discharge, pressure force and momentum flux through the vertical at `x`,
    /// each as a tent-weighted point-volume sum like [`SectionProbe::depth`].
    pub fn integrals(&self, x: f64) -> SectionIntegrals {
        let h = self.cell;
        let (mut q, mut fp, mut fm) = (0.0, 0.0, 0.0);
        for i in 0..self.parts.len() {
            let w = 1.0 - (self.parts.x[i][0] - x).abs() / h;
            if w > 0.0 {
                let wv = w * self.parts.volume(i);
                let u = self.parts.v[i][0];
                q += wv * u;
                fp += wv * self.water.pressure(self.parts.density[i]);
                fm += wv * self.water.rho0 * u * u;
            }
        }
        let norm = h * self.thickness;
        SectionIntegrals { discharge: q / norm, pressure_force: fp / norm, momentum_flux: fm / norm }
    }

    /// Samples a section at `x`.
    #[allow(clippy::too_many_arguments)]
    pub fn sample(
        &self,
        name: &str,
        x: f64,
        bed: f64,
        half_width: f64,
        bins: usize,
        t: f64,
        g: f64,
        critical_depth: Option<f64>,
    ) -> SectionSample {
        let mut points = Vec::new();
        for i in 0..self.parts.len() {
            let p = &self.parts.x[i];
            if (p[0] - x).abs() <= half_width {
                let v = &self.parts.v[i];
                points.push([p[1] - bed, self.water.pressure(self.parts.density[i]), v[0], v[1]]);
            }
        }
        let top = points.iter().map(|p| p[0]).fold(0.0, f64::max);
        let depth = self.depth(x);
        let span = top.max(depth).max(1e-12);
        let mut acc = vec![(0usize, 0.0, 0.0, 0.0); bins];
        for p in &points {
            let b = ((p[0] / span * bins as f64).floor().max(0.0) as usize).min(bins - 1);
            acc[b].0 += 1;
            acc[b].1 += p[1];
            acc[b].2 += p[2];
            acc[b].3 += p[3];
        }
        let bins = acc
            .iter()
            .enumerate()
            .map(|(k, a)| {
                let n = a.0.max(1) as f64;
                ProfileBin {
                    y: (k as f64 + 0.5) * span / bins as f64,
                    count: a.0,
                    p: a.1 / n,
                    vx: a.2 / n,
                    vy: a.3 / n,
                }
            })
            .collect();
        let nondimensional = critical_depth.map(|yc| {
            let gamma = self.water.rho0 * g;
            let vc = (g * yc).sqrt();
            NonDimensional {
                critical_depth: yc,
                depth: depth / yc,
                points: points.iter().map(|p| [p[0] / yc, p[1] / (gamma * yc), p[2].hypot(p[3]) / vc]).collect(),
            }
        });
        let integrals = self.integrals(x);
        SectionSample { name: name.into(), x, t, bed, depth, top, integrals, points, bins, nondimensional }
    }
}

/// Highest point in each x-bin of width `bin` over `[lo, hi]`: the free surface
/// seen from above, as [bin centre, y].
pub fn surface_profile<const D: usize>(parts: &Particles<D>, lo: f64, hi: f64, bin: f64) -> Vec<[f64; 2]> {
    let n = ((hi - lo) / bin).ceil().max(1.0) as usize;
    let mut top = vec![f64::NEG_INFINITY; n];
    for x in &parts.x {
        let k = ((x[0] - lo) / bin).floor();
        if k >= 0.0 && (k as usize) < n {
            top[k as usize] = top[k as usize].max(x[1]);
        }
    }
    top.iter().enumerate().filter(|(_, y)| y.is_finite()).map(|(k, &y)| [lo + (k as f64 + 0.5) * bin, y]).collect()
}

/// Largest x of points within one cell of `bed`.
pub fn front_x<const D: usize>(parts: &Particles<D>, bed: f64, cell: f64) -> f64 {
    (0..parts.len()).filter(|&i| parts.x[i][1] < bed + cell).map(|i| parts.x[i][0]).fold(f64::NEG_INFINITY, f64::max)
}

/// Highest y of points within one cell of `wall` (an x position).
pub fn back_height<const D: usize>(parts: &Particles<D>, wall: f64, cell: f64) -> f64 {
    (0..parts.len()).filter(|&i| parts.x[i][0] < wall + cell).map(|i| parts.x[i][1]).fold(f64::NEG_INFINITY, f64::max)
}

/// Mean pressure at the bed under `[from, to]`, from the points of the lowest
/// cell row extrapolated hydrostatically to the bed.
pub fn bed_pressure<const D: usize>(
    parts: &Particles<D>,
    water: &Water,
    g: f64,
    bed: f64,
    cell: f64,
    from: f64,
    to: f64,
) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for i in 0..parts.len() {
        let x = &parts.x[i];
        if x[1] < bed + cell && x[0] >= from && x[0] <= to {
            sum += water.pressure(parts.density[i]) + water.rho0 * g * (x[1] - bed);
            n += 1;
        }
    }
    if n == 0 {
        0.0
    } else {
        sum / n as f64
    }
}

/// Volume-averaged horizontal velocity of the points in `[from, to]`.
pub fn mean_velocity<const D: usize>(parts: &Particles<D>, from: f64, to: f64) -> f64 {
    let (mut sv, mut s) = (0.0, 0.0);
    for i in 0..parts.len() {
        let x = parts.x[i][0];
        if x >= from && x <= to {
            let vol = parts.volume(i);
            sv += vol * parts.v[i][0];
            s += vol;
        }
    }
    if s > 0.0 {
        sv / s
    } else {
        0.0
    }
}

/// Kinetic + potential + stored elastic energy of all points (J, per metre in 2D).
pub fn total_energy<const D: usize>(parts: &Particles<D>, water: &Water, gravity: &Vector<D>) -> f64 {
    let mut e = 0.0;
    for i in 0..parts.len() {
        let m = parts.mass[i];
        let p = water.pressure(parts.density[i]);
        e += 0.5 * m * parts.v[i].norm_squared() - m * gravity.dot(&parts.x[i])
            + parts.volume(i) * p * p / (2.0 * water.bulk);
    }
    e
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
