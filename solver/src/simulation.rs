//! The pipeline: a simulation owns its state and advances it one explicit step
//! at a time, in the order of SOLVER.md §3.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use crate::boundary::{seed_cell, Boundaries};
use crate::constitutive::Water;
use crate::error::{SceneError, SolverError};
use crate::geometry::{to_box, to_vector, Geometry};
use crate::grid;
use crate::integration::{classify, internal_force, IntegrationRule};
use crate::mesh::{simplices_per_cell, CellKind, GridMesh, Vector};
use crate::outputs::{self, Metric, MetricKind, Report, SectionProbe, SectionSample, SeriesKind};
use crate::particles::{Particles, SortScratch};
use crate::scene::{InitialStress, OutflowPressure, Scene};
use crate::smoothing::{strain_increments, SmoothingScratch};
use crate::stages::{Stage, StageClock, StageTimes};
use crate::timestep::{StepLimit, TimeStepper};
use crate::transfer::{self, Accum, Elements, Grid, Locations, PositionInputs};

/// Samples a windowed metric takes over its window.
const METRIC_SAMPLES: usize = 21;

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

/// Receives what a run produces while it runs. Every method has a default
/// that ignores the event.
pub trait Observer {
    /// Called at a bounded rate (about five times per wall second) and at the end.
    fn progress(&mut self, _p: &Progress) {}
    /// Called when a section sample is taken.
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

/// A simulation in `D` dimensions, built from a validated scene.
pub struct Simulation<const D: usize> {
    scene: Scene,
    geo: Geometry<D>,
    water: Water,
    gravity: Vector<D>,
    g: f64,
    rule: IntegrationRule,
    /// Elements next to an outflow opening (see [`classify`]).
    outlet: Vec<bool>,
    stepper: TimeStepper,
    bounds: Boundaries<D>,
    particles: Particles<D>,
    /// Where each point was last located (kept by the position pass).
    locs: Locations,
    /// True when the scatter buffers hold the mapping of the current points
    /// (the position pass did it); false after points were added or reordered.
    mapped: bool,
    grid: Grid<D>,
    elems: Elements,
    acc: Vec<Accum<D>>,
    smoothing: SmoothingScratch,
    sort: SortScratch<D>,
    flags: Vec<u8>,
    /// Indices of the points an outflow removes this step.
    removed: Vec<u32>,
    time: f64,
    steps: u64,
    dt: f64,
    limit: StepLimit,
    max_speed: f64,
    mass_initial: f64,
    particles_initial: usize,
    stats: RunStats,
    features: Vec<String>,
    /// Bed level (lowest domain y) and left wall (lowest domain x).
    bed: f64,
    left: f64,
    x_range: (f64, f64),
    /// Wall time per stage, when switched on ([`Simulation::time_stages`]).
    stage_times: Option<StageTimes>,
}

impl<const D: usize> Simulation<D> {
    /// Builds the mesh, boundaries and initial points of a scene.
    ///
    /// The scene must ask for this dimension; it is validated again here.
    pub fn new(scene: &Scene) -> Result<Self, SolverError> {
        scene.validate()?;
        if scene.dimension != D {
            return Err(SceneError::Invalid {
                field: "dimension".into(),
                value: scene.dimension.to_string(),
                allowed: format!("{D} for this simulation type"),
            }
            .into());
        }
        let geo = Geometry::<D>::build(scene)?;
        let water = Water::new(&scene.material);
        let gravity = to_vector::<D>(&scene.gravity, 0.0);
        let g = scene.g();
        let mesh = &geo.mesh;
        let ve = mesh.element_volume();
        let filled_volume = scene.integration.fill_threshold * ve;
        let rule = IntegrationRule { mixed: scene.integration.mixed, filled_volume, element_volume: ve };
        let stepper = TimeStepper::new(&water, D, mesh.min_edge(), scene.time.courant, scene.time.max_dt);
        let bounds = Boundaries::new(scene, &geo, &water);

        // Capacity: a full domain plus the layers, so inflow never reallocates.
        let ppe = scene.particles.per_element;
        let ns = simplices_per_cell(D);
        let present = (0..mesh.cell_count()).filter(|&c| mesh.kind(c).present()).count();
        let mut particles = Particles::with_capacity(present * ns * ppe + 16);
        seed_water(scene, &geo, &water, g, &mut particles)?;
        let mut bounds = bounds;
        for inflow in &mut bounds.inflows {
            inflow.start(&mut particles, 0.0);
        }
        let threads = rayon::current_num_threads().max(1);
        let nodes = mesh.node_count();
        let slots = mesh.element_slots();
        let mut features = Vec::new();
        if scene.integration.mixed {
            features.push("mixed_integration".to_string());
        }
        if scene.integration.strain_smoothing {
            features.push("strain_smoothing".to_string());
        }
        if scene.integration.pressure_smoothing {
            features.push("pressure_smoothing".to_string());
        }
        if water.mu > 0.0 {
            features.push("viscosity".to_string());
        }
        if !scene.inflow.is_empty() {
            features.push("inflow".to_string());
        }
        if !scene.outflow.is_empty() {
            features.push("outflow".to_string());
            if scene.outflow.iter().any(|o| o.pressure != OutflowPressure::Zero) {
                features.push("outflow_pressure".to_string());
            }
        }
        if !scene.sections.is_empty() {
            features.push("sections".to_string());
        }
        features.push(match scene.boundary.walls {
            crate::scene::WallKind::Slip => "slip_walls".to_string(),
            crate::scene::WallKind::NoSlip => "no_slip_walls".to_string(),
        });
        let (mut bed, mut left) = (f64::INFINITY, f64::INFINITY);
        let mut xmax = f64::NEG_INFINITY;
        for b in &scene.mesh.boxes {
            let (lo, hi) = to_box::<D>(&b.min, &b.max, geo.thickness);
            bed = bed.min(lo[1]);
            left = left.min(lo[0]);
            xmax = xmax.max(hi[0]);
        }
        let mut outlet = vec![false; slots];
        for layer in &geo.outflows {
            for &c in &layer.inner {
                outlet[c * ns..(c + 1) * ns].fill(true);
            }
        }
        let mass_initial = particles.total_mass();
        let n0 = particles.len();
        let mut sim = Simulation {
            scene: scene.clone(),
            water,
            gravity,
            g,
            rule,
            outlet,
            stepper,
            bounds,
            locs: Locations::with_capacity(particles.x.capacity()),
            mapped: false,
            particles,
            grid: Grid::new(nodes),
            elems: Elements::new(slots),
            acc: (0..threads).map(|_| Accum::new(nodes, slots)).collect(),
            smoothing: SmoothingScratch::new(nodes),
            sort: SortScratch::default(),
            flags: Vec::new(),
            removed: Vec::new(),
            time: 0.0,
            steps: 0,
            dt: 0.0,
            limit: StepLimit::Acoustic,
            max_speed: 0.0,
            mass_initial,
            particles_initial: n0,
            stats: RunStats {
                max_speed: 0.0,
                min_density: f64::INFINITY,
                max_density: f64::NEG_INFINITY,
                dt_min: f64::INFINITY,
                dt_max: 0.0,
                dt_sum: 0.0,
                particles_max: n0,
                particle_steps: 0.0,
                projected: 0,
            },
            features,
            bed,
            left,
            x_range: (left, xmax),
            stage_times: None,
            geo,
        };
        sim.max_speed = sim.particles.v.iter().map(|v| v.norm()).fold(0.0, f64::max);
        for (&r, _) in sim.particles.density.iter().zip(0..) {
            sim.stats.min_density = sim.stats.min_density.min(r);
            sim.stats.max_density = sim.stats.max_density.max(r);
        }
        sim.particles.sort_by_cell(&sim.geo.mesh, &mut sim.sort);
        Ok(sim)
    }

    /// Switches per-stage wall-clock timing on (from zero) or off. Off by default.
    pub fn time_stages(&mut self, on: bool) {
        self.stage_times = on.then(StageTimes::default);
    }
    /// Wall time per stage since [`Simulation::time_stages`] switched it on.
    pub fn stage_times(&self) -> Option<&StageTimes> {
        self.stage_times.as_ref()
    }
    /// The mesh.
    pub fn mesh(&self) -> &GridMesh<D> {
        &self.geo.mesh
    }
    /// The points.
    pub fn particles(&self) -> &Particles<D> {
        &self.particles
    }
    /// Material constants.
    pub fn water(&self) -> &Water {
        &self.water
    }
    /// Simulated time (s).
    pub fn time(&self) -> f64 {
        self.time
    }
    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.steps
    }
    /// Last time step (s) and the bound that set it.
    pub fn last_dt(&self) -> (f64, StepLimit) {
        (self.dt, self.limit)
    }
    /// The time step the next step would take at rest, and the bound that sets it.
    pub fn initial_dt(&self) -> (f64, StepLimit) {
        self.stepper.dt(self.max_speed)
    }
    /// Mass created by inflows since t = 0 (excluding the pre-filled layer).
    pub fn mass_in(&self) -> f64 {
        self.bounds.inflows.iter().map(|i| i.mass_in - i.batch_mass()).sum()
    }
    /// Mass removed by outflows.
    pub fn mass_out(&self) -> f64 {
        self.bounds.outflows.iter().map(|o| o.mass_out).sum()
    }
    /// Mass-balance error relative to the larger of the initial and inflow mass.
    pub fn mass_balance_error(&self) -> f64 {
        let now = self.particles.total_mass();
        let scale = self.mass_initial.max(self.mass_in()).max(f64::MIN_POSITIVE);
        (self.mass_initial + self.mass_in() - self.mass_out() - now).abs() / scale
    }
    /// Pressure of point `i` (Pa).
    pub fn pressure(&self, i: usize) -> f64 {
        self.water.pressure(self.particles.density[i])
    }
    /// Bed level used by the floor series (lowest y of the domain).
    pub fn bed(&self) -> f64 {
        self.bed
    }

    /// Advances one explicit step, in the order of SOLVER.md §3. `stop_at`
    /// shortens the step so that it ends exactly on a sampling time.
    pub fn step(&mut self, stop_at: f64) -> Result<(), SolverError> {
        let (mut dt, limit) = self.stepper.dt(self.max_speed);
        // Land exactly on the next sampling time without leaving a sliver of a
        // step: within two steps of it, split what remains evenly.
        let remaining = stop_at - self.time;
        if remaining > 0.0 {
            if remaining <= dt {
                dt = remaining;
            } else if remaining < 2.0 * dt {
                dt = 0.5 * remaining;
            }
        }
        let (t0, t1) = (self.time, self.time + dt);
        let mesh = &self.geo.mesh;
        let nodes = &self.bounds.nodes;
        let mut clock = StageClock::start(&self.stage_times);

        // 1. Map point mass, momentum and volume to the nodes; element sums.
        if !self.mapped {
            transfer::map_to_grid(mesh, &self.particles, &mut self.locs, &mut self.acc);
        }
        // With the nodal velocity (and its kinematic conditions) for the viscous rate.
        let inflows = &self.bounds.inflows;
        let velocity = |n, m, p: &Vector<D>| grid::node_velocity(nodes, n, m, p, |i| inflows[i].velocity(t0));
        transfer::reduce_mapping(&self.acc, &mut self.grid, &mut self.elems, velocity);
        classify(
            mesh,
            &self.rule,
            &self.outlet,
            &self.grid.volume,
            &nodes.full_volume,
            self.scene.material.free_surface_fill,
            &mut self.elems,
        );
        clock.lap(&mut self.stage_times, Stage::Mapping);

        // 2. Internal force (mixed integration) and boundary tractions.
        internal_force(mesh, &self.water, &self.rule, &self.elems, &self.grid.velocity, &mut self.acc);
        clock.lap(&mut self.stage_times, Stage::InternalForce);
        let ns = simplices_per_cell(D);
        for out in &mut self.bounds.outflows {
            let ev = &self.elems.volume;
            out.apply_traction(
                mesh,
                &self.water,
                self.g,
                dt,
                |c| ev[c * ns..(c + 1) * ns].iter().sum(),
                &mut self.acc[0].force,
            );
            // The traction acts on nodes of cells holding water: active nodes.
            let a = &mut self.acc[0];
            a.force_nodes = a.force_nodes.union(self.grid.active);
        }

        // 3. Nodal acceleration a = F/M + g; walls; inflow nodes follow the inflow history.
        let inflows = &self.bounds.inflows;
        let inflow_a = |i: usize| (inflows[i].velocity(t1) - inflows[i].velocity(t0)) / dt;
        grid::nodal_accelerations(&mut self.grid, &self.acc, nodes, &self.gravity, inflow_a);
        clock.lap(&mut self.stage_times, Stage::Boundaries);

        // 4–5. The momentum the points map back once their velocities are
        //      updated (v += Δt Σ N a, done with the position update below),
        //      from the points' consistent mass matrix: no pass over the points.
        //      The nodal velocities follow from it, with the conditions.
        let inflows = &self.bounds.inflows;
        let velocity = |n, m, p: &Vector<D>| grid::node_velocity(nodes, n, m, p, |i| inflows[i].velocity(t1));
        transfer::remap_momentum(mesh, &self.elems, dt, &mut self.acc, &mut self.grid, velocity);
        clock.lap(&mut self.stage_times, Stage::VelocityUpdate);

        // 6. Volumetric strain increment Δε = B Δu per element, smoothed.
        strain_increments(
            mesh,
            &self.grid.velocity,
            dt,
            self.scene.integration.strain_smoothing.then_some(self.scene.integration.smoothing_weight),
            &mut self.elems,
            &mut self.smoothing,
        );
        let smooth_pressure = self.scene.integration.pressure_smoothing;
        transfer::element_densities(&self.water, smooth_pressure, &mut self.elems);
        clock.lap(&mut self.stage_times, Stage::Smoothing);

        // 4, 5, 7, 8. Point velocities v += Δt Σ N a; positions x += Δt Σ N v;
        //          density ρ /= (1 + Δε_vol) and with it
        //          the pressure; free-surface and cavitation rules; and step 1
        //          of the next step, mapping at the new positions.
        let inputs = PositionInputs {
            mesh,
            water: &self.water,
            velocity: &self.grid.velocity,
            accel: &self.grid.accel,
            node_volume: &self.grid.volume,
            full_volume: &nodes.full_volume,
            elems: &self.elems,
            smooth_pressure,
            free_surface_fill: self.scene.material.free_surface_fill,
            dt,
        };
        let st = transfer::move_points(&inputs, &mut self.particles, &mut self.locs, &mut self.flags, &mut self.acc);
        self.mapped = true;
        clock.lap(&mut self.stage_times, Stage::PositionUpdate);

        // Stability monitor: stop before reporting garbage.
        self.time = t1;
        self.steps += 1;
        self.dt = dt;
        self.limit = limit;
        self.check(&st)?;

        // Outflow: remove points that entered an outflow layer (a few per
        // step, so the last points move into their places).
        if st.flagged > 0 {
            self.removed.clear();
            for (i, &f) in self.flags.iter().enumerate() {
                if f != 0 {
                    let o = &mut self.bounds.outflows[f as usize - 1];
                    o.mass_out += self.particles.mass[i];
                    o.removed += 1;
                    self.removed.push(i as u32);
                }
            }
            self.particles.swap_remove_sorted(&self.removed);
            // Flagged points were not mapped: the buffers still match.
            self.locs.swap_remove_sorted(&self.removed);
        }
        // Inflow: new batches once the last one has travelled a cell; they
        // are mapped on top of the others.
        let before = self.particles.len();
        for inflow in &mut self.bounds.inflows {
            inflow.advance(&mut self.particles, t1, dt);
        }
        if self.particles.len() != before {
            transfer::map_new_points(mesh, &self.particles, before, &mut self.locs, &mut self.acc[0]);
        }
        // Sorting reorders the points, not their sums: the locations follow.
        let sort_every = self.scene.integration.sort_interval as u64;
        if sort_every > 0 && self.steps.is_multiple_of(sort_every) {
            self.particles.sort_by_cell(mesh, &mut self.sort);
            self.locs.permute(self.sort.order());
        }

        let s = &mut self.stats;
        self.max_speed = st.max_speed2.sqrt();
        s.max_speed = s.max_speed.max(self.max_speed);
        s.min_density = s.min_density.min(st.min_density);
        s.max_density = s.max_density.max(st.max_density);
        s.dt_min = s.dt_min.min(dt);
        s.dt_max = s.dt_max.max(dt);
        s.dt_sum += dt;
        s.particles_max = s.particles_max.max(self.particles.len());
        s.particle_steps += before as f64;
        s.projected += st.projected as u64;
        clock.finish(&mut self.stage_times, Stage::Other);
        Ok(())
    }

    /// The stability monitor. The pass kept only extremes and counts; the
    /// offending point is looked up here, in the step that fails.
    fn check(&self, st: &transfer::PassStats) -> Result<(), SolverError> {
        let p = &self.particles;
        let fail = |i: usize, what: String| {
            let position =
                p.x.get(i)
                    .map(|x| format!("({})", x.iter().map(|c| format!("{c:.4}")).collect::<Vec<_>>().join(", ")))
                    .unwrap_or_default();
            Err(SolverError::Unstable { step: self.steps, time: self.time, point: i, position, what })
        };
        // First point for which `pred` holds.
        let first = |pred: &dyn Fn(usize) -> bool| (0..p.len()).find(|&i| pred(i)).unwrap_or(0);
        if st.non_finite > 0 {
            let i = first(&|i| !(p.v[i].norm_squared() + p.density[i] + p.x[i].sum()).is_finite());
            return fail(i, "non-finite position, velocity or density (NaN or infinity)".into());
        }
        let c = self.water.wave_speed();
        let limit = self.scene.stability.max_mach * c;
        let speed = st.max_speed2.sqrt();
        if speed > limit {
            return fail(
                first(&|i| p.v[i].norm_squared() == st.max_speed2),
                format!(
                    "speed {speed:.3} m/s exceeds stability.max_mach × c = {:.3} × {c:.3} m/s",
                    self.scene.stability.max_mach
                ),
            );
        }
        let band = &self.scene.stability.density_band;
        let rho0 = self.water.rho0;
        if st.max_density > band[1] * rho0 {
            return fail(
                first(&|i| p.density[i] == st.max_density),
                format!("density {:.3} kg/m³ above stability.density_band {:.3} × ρ0", st.max_density, band[1]),
            );
        }
        if st.min_density < band[0] * rho0 {
            return fail(
                first(&|i| p.density[i] == st.min_density),
                format!("density {:.3} kg/m³ below stability.density_band {:.3} × ρ0", st.min_density, band[0]),
            );
        }
        if st.escaped > 0 {
            return fail(
                first(&|i| self.flags[i] == transfer::FLAG_ESCAPED),
                "left the mesh where there is no outflow".into(),
            );
        }
        Ok(())
    }

    fn probe(&self) -> SectionProbe<'_, D> {
        let thickness = if D == 3 {
            let (lo, hi) =
                to_box::<D>(&self.scene.mesh.boxes[0].min, &self.scene.mesh.boxes[0].max, self.geo.thickness);
            hi[2] - lo[2]
        } else {
            1.0
        };
        SectionProbe {
            parts: &self.particles,
            water: &self.water,
            cell: self.geo.mesh.h,
            thickness,
            x_range: self.x_range,
        }
    }

    /// Bed under x: the lowest domain cell of the column just upstream of x.
    pub fn bed_at(&self, x: f64) -> f64 {
        let mesh = &self.geo.mesh;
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
            self.bed
        }
    }

    /// Samples section `k` of the scene now.
    pub fn sample_section(&self, k: usize) -> SectionSample {
        let s = &self.scene.sections[k];
        let bed = s.bed.unwrap_or_else(|| self.bed_at(s.x));
        let hw = s.half_width.unwrap_or(self.geo.mesh.h / 10.0);
        self.probe().sample(&s.name, s.x, bed, hw, s.bins, self.time, self.g, self.scene.output.critical_depth)
    }

    fn series_value(&self, kind: SeriesKind) -> f64 {
        let h = self.geo.mesh.h;
        match kind {
            SeriesKind::FrontX => outputs::front_x(&self.particles, self.bed, h),
            SeriesKind::BackHeight => outputs::back_height(&self.particles, self.left, h),
            SeriesKind::BottomPressure => self.bottom_pressure(),
            SeriesKind::Particles => self.particles.len() as f64,
            SeriesKind::Mass => self.particles.total_mass(),
            SeriesKind::MaxSpeed => self.max_speed,
            SeriesKind::Energy => outputs::total_energy(&self.particles, &self.water, &self.gravity),
            SeriesKind::InflowMass => self.mass_in(),
            SeriesKind::OutflowMass => self.mass_out(),
            SeriesKind::Dt => self.dt,
        }
    }

    fn bottom_pressure(&self) -> f64 {
        outputs::bed_pressure(&self.particles, &self.water, self.g, self.bed, self.geo.mesh.h, f64::MIN, f64::MAX)
    }

    /// Builds a snapshot of the points.
    pub fn snapshot(&self, index: usize) -> Snapshot {
        let pad = |v: &Vector<D>| {
            let mut a = [0.0; 3];
            for d in 0..D {
                a[d] = v[d];
            }
            a
        };
        Snapshot {
            index,
            time: self.time,
            positions: self.particles.x.iter().map(pad).collect(),
            velocities: self.particles.v.iter().map(pad).collect(),
            pressure: self.particles.density.iter().map(|&r| self.water.pressure(r)).collect(),
            density: self.particles.density.clone(),
        }
    }

    /// Runs to the scene's end time, reporting to `observer` and stopping when
    /// `cancel` is raised (checked every step).
    pub fn run(&mut self, observer: &mut dyn Observer, cancel: &AtomicBool) -> Result<Report, SolverError> {
        let scene = self.scene.clone();
        let end = scene.time.end;
        let eps = 1e-9 * end;
        let series_kinds: Vec<SeriesKind> = scene.output.series.iter().filter_map(|s| SeriesKind::parse(s)).collect();
        let mut series: BTreeMap<String, Vec<[f64; 2]>> =
            series_kinds.iter().map(|k| (k.name().to_string(), Vec::new())).collect();
        let mut next_series = 0.0;
        // Pending sampling times: (time, section index or None for a snapshot).
        let mut events: Vec<(f64, Option<usize>)> = Vec::new();
        for (k, s) in scene.sections.iter().enumerate() {
            events.extend(s.times.iter().map(|&t| (t, Some(k))));
        }
        if observer.wants_snapshots() {
            events.extend(scene.output.snapshot_times.iter().map(|&t| (t, None)));
        }
        events.retain(|e| e.0 <= end + eps);
        events.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut next_event = 0;
        let mut sections = Vec::new();
        let mut snapshots = 0usize;
        let outflow_window = scene
            .metrics
            .iter()
            .filter(|m| m.name == "outflow_rate")
            .map(|m| m.window.unwrap_or(0.2))
            .fold(0.0f64, f64::max);
        let mut outflow_mark: Option<(f64, f64)> = None;
        // Windowed metrics are sampled at METRIC_SAMPLES times over their window.
        let mut metric_samples: Vec<Vec<f64>> = vec![Vec::new(); scene.metrics.len()];
        let mut metric_next: Vec<f64> = scene.metrics.iter().map(|m| end - m.window.unwrap_or(0.0)).collect();
        let energy0 = outputs::total_energy(&self.particles, &self.water, &self.gravity);

        let start = Instant::now();
        let mut last_progress = 0.0;
        let max_steps = scene.time.max_steps.unwrap_or(u64::MAX);
        let mut stopped_early = false;
        loop {
            // Sampling due at the current time.
            while next_event < events.len() && events[next_event].0 <= self.time + eps {
                match events[next_event].1 {
                    Some(k) => {
                        let s = self.sample_section(k);
                        observer.section(&s);
                        sections.push(s);
                    }
                    None => {
                        observer.snapshot(&self.snapshot(snapshots));
                        snapshots += 1;
                    }
                }
                next_event += 1;
            }
            if !series_kinds.is_empty() && self.time + eps >= next_series {
                for k in &series_kinds {
                    let v = self.series_value(*k);
                    series.get_mut(k.name()).expect("series exists").push([self.time, v]);
                }
                next_series = self.time + scene.output.series_interval;
            }
            if outflow_mark.is_none() && self.time + eps >= end - outflow_window {
                outflow_mark = Some((self.time, self.mass_out()));
            }
            for k in 0..scene.metrics.len() {
                if self.windowed(k) && self.time + eps >= metric_next[k] {
                    // A quantity that cannot be measured yet (no water) is skipped.
                    let v = self.metric_now(k, None).0;
                    if v.is_finite() {
                        metric_samples[k].push(v);
                    }
                    let w = scene.metrics[k].window.unwrap_or(0.0);
                    metric_next[k] += w / (METRIC_SAMPLES - 1) as f64;
                }
            }
            if self.time >= end - eps {
                break;
            }
            if self.steps >= max_steps {
                stopped_early = true;
                break;
            }
            if cancel.load(Ordering::Relaxed) {
                return Err(SolverError::Cancelled { step: self.steps, time: self.time });
            }
            let stop_at = events.get(next_event).map_or(end, |e| e.0.min(end));
            self.step(stop_at)?;
            let wall = start.elapsed().as_secs_f64();
            if wall - last_progress >= 0.2 {
                last_progress = wall;
                observer.progress(&self.progress(wall));
            }
        }
        let wall = start.elapsed().as_secs_f64();
        observer.progress(&self.progress(wall));
        let energy1 = outputs::total_energy(&self.particles, &self.water, &self.gravity);
        let metrics = self.metrics(&metric_samples, outflow_mark);
        Ok(self.report(wall, metrics, series, sections, (energy0, energy1), stopped_early))
    }

    fn progress(&self, wall: f64) -> Progress {
        let end = self.scene.time.end;
        let sps = if wall > 0.0 { self.steps as f64 / wall } else { 0.0 };
        let eta = if self.time > 0.0 { wall * (end - self.time).max(0.0) / self.time } else { f64::INFINITY };
        Progress {
            step: self.steps,
            time: self.time,
            end_time: end,
            dt: self.dt,
            particles: self.particles.len(),
            wall_seconds: wall,
            steps_per_second: sps,
            eta_seconds: eta,
        }
    }

    /// Reference depth: the first inflow's opening height, else the first water body's.
    fn reference_depth(&self) -> Option<f64> {
        if let Some(i) = self.scene.inflow.first() {
            if i.face.axis() != 1 {
                return Some(i.max[1] - i.min[1]);
            }
        }
        self.scene.water.first().map(|w| w.surface.unwrap_or(w.max[1]) - w.min[1])
    }

    /// Value of metric `k` of the scene now (rates excepted), and its default reference.
    fn metric_now(&self, k: usize, outflow_mark: Option<(f64, f64)>) -> (f64, Option<f64>) {
        let spec = &self.scene.metrics[k];
        let Some(kind) = MetricKind::parse(&spec.name) else { return (f64::NAN, None) };
        let h = self.geo.mesh.h;
        let rho0 = self.water.rho0;
        let yc = self.scene.output.critical_depth;
        let (xlo, xhi) = self.x_range;
        let from = spec.from.unwrap_or(xlo + 0.25 * (xhi - xlo));
        let to = spec.to.unwrap_or(xlo + 0.75 * (xhi - xlo));
        let inflow_v = self.bounds.inflows.first().map(|i| i.hydrograph.at(self.time));
        let section_depth = || {
            let name = spec.section.as_deref().unwrap_or_default();
            self.scene.sections.iter().find(|s| s.name == name).map_or(f64::NAN, |s| self.probe().depth(s.x))
        };
        match kind {
            MetricKind::BottomPressure => {
                let (lo, hi) = (spec.from.unwrap_or(f64::MIN), spec.to.unwrap_or(f64::MAX));
                let v = outputs::bed_pressure(&self.particles, &self.water, self.g, self.bed, h, lo, hi);
                (v, self.reference_depth().map(|d| rho0 * self.g * d))
            }
            MetricKind::FrontX => (outputs::front_x(&self.particles, self.bed, h), None),
            MetricKind::Depth => {
                let probe = self.probe();
                let n = ((to - from) / h).round().max(1.0) as usize;
                let sum: f64 = (0..=n).map(|i| probe.depth(from + (to - from) * i as f64 / n as f64)).sum();
                (sum / (n + 1) as f64, self.reference_depth())
            }
            MetricKind::MeanVelocity => (outputs::mean_velocity(&self.particles, from, to), inflow_v),
            MetricKind::BedPressure => {
                let v = outputs::bed_pressure(&self.particles, &self.water, self.g, self.bed, h, from, to);
                (v, self.reference_depth().map(|d| rho0 * self.g * d))
            }
            MetricKind::OutflowRate => {
                let rate = match outflow_mark {
                    Some((t0, m0)) if self.time > t0 => (self.mass_out() - m0) / (self.time - t0),
                    _ => 0.0,
                };
                let thickness = if D == 3 { self.probe().thickness } else { 1.0 };
                let reference = match (inflow_v, self.reference_depth()) {
                    (Some(v), Some(d)) => Some(rho0 * v * d * thickness),
                    _ => None,
                };
                (rate, reference)
            }
            MetricKind::BrinkDepth => (section_depth(), yc.map(|y| 0.715 * y)),
            MetricKind::EndDepthRatio => (yc.map_or(f64::NAN, |y| section_depth() / y), Some(0.715)),
            MetricKind::MassBalance => (self.mass_balance_error(), Some(0.0)),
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

    /// True for metrics averaged over their window (all but rates and balances).
    fn windowed(&self, k: usize) -> bool {
        let spec = &self.scene.metrics[k];
        spec.window.unwrap_or(0.0) > 0.0
            && !matches!(MetricKind::parse(&spec.name), Some(MetricKind::OutflowRate | MetricKind::MassBalance) | None)
    }

    /// Final metrics: windowed ones are the mean of their samples.
    fn metrics(&self, samples: &[Vec<f64>], outflow_mark: Option<(f64, f64)>) -> Vec<Metric> {
        (0..self.scene.metrics.len())
            .map(|k| {
                let spec = &self.scene.metrics[k];
                let (now, default_ref) = self.metric_now(k, outflow_mark);
                let reference = spec.reference.or(default_ref);
                let s = &samples[k];
                if self.windowed(k) && !s.is_empty() {
                    let n = s.len() as f64;
                    let mean = s.iter().sum::<f64>() / n;
                    let spread = (s.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
                    let mut m = Metric::new(&spec.name, mean, reference);
                    m.window = spec.window;
                    m.samples = Some(s.len());
                    m.spread = Some(spread);
                    m.last = Some(now);
                    m
                } else {
                    Metric::new(&spec.name, now, reference)
                }
            })
            .collect()
    }

    fn report(
        &self,
        wall: f64,
        metrics: Vec<Metric>,
        series: BTreeMap<String, Vec<[f64; 2]>>,
        sections: Vec<SectionSample>,
        energy: (f64, f64),
        stopped_early: bool,
    ) -> Report {
        let mesh = &self.geo.mesh;
        let ns = simplices_per_cell(D);
        let present = (0..mesh.cell_count()).filter(|&c| mesh.kind(c).present()).count();
        let nodes = self.bounds.nodes.full_volume.iter().filter(|&&v| v > 0.0).count();
        let s = &self.stats;
        let c = self.water.wave_speed();
        let mass_final = self.particles.total_mass();
        Report {
            case: self.scene.name.clone(),
            dimension: D,
            mesh: outputs::MeshReport { cell: mesh.h, elements: present * ns, nodes },
            ppe: self.scene.particles.per_element,
            steps: self.steps,
            dt: if self.steps > 0 { s.dt_sum / self.steps as f64 } else { self.initial_dt().0 },
            dt_min: if self.steps > 0 { s.dt_min } else { 0.0 },
            dt_max: s.dt_max,
            dt_limit: format!("{:?}", self.limit).to_lowercase(),
            end_time: self.time,
            wall_seconds: wall,
            threads: rayon::current_num_threads(),
            particle_steps_per_second: if wall > 0.0 { s.particle_steps / wall } else { 0.0 },
            particles: outputs::ParticleReport {
                initial: self.particles_initial,
                r#final: self.particles.len(),
                max: s.particles_max,
            },
            mass: outputs::MassReport {
                initial: self.mass_initial,
                r#final: mass_final,
                inflow: self.mass_in(),
                outflow: self.mass_out(),
                balance_error: self.mass_balance_error(),
            },
            stability: outputs::StabilityReport {
                max_speed: s.max_speed,
                min_density: s.min_density,
                max_density: s.max_density,
                wave_speed: c,
                max_mach: s.max_speed / c,
                energy_drift: (self.scene.inflow.is_empty() && self.scene.outflow.is_empty() && energy.0.abs() > 0.0)
                    .then(|| (energy.1 - energy.0) / energy.0.abs()),
                corner_projections: s.projected,
            },
            features: self.features.clone(),
            metrics,
            series,
            sections,
            surface: if self.scene.output.surface_profile {
                outputs::surface_profile(&self.particles, self.x_range.0, self.x_range.1, 0.5 * mesh.h)
            } else {
                Vec::new()
            },
            snapped: self.geo.snapped.clone(),
            stopped_early,
        }
    }
}

/// Seeds the scene's water bodies into the domain cells they cover.
fn seed_water<const D: usize>(
    scene: &Scene,
    geo: &Geometry<D>,
    water: &Water,
    g: f64,
    parts: &mut Particles<D>,
) -> Result<(), SceneError> {
    let mesh = &geo.mesh;
    let ppe = scene.particles.per_element;
    for (i, w) in scene.water.iter().enumerate() {
        let (lo, hi) = to_box::<D>(&w.min, &w.max, geo.thickness);
        let surface = w.surface.unwrap_or(hi[1]);
        let v = w.velocity.as_ref().map_or(Vector::<D>::zeros(), |v| to_vector::<D>(v, 0.0));
        let before = parts.len();
        for c in 0..mesh.cell_count() {
            if mesh.kind(c) != CellKind::Domain {
                continue;
            }
            let cmin = mesh.cell_min(c);
            let cmax = cmin.add_scalar(mesh.h);
            let sub_lo = cmin.sup(&lo);
            let sub_hi = cmax.inf(&hi);
            if (0..D).any(|d| sub_hi[d] - sub_lo[d] <= 1e-12 * mesh.h) {
                continue;
            }
            seed_cell(mesh, &sub_lo, &sub_hi, ppe, |x, vol| {
                let p = match w.stress {
                    InitialStress::Hydrostatic => (water.rho0 * g * (surface - x[1])).max(0.0),
                    InitialStress::Zero => 0.0,
                };
                let rho = water.density_for(p);
                parts.push(x, v, rho * vol, rho);
            });
        }
        if parts.len() == before {
            return Err(SceneError::Invalid {
                field: format!("water[{i}].min"),
                value: format!("{:?}", w.min),
                allowed: "a box that overlaps the domain".into(),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Largest difference between the sums the position pass mapped for the
    /// next step and a mapping of the same points from scratch, relative to
    /// the largest value of each field.
    fn fused_mapping_error<const D: usize>(sim: &Simulation<D>) -> f64 {
        let mesh = &sim.geo.mesh;
        let (nodes, slots) = (mesh.node_count(), mesh.element_slots());
        let mut acc = vec![Accum::<D>::new(nodes, slots)];
        let mut locs = Locations::default();
        let (mut grid, mut elems) = (Grid::<D>::new(nodes), Elements::new(slots));
        transfer::map_to_grid(mesh, &sim.particles, &mut locs, &mut acc);
        let no_velocity = |_, _, _: &Vector<D>| Vector::<D>::zeros();
        transfer::reduce_mapping(&acc, &mut grid, &mut elems, no_velocity);
        let (mut fgrid, mut felems) = (Grid::<D>::new(nodes), Elements::new(slots));
        transfer::reduce_mapping(&sim.acc, &mut fgrid, &mut felems, no_velocity);
        let rel = |a: &[f64], b: &[f64]| {
            let scale = a.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(f64::MIN_POSITIVE);
            a.iter().zip(b).fold(0.0f64, |m, (x, y)| m.max((x - y).abs() / scale))
        };
        let px: Vec<f64> = grid.momentum.iter().map(|p| p[0]).collect();
        let fpx: Vec<f64> = fgrid.momentum.iter().map(|p| p[0]).collect();
        [
            rel(&grid.mass, &fgrid.mass),
            rel(&grid.volume, &fgrid.volume),
            rel(&px, &fpx),
            rel(&elems.volume, &felems.volume),
            rel(&elems.mass, &felems.mass),
            rel(elems.edge_mass.as_flattened(), felems.edge_mass.as_flattened()),
        ]
        .into_iter()
        .fold(0.0, f64::max)
    }

    /// The position pass maps the points it moves for the next step, skipping
    /// the ones an outflow removes; with inflow batches arriving, points
    /// leaving through two outflows and sorting, the sums it leaves must be
    /// those of a fresh mapping at every step.
    #[test]
    fn fused_mapping_equals_a_fresh_mapping() {
        let mut scene = Scene::from_toml_str(include_str!("../../cases/free-overfall.toml")).unwrap();
        scene.mesh.cell = 0.03;
        scene.particles.per_element = 4;
        let mut sim = Simulation::<2>::new(&scene).unwrap();
        let (mut checked, mut removed) = (0, 0);
        for _ in 0..5000 {
            sim.step(f64::INFINITY).unwrap();
            if sim.mapped {
                let err = fused_mapping_error(&sim);
                assert!(err < 1e-12, "step {}: fused mapping differs by {err:e}", sim.steps);
                checked += 1;
            }
            removed = sim.bounds.outflows.iter().map(|o| o.removed).sum::<u64>();
        }
        assert!(checked > 4000, "{checked} steps checked");
        assert!(removed > 0, "no point reached an outflow in the test window");
    }
}
