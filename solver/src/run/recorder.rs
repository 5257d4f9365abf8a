//! The recorder of a run: the running extremes, the time series, the
//! metric windows, the section samples, the steady-state judgement, and the
//! run report built from them.
//!
//! It is told when a step has been taken ([`Recorder::record_step`]) and
//! asked to take what is due at the current time ([`Recorder::sample`]);
//! when to step and when to sample is the driver's business.
//!
//! Windowed metrics are the mean of samples taken at `window / 20`
//! intervals. A run with a fixed end samples each over the last `window`
//! before `time.end`. A run that may end at steady state (`time.steady`)
//! cannot know its end beforehand: it samples every windowed metric (and
//! the inflow and outflow masses) from the start, judges steadiness on that
//! history, and takes each metric over its own last window when it stops.

use std::collections::BTreeMap;

use crate::core::mesh::simplices_per_cell;
use crate::core::Simulation;
use crate::run::measure::Measure;
use crate::run::probe;
use crate::run::report::{
    MassReport, MeshReport, Metric, ParticleReport, Report, SectionSample, StabilityReport, SteadyReport,
};
use crate::spec::{Contact, MetricKind, OutflowPressure, Scene, SeriesKind, WallKind};

/// Samples a windowed metric takes over its window.
pub const METRIC_SAMPLES: usize = 21;

/// Running extremes for the report.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct RunStats {
    max_speed: f64,
    min_density: f64,
    max_density: f64,
    dt_min: f64,
    dt_max: f64,
    dt_sum: f64,
    particles_max: usize,
    particle_steps: f64,
    projected: u64,
}

/// One time series of the scene: what it measures, at which section, its name.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct Series {
    kind: SeriesKind,
    section: Option<usize>,
    name: String,
}

/// The history a run that may end at steady state keeps, sampled every
/// `cadence` seconds from the start.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct Steady {
    window: f64,
    tolerance: f64,
    after: f64,
    cadence: f64,
    next: f64,
    /// (t, mass in, mass out) at each sample.
    masses: Vec<[f64; 3]>,
    /// The last judgement, and the time the flow was found steady.
    verdict: Option<SteadyReport>,
}

/// What a run has measured so far.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Recorder {
    stats: RunStats,
    series: BTreeMap<String, Vec<[f64; 2]>>,
    /// The scene's series, one per section for per-section kinds.
    series_list: Vec<Series>,
    next_series: f64,
    sections: Vec<SectionSample>,
    /// The outflow rate is measured over the last this many seconds.
    outflow_window: f64,
    /// Time and outflow mass when the outflow window opened.
    outflow_mark: Option<(f64, f64)>,
    /// Samples (t, value) of each windowed metric, and when the next is due.
    metric_samples: Vec<Vec<[f64; 2]>>,
    metric_next: Vec<f64>,
    /// Default reference of each metric at its last sample.
    metric_refs: Vec<Option<f64>>,
    steady: Option<Steady>,
    /// Total energy at the start.
    energy0: f64,
}

impl Recorder {
    /// A recorder for `scene` run on `sim`, which has not stepped yet.
    pub fn new<const D: usize>(scene: &Scene, sim: &Simulation<D>) -> Self {
        let end = scene.time.end;
        let parts = sim.particles();
        let (mut min_density, mut max_density) = (f64::INFINITY, f64::NEG_INFINITY);
        for &r in &parts.density {
            min_density = min_density.min(r);
            max_density = max_density.max(r);
        }
        let stats = RunStats {
            max_speed: 0.0,
            min_density,
            max_density,
            dt_min: f64::INFINITY,
            dt_max: 0.0,
            dt_sum: 0.0,
            particles_max: sim.initial_points(),
            particle_steps: 0.0,
            projected: 0,
        };
        let outflow_window = scene
            .metrics
            .iter()
            .filter(|m| m.name == MetricKind::OutflowRate)
            .map(|m| m.window.unwrap_or(0.2))
            .fold(0.0f64, f64::max);
        let mut series_list = Vec::new();
        for &kind in &scene.output.series {
            let name = crate::wire::name(&kind);
            if kind == SeriesKind::SectionDepth {
                for (k, s) in scene.sections.iter().enumerate() {
                    series_list.push(Series { kind, section: Some(k), name: format!("{name}.{}", s.name) });
                }
            } else {
                series_list.push(Series { kind, section: None, name });
            }
        }
        let steady = scene.time.steady.as_ref().map(|st| {
            // Fine enough for the steady window and for every metric's own.
            let shortest = scene.metrics.iter().filter_map(|m| m.window).filter(|&w| w > 0.0).fold(st.window, f64::min);
            let cadence = shortest / (METRIC_SAMPLES - 1) as f64;
            Steady {
                window: st.window,
                tolerance: st.tolerance,
                after: st.after,
                cadence,
                next: 0.0,
                masses: Vec::new(),
                verdict: None,
            }
        });
        Recorder {
            stats,
            series: series_list.iter().map(|s| (s.name.clone(), Vec::new())).collect(),
            series_list,
            next_series: 0.0,
            sections: Vec::new(),
            outflow_window,
            outflow_mark: None,
            metric_samples: vec![Vec::new(); scene.metrics.len()],
            metric_next: scene.metrics.iter().map(|m| end - m.window.unwrap_or(0.0)).collect(),
            metric_refs: vec![None; scene.metrics.len()],
            steady,
            energy0: probe::total_energy(parts, sim.water(), sim.gravity()),
        }
    }

    /// True for metric `k` of `scene` if it is averaged over a window.
    fn windowed(scene: &Scene, k: usize) -> bool {
        let spec = &scene.metrics[k];
        spec.window.unwrap_or(0.0) > 0.0 && spec.name.windowed()
    }

    /// Takes the series samples, the outflow mark and the metric samples due
    /// now, and judges steadiness when the scene asks for it.
    pub fn sample<const D: usize>(&mut self, m: &Measure<'_, D>) {
        let (scene, sim) = (m.scene, m.sim);
        let end = scene.time.end;
        let eps = 1e-9 * end;
        let time = sim.time();
        if !self.series_list.is_empty() && time + eps >= self.next_series {
            for s in &self.series_list {
                let v = m.series(s.kind, s.section);
                self.series.get_mut(&s.name).expect("series exists").push([time, v]);
            }
            self.next_series = time + scene.output.series_interval;
        }
        if let Some(st) = &mut self.steady {
            if time + eps >= st.next {
                let b = sim.boundaries();
                st.masses.push([time, b.mass_in(), b.mass_out()]);
                for k in (0..scene.metrics.len()).filter(|&k| Self::windowed(scene, k)) {
                    let (v, r) = m.metric(k, None);
                    if v.is_finite() {
                        self.metric_samples[k].push([time, v]);
                    }
                    self.metric_refs[k] = r;
                }
                st.next = time + st.cadence;
                let verdict = judge(scene, st, &self.metric_samples, &self.metric_refs, time);
                st.verdict = Some(verdict);
            }
            return;
        }
        if self.outflow_mark.is_none() && time + eps >= end - self.outflow_window {
            self.outflow_mark = Some((time, sim.boundaries().mass_out()));
        }
        for k in 0..scene.metrics.len() {
            if Self::windowed(scene, k) && time + eps >= self.metric_next[k] {
                // A quantity that cannot be measured yet (no water) is skipped.
                let v = m.metric(k, None).0;
                if v.is_finite() {
                    self.metric_samples[k].push([time, v]);
                }
                let w = scene.metrics[k].window.unwrap_or(0.0);
                self.metric_next[k] += w / (METRIC_SAMPLES - 1) as f64;
            }
        }
    }

    /// The time the flow was found steady, once it is.
    pub fn steady_at(&self) -> Option<f64> {
        self.steady.as_ref().and_then(|st| st.verdict.as_ref()).and_then(|v| v.at)
    }

    /// Keeps a section sample.
    pub fn section(&mut self, s: SectionSample) {
        self.sections.push(s);
    }

    /// The section samples kept so far, in the order they were taken.
    pub fn sections(&self) -> &[SectionSample] {
        &self.sections
    }

    /// Folds the step `sim` has just taken into the running extremes.
    pub fn record_step<const D: usize>(&mut self, sim: &Simulation<D>) {
        let Some(step) = sim.last_step() else { return };
        let s = &mut self.stats;
        s.max_speed = s.max_speed.max(sim.max_speed());
        s.min_density = s.min_density.min(step.pass.min_density);
        s.max_density = s.max_density.max(step.pass.max_density);
        s.dt_min = s.dt_min.min(step.dt);
        s.dt_max = s.dt_max.max(step.dt);
        s.dt_sum += step.dt;
        s.particles_max = s.particles_max.max(sim.particles().len());
        s.particle_steps += step.points as f64;
        s.projected += step.pass.projected as u64;
    }

    /// Final metrics: windowed ones are the mean of their samples over their
    /// window, with the spread and the fitted slope.
    fn metrics<const D: usize>(&self, m: &Measure<'_, D>) -> Vec<Metric> {
        let scene = m.scene;
        let now = m.sim.time();
        // A run judged for steadiness takes the outflow rate over the window
        // before its own end, from the mass history.
        let outflow_mark = match &self.steady {
            Some(st) => {
                let w = self.outflow_window;
                st.masses.iter().find(|s| s[0] >= now - w - 1e-9 * now.max(1.0)).map(|s| (s[0], s[2]))
            }
            None => self.outflow_mark,
        };
        (0..scene.metrics.len())
            .map(|k| {
                let spec = &scene.metrics[k];
                let name = crate::wire::name(&spec.name);
                let (last, default_ref) = m.metric(k, outflow_mark);
                let reference = spec.reference.or(default_ref);
                let w = spec.window.unwrap_or(0.0);
                let all = &self.metric_samples[k];
                let s: Vec<[f64; 2]> = if self.steady.is_some() {
                    all.iter().filter(|s| s[0] >= now - w - 1e-9 * now.max(1.0)).copied().collect()
                } else {
                    all.clone()
                };
                if Self::windowed(scene, k) && !s.is_empty() {
                    let n = s.len() as f64;
                    let mean = s.iter().map(|s| s[1]).sum::<f64>() / n;
                    let spread = (s.iter().map(|s| (s[1] - mean).powi(2)).sum::<f64>() / n).sqrt();
                    let mut metric = Metric::new(&name, mean, reference);
                    metric.window = spec.window;
                    metric.samples = Some(s.len());
                    metric.spread = Some(spread);
                    metric.last = Some(last);
                    metric.slope = slope(&s);
                    metric
                } else {
                    Metric::new(&name, last, reference)
                }
            })
            .collect()
    }

    /// The run report, after `wall` seconds of stepping.
    pub fn report<const D: usize>(&self, m: &Measure<'_, D>, wall: f64, stopped_early: bool) -> Report {
        let (scene, sim) = (m.scene, m.sim);
        let mesh = sim.mesh();
        let ns = simplices_per_cell(D);
        let present = (0..mesh.cell_count()).filter(|&c| mesh.kind(c).present()).count();
        let nodes = sim.boundaries().nodes.full_volume.iter().filter(|&&v| v > 0.0).count();
        let s = &self.stats;
        let water = sim.water();
        let c = water.wave_speed();
        let parts = sim.particles();
        let steps = sim.steps();
        let energy1 = probe::total_energy(parts, water, sim.gravity());
        let closed = scene.inflow.is_empty() && scene.outflow.is_empty();
        let metrics = self.metrics(m);
        let steady = self.steady.as_ref().and_then(|st| st.verdict.clone());
        Report {
            case: scene.name.clone(),
            dimension: D,
            mesh: MeshReport { cell: mesh.h, elements: present * ns, nodes },
            ppe: scene.particles.per_element,
            steps,
            dt: if steps > 0 { s.dt_sum / steps as f64 } else { sim.stable_dt().0 },
            dt_min: if steps > 0 { s.dt_min } else { 0.0 },
            dt_max: s.dt_max,
            dt_limit: crate::wire::name(&sim.last_dt().1),
            end_time: sim.time(),
            wall_seconds: wall,
            threads: rayon::current_num_threads(),
            particle_steps_per_second: if wall > 0.0 { s.particle_steps / wall } else { 0.0 },
            particles: ParticleReport { initial: sim.initial_points(), r#final: parts.len(), max: s.particles_max },
            mass: MassReport {
                initial: sim.initial_mass(),
                r#final: parts.total_mass(),
                inflow: sim.boundaries().mass_in(),
                outflow: sim.boundaries().mass_out(),
                balance_error: sim.mass_balance_error(),
            },
            stability: StabilityReport {
                max_speed: s.max_speed,
                min_density: s.min_density,
                max_density: s.max_density,
                wave_speed: c,
                max_mach: s.max_speed / c,
                energy_drift: (closed && self.energy0.abs() > 0.0)
                    .then(|| (energy1 - self.energy0) / self.energy0.abs()),
                corner_projections: s.projected,
            },
            features: features(scene),
            metrics,
            series: self.series.clone(),
            sections: self.sections.clone(),
            surface: if scene.output.surface_profile {
                let (lo, hi) = m.frame.x_range;
                probe::surface_profile(parts, m.bulk(), lo, hi, 0.5 * mesh.h)
            } else {
                Vec::new()
            },
            snapped: {
                let mut snapped = crate::spec::build::snapped_fields(&sim.geometry().snapped);
                snapped.extend(crate::spec::build::water_boxes::<D>(scene).1);
                snapped
            },
            stopped_early,
            steady_at: steady.as_ref().and_then(|v| v.at),
            steady,
            failure: None,
            resumed_from: None,
        }
    }
}

/// Least-squares slope of (t, value) samples (per second); none for fewer
/// than two distinct times.
fn slope(s: &[[f64; 2]]) -> Option<f64> {
    let n = s.len() as f64;
    if s.len() < 2 {
        return None;
    }
    let (mt, mv) = (s.iter().map(|p| p[0]).sum::<f64>() / n, s.iter().map(|p| p[1]).sum::<f64>() / n);
    let stt: f64 = s.iter().map(|p| (p[0] - mt).powi(2)).sum();
    (stt > 0.0).then(|| s.iter().map(|p| (p[0] - mt) * (p[1] - mv)).sum::<f64>() / stt)
}

/// Judges steadiness at `now` from the history: the outflow over the last
/// window against the inflow, and each windowed metric's mean over the last
/// window against the one before. Residual metrics (reference 0) are not
/// judged: their target is zero, a drift relative to it means nothing.
fn judge(scene: &Scene, st: &Steady, samples: &[Vec<[f64; 2]>], refs: &[Option<f64>], now: f64) -> SteadyReport {
    let (w, tol) = (st.window, st.tolerance);
    let eps = 1e-9 * now.max(1.0);
    let mut report = SteadyReport { window: w, tolerance: tol, at: None, outflow_ratio: None, drifts: Vec::new() };
    // Two full windows of history are needed.
    let Some(first) = st.masses.first() else { return report };
    let enough = now - first[0] + eps >= 2.0 * w && now + eps >= st.after;
    let mut steady = enough;
    if !scene.inflow.is_empty() && !scene.outflow.is_empty() {
        let then = st.masses.iter().find(|s| s[0] >= now - w - eps);
        let last = st.masses.last();
        if let (Some(a), Some(b)) = (then, last) {
            let (din, dout) = (b[1] - a[1], b[2] - a[2]);
            let ratio = if din > 0.0 { dout / din } else { f64::NAN };
            report.outflow_ratio = Some(ratio);
            steady &= (ratio - 1.0).abs() <= tol;
        }
    }
    for (k, spec) in scene.metrics.iter().enumerate() {
        let judged = spec.window.unwrap_or(0.0) > 0.0 && spec.name.windowed();
        let reference = spec.reference.or(refs[k]);
        if !judged || reference == Some(0.0) {
            continue;
        }
        let mean = |lo: f64, hi: f64| {
            let v: Vec<f64> =
                samples[k].iter().filter(|s| s[0] >= lo - eps && s[0] <= hi + eps).map(|s| s[1]).collect();
            (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
        };
        let drift = match (mean(now - w, now), mean(now - 2.0 * w, now - w)) {
            (Some(m1), Some(m0)) => {
                let scale = reference.filter(|r| *r != 0.0).unwrap_or(m1).abs();
                (m1 - m0).abs() / scale.max(f64::MIN_POSITIVE)
            }
            _ => f64::INFINITY,
        };
        steady &= drift <= tol;
        report.drifts.push((crate::wire::name(&spec.name), drift));
    }
    if steady {
        report.at = Some(now);
    }
    report
}

/// The mechanisms a scene switches on, for the report.
fn features(scene: &Scene) -> Vec<String> {
    let i = &scene.integration;
    let mut f: Vec<&str> = Vec::new();
    if i.mixed {
        f.push("mixed_integration");
    }
    if i.strain_smoothing {
        f.push("strain_smoothing");
    }
    if i.pressure_smoothing {
        f.push("pressure_smoothing");
    }
    if scene.material.viscosity > 0.0 {
        f.push("viscosity");
    }
    if !scene.inflow.is_empty() {
        f.push("inflow");
    }
    if !scene.outflow.is_empty() {
        f.push("outflow");
        if scene.outflow.iter().any(|o| o.pressure != OutflowPressure::Zero) {
            f.push("outflow_pressure");
        }
    }
    if !scene.sections.is_empty() {
        f.push("sections");
    }
    f.push(match scene.boundary.walls {
        WallKind::Slip => "slip_walls",
        WallKind::NoSlip => "no_slip_walls",
    });
    f.push(match scene.boundary.contact {
        Contact::Separable => "separable_walls",
        Contact::Bilateral => "bilateral_walls",
    });
    if scene.time.steady.is_some() {
        f.push("steady_state");
    }
    f.into_iter().map(String::from).collect()
}

#[cfg(test)]
mod tests {
    use super::slope;

    #[test]
    fn slope_is_the_least_squares_fit() {
        assert_eq!(slope(&[[0.0, 1.0], [1.0, 3.0], [2.0, 5.0]]), Some(2.0));
        assert_eq!(slope(&[[0.0, 1.0]]), None);
        assert!(slope(&[[0.0, 1.0], [1.0, 2.0], [2.0, 1.0]]).unwrap().abs() < 1e-15);
    }
}
