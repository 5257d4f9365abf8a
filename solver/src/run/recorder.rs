//! The recorder of a run: the running extremes, the time series, the
//! metric windows and the section samples, and the run report built from
//! them.
//!
//! It is told when a step has been taken ([`Recorder::record_step`]) and
//! asked to take what is due at the current time ([`Recorder::sample`]);
//! when to step and when to sample is the driver's business.

use std::collections::BTreeMap;

use crate::core::mesh::simplices_per_cell;
use crate::core::Simulation;
use crate::run::measure::Measure;
use crate::run::probe;
use crate::run::report::{MassReport, MeshReport, Metric, ParticleReport, Report, SectionSample, StabilityReport};
use crate::spec::{Contact, OutflowPressure, Scene, SeriesKind, WallKind};

/// Samples a windowed metric takes over its window.
pub const METRIC_SAMPLES: usize = 21;

/// Running extremes for the report.
#[derive(Debug, Clone)]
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

/// What a run has measured so far.
#[derive(Debug, Clone)]
pub struct Recorder {
    stats: RunStats,
    series: BTreeMap<String, Vec<[f64; 2]>>,
    /// The scene's series and their names, in the scene's order.
    series_kinds: Vec<(SeriesKind, String)>,
    next_series: f64,
    sections: Vec<SectionSample>,
    /// The outflow rate is measured over the last this many seconds.
    outflow_window: f64,
    /// Time and outflow mass when the outflow window opened.
    outflow_mark: Option<(f64, f64)>,
    /// Samples of each windowed metric, and when the next is due.
    metric_samples: Vec<Vec<f64>>,
    metric_next: Vec<f64>,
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
            .filter(|m| m.name == crate::spec::MetricKind::OutflowRate)
            .map(|m| m.window.unwrap_or(0.2))
            .fold(0.0f64, f64::max);
        let series_kinds: Vec<(SeriesKind, String)> =
            scene.output.series.iter().map(|k| (*k, crate::wire::name(k))).collect();
        Recorder {
            stats,
            series: series_kinds.iter().map(|(_, n)| (n.clone(), Vec::new())).collect(),
            series_kinds,
            next_series: 0.0,
            sections: Vec::new(),
            outflow_window,
            outflow_mark: None,
            metric_samples: vec![Vec::new(); scene.metrics.len()],
            metric_next: scene.metrics.iter().map(|m| end - m.window.unwrap_or(0.0)).collect(),
            energy0: probe::total_energy(parts, sim.water(), sim.gravity()),
        }
    }

    /// True for metric `k` of `scene` if it is averaged over a window.
    fn windowed(scene: &Scene, k: usize) -> bool {
        let spec = &scene.metrics[k];
        spec.window.unwrap_or(0.0) > 0.0 && spec.name.windowed()
    }

    /// Takes the series samples, the outflow mark and the metric samples due now.
    pub fn sample<const D: usize>(&mut self, m: &Measure<'_, D>) {
        let (scene, sim) = (m.scene, m.sim);
        let end = scene.time.end;
        let eps = 1e-9 * end;
        let time = sim.time();
        if !self.series_kinds.is_empty() && time + eps >= self.next_series {
            for (k, name) in &self.series_kinds {
                let v = m.series(*k);
                self.series.get_mut(name).expect("series exists").push([time, v]);
            }
            self.next_series = time + scene.output.series_interval;
        }
        if self.outflow_mark.is_none() && time + eps >= end - self.outflow_window {
            self.outflow_mark = Some((time, sim.boundaries().mass_out()));
        }
        for k in 0..scene.metrics.len() {
            if Self::windowed(scene, k) && time + eps >= self.metric_next[k] {
                // A quantity that cannot be measured yet (no water) is skipped.
                let v = m.metric(k, None).0;
                if v.is_finite() {
                    self.metric_samples[k].push(v);
                }
                let w = scene.metrics[k].window.unwrap_or(0.0);
                self.metric_next[k] += w / (METRIC_SAMPLES - 1) as f64;
            }
        }
    }

    /// Keeps a section sample.
    pub fn section(&mut self, s: SectionSample) {
        self.sections.push(s);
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

    /// Final metrics: windowed ones are the mean of their samples.
    fn metrics<const D: usize>(&self, m: &Measure<'_, D>) -> Vec<Metric> {
        let scene = m.scene;
        (0..scene.metrics.len())
            .map(|k| {
                let spec = &scene.metrics[k];
                let name = crate::wire::name(&spec.name);
                let (now, default_ref) = m.metric(k, self.outflow_mark);
                let reference = spec.reference.or(default_ref);
                let s = &self.metric_samples[k];
                if Self::windowed(scene, k) && !s.is_empty() {
                    let n = s.len() as f64;
                    let mean = s.iter().sum::<f64>() / n;
                    let spread = (s.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
                    let mut metric = Metric::new(&name, mean, reference);
                    metric.window = spec.window;
                    metric.samples = Some(s.len());
                    metric.spread = Some(spread);
                    metric.last = Some(now);
                    metric
                } else {
                    Metric::new(&name, now, reference)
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
            failure: None,
        }
    }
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
    f.into_iter().map(String::from).collect()
}
