//! The quantities a scene asks for, measured on a simulation now: its time
//! series, its metrics and its section samples.

use crate::core::boundary::solids::nearest;
use crate::core::mesh::{CellKind, Vector};
use crate::core::Simulation;
use crate::run::probe::{self, SectionProbe};
use crate::run::report::SectionSample;
use crate::spec::build::to_box;
use crate::spec::{MetricKind, Scene, SeriesKind};

/// Where a scene's measurements are taken from: the bed (lowest domain y),
/// the left wall (lowest domain x), the domain's x range and z extent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    /// Lowest y of the domain boxes (m).
    pub bed: f64,
    /// Lowest x of the domain boxes (m).
    pub left: f64,
    /// x range of the domain boxes (m).
    pub x_range: (f64, f64),
    /// z extent of the first box in 3D, 1 in 2D (m).
    pub thickness: f64,
    /// Centroid of the water and the time when the run started.
    pub start: (Vector<3>, f64),
}

impl Frame {
    /// The frame of `scene` run in `D` dimensions.
    pub fn of<const D: usize>(scene: &Scene) -> Self {
        let (mut bed, mut left) = (f64::INFINITY, f64::INFINITY);
        let mut xmax = f64::NEG_INFINITY;
        for b in &scene.mesh.boxes {
            let (lo, hi) = to_box::<D>(&b.min, &b.max, scene.thickness());
            bed = bed.min(lo[1]);
            left = left.min(lo[0]);
            xmax = xmax.max(hi[0]);
        }
        let thickness = if D == 3 {
            let b = &scene.mesh.boxes[0];
            let (lo, hi) = to_box::<D>(&b.min, &b.max, scene.thickness());
            hi[2] - lo[2]
        } else {
            1.0
        };
        Frame { bed, left, x_range: (left, xmax), thickness, start: (Vector::<3>::zeros(), 0.0) }
    }

    /// The frame with the start of the run taken from `sim`.
    pub fn starting_from<const D: usize>(mut self, sim: &Simulation<D>) -> Self {
        self.start = (centroid(sim.particles()), sim.time());
        self
    }
}

/// Mass centroid of the points, padded to three components.
fn centroid<const D: usize>(parts: &crate::core::particles::Particles<D>) -> Vector<3> {
    let mut c = Vector::<3>::zeros();
    let mut m = 0.0;
    for i in 0..parts.len() {
        for d in 0..D {
            c[d] += parts.mass[i] * parts.x[i][d];
        }
        m += parts.mass[i];
    }
    if m > 0.0 {
        c / m
    } else {
        c
    }
}

/// A scene's measurements on a simulation at its current time.
///
/// Depths, fronts, section profiles and the surface profile are taken over
/// the water body only: a point is left out when it is detached (spray:
/// every node of its element holds less than `material.detached_fill` of
/// its full share, [`Simulation::detached_points`]), so one stray point
/// moves none of them. The rule is evaluated once per measurement time,
/// when the first quantity that needs it is taken.
pub struct Measure<'a, const D: usize> {
    /// What to measure.
    pub scene: &'a Scene,
    /// What to measure it on.
    pub sim: &'a Simulation<D>,
    /// Where.
    pub frame: &'a Frame,
    bulk: std::cell::OnceCell<Vec<bool>>,
}

impl<'a, const D: usize> Measure<'a, D> {
    /// Measurements of `scene` on `sim` now, in `frame`.
    pub fn new(scene: &'a Scene, sim: &'a Simulation<D>, frame: &'a Frame) -> Self {
        Measure { scene, sim, frame, bulk: std::cell::OnceCell::new() }
    }

    /// Per point, whether it belongs to the water body (is not detached).
    pub fn bulk(&self) -> &[bool] {
        self.bulk.get_or_init(|| self.sim.detached_points().iter().map(|d| !d).collect())
    }

    fn probe(&self) -> SectionProbe<'_, D> {
        SectionProbe {
            parts: self.sim.particles(),
            bulk: self.bulk(),
            water: self.sim.water(),
            cell: self.sim.mesh().h,
            thickness: self.frame.thickness,
            x_range: self.frame.x_range,
        }
    }

    /// Bed under x: the lowest domain cell of the column just upstream of x.
    pub fn bed_at(&self, x: f64) -> f64 {
        let mesh = self.sim.mesh();
        let h = mesh.h;
        let i = ((x - 1e-9 * h - mesh.origin[0]) / h).floor() as i64;
        let mut lowest = f64::INFINITY;
        for c in 0..mesh.cell_count() {
            if mesh.kind(c) == CellKind::Domain && mesh.cell_coords(c)[0] == i {
                lowest = lowest.min(mesh.cell_min(c)[1]);
            }
        }
        if lowest.is_finite() {
            lowest
        } else {
            self.frame.bed
        }
    }

    /// Samples section `k` of the scene.
    pub fn section(&self, k: usize) -> SectionSample {
        let s = &self.scene.sections[k];
        let bed = s.bed.unwrap_or_else(|| self.bed_at(s.x));
        let hw = s.half_width.unwrap_or(self.sim.mesh().h / 10.0);
        let (t, g, yc) = (self.sim.time(), self.sim.g(), self.scene.output.critical_depth);
        self.probe().sample(&s.name, s.x, bed, hw, s.bins, t, g, yc)
    }

    /// The value of a time series; `section` is the scene section a
    /// per-section series reads.
    pub fn series(&self, kind: SeriesKind, section: Option<usize>) -> f64 {
        let (sim, h, frame) = (self.sim, self.sim.mesh().h, self.frame);
        let parts = sim.particles();
        match kind {
            SeriesKind::FrontX => probe::front_x(parts, self.bulk(), frame.bed, h),
            SeriesKind::BackHeight => probe::back_height(parts, self.bulk(), frame.left, h),
            SeriesKind::BottomPressure => {
                probe::bed_pressure(parts, sim.water(), sim.g(), frame.bed, h, f64::MIN, f64::MAX)
            }
            SeriesKind::Particles => parts.len() as f64,
            SeriesKind::Mass => parts.total_mass(),
            SeriesKind::MaxSpeed => sim.max_speed(),
            SeriesKind::Energy => probe::total_energy(parts, sim.water(), sim.gravity()),
            SeriesKind::InflowMass => sim.boundaries().mass_in(),
            SeriesKind::OutflowMass => sim.boundaries().mass_out(),
            SeriesKind::Dt => sim.last_dt().0,
            SeriesKind::SectionDepth => section.map_or(f64::NAN, |k| self.probe().depth(self.scene.sections[k].x)),
        }
    }

    /// The depth threshold of `jump_toe`: the metric's `level`, or halfway
    /// between the first side inflow's depth and the first hydrostatic
    /// outflow's level above its bed (validation makes sure one exists).
    fn toe_level(&self, k: usize) -> f64 {
        let scene = self.scene;
        if let Some(l) = scene.metrics[k].level {
            return l;
        }
        let inflow = scene.inflow.iter().find(|i| i.face.axis() == 0).map(|i| i.max[1] - i.min[1]);
        let outflow = scene
            .outflow
            .iter()
            .find(|o| o.pressure != crate::spec::OutflowPressure::Zero)
            .and_then(|o| o.level.map(|l| l - o.min[1].max(self.frame.bed)));
        match (inflow, outflow) {
            (Some(y1), Some(y2)) => 0.5 * (y1 + y2),
            _ => f64::NAN,
        }
    }

    /// Largest relative error of the element pressures against hydrostatic
    /// under the first water body's surface, over the elements deeper than a
    /// quarter of its depth.
    fn hydrostatic_error(&self) -> f64 {
        let (sim, scene) = (self.sim, self.scene);
        let Some(w) = scene.water.first() else { return f64::NAN };
        let surface = w.surface.unwrap_or(w.max[1]);
        let depth = surface - w.min[1];
        let (parts, mesh) = (sim.particles(), sim.mesh());
        let mut groups: std::collections::HashMap<usize, (f64, f64, f64)> = Default::default();
        for i in 0..parts.len() {
            let Some(loc) = mesh.locate(&parts.x[i]) else { continue };
            let g = groups.entry(loc.elem).or_default();
            let v = parts.volume(i);
            g.0 += v;
            g.1 += v * parts.x[i][1];
            g.2 += v * sim.pressure(i);
        }
        let rho_g = sim.water().rho0 * sim.g();
        groups
            .values()
            .filter(|(v, vy, _)| surface - vy / v >= 0.25 * depth)
            .map(|(v, vy, vp)| {
                let exact = rho_g * (surface - vy / v);
                (vp / v - exact).abs() / exact
            })
            .fold(0.0, f64::max)
    }

    /// Reference depth: the first inflow's opening height, else the first
    /// water body's. None for an inflow given by discharge: its opening
    /// reaches above the water, whose depth is free (a dyke's read "94 %"
    /// against its 0.35 m opening); such scenes give their own reference.
    fn reference_depth(&self) -> Option<f64> {
        if let Some(i) = self.scene.inflow.first() {
            if i.discharge.is_some() {
                return None;
            }
            if i.face.axis() != 1 {
                return Some(i.max[1] - i.min[1]);
            }
        }
        self.scene.water.first().map(|w| w.surface.unwrap_or(w.max[1]) - w.min[1])
    }

    /// Value of metric `k` of the scene now, and its default reference. The
    /// outflow rate is taken since `outflow_mark` (time, mass out then).
    pub fn metric(&self, k: usize, outflow_mark: Option<(f64, f64)>) -> (f64, Option<f64>) {
        let spec = &self.scene.metrics[k];
        let sim = self.sim;
        let (parts, water, g, time) = (sim.particles(), sim.water(), sim.g(), sim.time());
        let h = sim.mesh().h;
        let rho0 = water.rho0;
        let yc = self.scene.output.critical_depth;
        let (xlo, xhi) = self.frame.x_range;
        let bed = self.frame.bed;
        let from = spec.from.unwrap_or(xlo + 0.25 * (xhi - xlo));
        let to = spec.to.unwrap_or(xlo + 0.75 * (xhi - xlo));
        let inflow_v = sim.boundaries().inflows.first().map(|i| i.speed(time));
        let inflow_rate = sim.boundaries().inflows.iter().map(|i| i.mass_rate(time, rho0)).sum::<f64>();
        let section_depth = || {
            let name = spec.section.as_deref().unwrap_or_default();
            self.scene.sections.iter().find(|s| s.name == name).map_or(f64::NAN, |s| self.probe().depth(s.x))
        };
        match spec.name {
            MetricKind::BottomPressure => {
                let (lo, hi) = (spec.from.unwrap_or(f64::MIN), spec.to.unwrap_or(f64::MAX));
                let v = probe::bed_pressure(parts, water, g, bed, h, lo, hi);
                (v, self.reference_depth().map(|d| rho0 * g * d))
            }
            MetricKind::FrontX => (probe::front_x(parts, self.bulk(), bed, h), None),
            MetricKind::Depth => {
                let probe = self.probe();
                let n = ((to - from) / h).round().max(1.0) as usize;
                let sum: f64 = (0..=n).map(|i| probe.depth(from + (to - from) * i as f64 / n as f64)).sum();
                (sum / (n + 1) as f64, self.reference_depth())
            }
            MetricKind::MeanVelocity => (probe::mean_velocity(parts, from, to), inflow_v),
            MetricKind::BedPressure => {
                let v = probe::bed_pressure(parts, water, g, bed, h, from, to);
                (v, self.reference_depth().map(|d| rho0 * g * d))
            }
            MetricKind::OutflowRate => {
                let out = sim.boundaries().mass_out();
                let rate = match outflow_mark {
                    Some((t0, m0)) if time > t0 => (out - m0) / (time - t0),
                    _ => 0.0,
                };
                let reference = (!sim.boundaries().inflows.is_empty()).then_some(inflow_rate);
                (rate, reference)
            }
            MetricKind::BrinkDepth => (section_depth(), yc.map(|y| 0.715 * y)),
            MetricKind::EndDepthRatio => (yc.map_or(f64::NAN, |y| section_depth() / y), Some(0.715)),
            MetricKind::MassBalance => (sim.mass_balance_error(), Some(0.0)),
            MetricKind::MaxSpeed => (parts.v.iter().map(|v| v.norm()).fold(0.0, f64::max), Some(0.0)),
            MetricKind::HydrostaticError => (self.hydrostatic_error(), Some(0.0)),
            MetricKind::CentroidAcceleration => {
                let gravity = sim.gravity();
                let dir: Vector<3> = match &spec.direction {
                    Some(d) => Vector::<3>::from_fn(|k, _| d.get(k).copied().unwrap_or(0.0)),
                    None => Vector::<3>::from_fn(|k, _| if k < D { gravity[k] } else { 0.0 }),
                };
                let dir = dir.try_normalize(0.0).unwrap_or_else(Vector::<3>::zeros);
                let (c0, t0) = self.frame.start;
                let dt = time - t0;
                let a = if dt > 0.0 { 2.0 * (centroid(parts) - c0).dot(&dir) / (dt * dt) } else { f64::NAN };
                (a, None)
            }
            MetricKind::HeadOverCrest => {
                let name = spec.section.as_deref().unwrap_or_default();
                let Some(sec) = self.scene.sections.iter().find(|s| s.name == name) else { return (f64::NAN, None) };
                let bed = sec.bed.unwrap_or_else(|| self.bed_at(sec.x));
                let probe = self.probe();
                let depth = probe.depth(sec.x);
                let u = if depth > 0.0 { probe.integrals(sec.x).discharge / depth } else { 0.0 };
                let head = bed + depth - spec.level.unwrap_or(0.0) + u * u / (2.0 * g);
                (head, yc.map(|y| 1.5 * y))
            }
            MetricKind::MeanSpeed => {
                let (mut sv, mut v) = (0.0, 0.0);
                for i in 0..parts.len() {
                    if parts.x[i][0] >= from && parts.x[i][0] <= to {
                        let vol = parts.volume(i);
                        sv += vol * parts.v[i].norm();
                        v += vol;
                    }
                }
                (if v > 0.0 { sv / v } else { f64::NAN }, None)
            }
            MetricKind::JumpToe => {
                let (lo, hi) = (spec.from.unwrap_or(xlo), spec.to.unwrap_or(xhi));
                let (level, probe) = (self.toe_level(k), self.probe());
                let n = ((hi - lo) / (0.25 * h)).ceil().max(1.0) as usize;
                let toe = (0..=n).map(|i| lo + (hi - lo) * i as f64 / n as f64).find(|&x| probe.depth(x) > level);
                (toe.unwrap_or(f64::NAN), None)
            }
            MetricKind::Packing => {
                // A cell a solid's surface may cut holds water on its open
                // part only: leave out those whose centre is within half a
                // cell diagonal of a solid.
                let shapes = sim.boundaries().solids.shapes();
                let reach = 0.5 * h * (D as f64).sqrt();
                let clear = |x: &Vector<D>| nearest(shapes, x).is_none_or(|(_, p)| p.distance >= reach);
                // Axes the domain spans by three cells or more (the grid
                // holds a layer of cells outside the domain on either side).
                let spans = sim.mesh().cells.map(|n| n >= 3 + 2);
                (probe::packing(parts, self.bulk(), h, spans, (from, to), clear), Some(1.0))
            }
            MetricKind::MomentumResidual => {
                let name = spec.section.as_deref().unwrap_or_default();
                let Some(sec) = self.scene.sections.iter().find(|s| s.name == name) else { return (f64::NAN, None) };
                let up = spec.from.unwrap_or(sec.x - 3.5 * yc.unwrap_or(0.0));
                let probe = self.probe();
                let m_up = probe.integrals(up).momentum();
                let m_brink = probe.integrals(sec.x).momentum();
                let residual = if m_up > 0.0 { (m_up - m_brink) / m_up } else { f64::NAN };
                (residual, Some(0.0))
            }
        }
    }
}
