//! The pipeline: a simulation owns the physical state and advances it one
//! explicit step at a time. [`Simulation::step_by`] is the list of stages in
//! the order of docs/METHOD.md ("One step"), each a call into its own module.
//!
//! What a run does around the steps (when to sample, what to record, the
//! report) is not here: see [`crate::run`].

use crate::core::boundary::{Boundaries, OutflowPressure};
use crate::core::fields::{Accum, Elements, Grid};
use crate::core::force::{
    classify, classify_cut, cut_element_correction, internal_force, nearly_empty, Fills, IntegrationRule,
};
use crate::core::force_pressure::{smooth_force_pressures, ForcePressure};
use crate::core::geometry::Geometry;
use crate::core::locations::Locations;
use crate::core::mapping::{map_new_points, map_to_grid, reduce_mapping};
use crate::core::mesh::{simplices_per_cell, GridMesh, Vector};
use crate::core::monitor::{self, Limits};
use crate::core::nodes::{nodal_accelerations, node_velocity};
use crate::core::particles::{Particles, SortScratch};
use crate::core::point_pass::{point_pass, PassStats, PointPassInputs};
use crate::core::remap::remap_momentum;
use crate::core::shifting::{self, element_shifts};
use crate::core::strain::{element_densities, strain_increments, SmoothingScratch};
use crate::core::timestep::{StepLimit, TimeStepper};
use crate::core::timing::{Stage, StageClock, StageTimes};
use crate::core::water::Water;
use crate::error::SolverError;

/// Integration and smoothing options of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Options {
    /// Integrate filled elements at their Gauss point, partly filled ones at the points.
    pub mixed: bool,
    /// An element is filled when its points' volume is at least this share of its own.
    pub fill_threshold: f64,
    /// Strain smoothing over filled elements with this weight of the smoothed value, or none.
    pub strain_smoothing: Option<f64>,
    /// Points of a filled element take the element's mean density.
    pub pressure_smoothing: bool,
    /// Nodal fill ratio below which a point of a partly filled element is on the free surface.
    pub free_surface_fill: f64,
    /// Nodal fill ratio below which every node of an element is nearly empty
    /// and its points are detached (spray); 0 switches detachment off.
    pub detached_fill: f64,
    /// Reorder the points by cell every this many steps (0: never).
    pub sort_interval: usize,
    /// Point shifting coefficient `A` ([`crate::core::shifting`]); 0 switches it off.
    pub shifting: f64,
    /// Weight γ < 1 of the neighbours' pressure in the force of filled
    /// elements ([`crate::core::force_pressure`]), or none.
    pub force_smoothing: Option<f64>,
}

/// Everything a simulation starts from: built from a scene by
/// [`crate::spec::build`], or by hand.
#[derive(Debug, Clone)]
pub struct Setup<const D: usize> {
    /// The mesh with its domain and boundary layers.
    pub geometry: Geometry<D>,
    /// The fluid.
    pub water: Water,
    /// Gravity (m/s²).
    pub gravity: Vector<D>,
    /// Its magnitude, for hydrostatic pressures (m/s²).
    pub g: f64,
    /// Integration and smoothing options.
    pub options: Options,
    /// The time step bounds.
    pub stepper: TimeStepper,
    /// Walls and openings.
    pub boundaries: Boundaries<D>,
    /// The points at t = 0, with room for the points inflows will add (the
    /// inflow layers are filled by [`Simulation::new`]).
    pub particles: Particles<D>,
    /// The stability monitor's bounds.
    pub limits: Limits,
}

/// What the last step did, for whoever records a run.
#[derive(Debug, Clone, Copy)]
pub struct StepSummary {
    /// Time step (s).
    pub dt: f64,
    /// Points of the step: those the point pass moved, less the ones it
    /// sent out through an outflow (before the inflow added any).
    pub points: usize,
    /// Extremes and counts of the point pass.
    pub pass: PassStats,
}

/// A simulation in `D` dimensions.
pub struct Simulation<const D: usize> {
    pub(crate) geo: Geometry<D>,
    pub(crate) water: Water,
    pub(crate) gravity: Vector<D>,
    pub(crate) g: f64,
    pub(crate) options: Options,
    pub(crate) rule: IntegrationRule,
    /// Elements next to an outflow opening that prescribes a pressure (see [`classify`]).
    pub(crate) outlet: Vec<bool>,
    stepper: TimeStepper,
    pub(crate) bounds: Boundaries<D>,
    pub(crate) particles: Particles<D>,
    limits: Limits,
    /// Where each point was last located (kept by the point pass).
    pub(crate) locs: Locations,
    /// True when the scatter buffers hold the mapping of the current points
    /// (the point pass did it); false after points were reordered.
    pub(crate) mapped: bool,
    pub(crate) grid: Grid<D>,
    pub(crate) elems: Elements,
    pub(crate) acc: Vec<Accum<D>>,
    /// Per node, the axes the walls held this step (decided with the
    /// accelerations, kept by the remapped velocity).
    pub(crate) held: Vec<u8>,
    /// Per solid node, whether its solid held it this step.
    pub(crate) solid_touching: Vec<bool>,
    /// Per solid node, whether its corner held it on both faces this step
    /// (decided with the accelerations, kept by the remapped velocity).
    solid_pinned: Vec<bool>,
    smoothing: SmoothingScratch,
    /// The shift of each element's points this step, under point shifting.
    shifts: Vec<Vector<D>>,
    sort: SortScratch<D>,
    flags: Vec<u8>,
    /// Indices of the points an outflow removes this step.
    removed: Vec<u32>,
    /// The smoothed pressures of the force, under force-pressure smoothing.
    force_pressure: ForcePressure,
    pub(crate) time: f64,
    pub(crate) steps: u64,
    pub(crate) dt: f64,
    pub(crate) limit: StepLimit,
    pub(crate) max_speed: f64,
    /// Mass and number of the points at t = 0 (the inflow layers included).
    pub(crate) initial: (f64, usize),
    pub(crate) last: Option<StepSummary>,
    /// Wall time per stage, when switched on ([`Simulation::time_stages`]).
    stage_times: Option<StageTimes>,
}

impl<const D: usize> Simulation<D> {
    /// Fills the inflow layers, sorts the points and sizes the buffers.
    pub fn new(setup: Setup<D>) -> Self {
        let Setup { geometry: geo, water, gravity, g, options, stepper, boundaries: mut bounds, mut particles, limits } =
            setup;
        for inflow in &mut bounds.inflows {
            inflow.meet_water(&particles, &geo.mesh);
            inflow.open(&mut bounds.nodes);
            inflow.start(&mut particles, 0.0);
        }
        let mesh = &geo.mesh;
        let ve = mesh.element_volume();
        let rule =
            IntegrationRule { mixed: options.mixed, filled_volume: options.fill_threshold * ve, element_volume: ve };
        let threads = rayon::current_num_threads().max(1);
        let (nodes, slots) = (mesh.node_count(), mesh.element_slots());
        let solid_nodes = bounds.solids.nodes.len();
        let outlet = vec![false; slots];
        let max_speed = particles.v.iter().map(|v| v.norm()).fold(0.0, f64::max);
        let initial = (particles.total_mass(), particles.len());
        let mut sim = Simulation {
            water,
            gravity,
            g,
            options,
            rule,
            outlet,
            stepper,
            bounds,
            limits,
            locs: Locations::with_capacity(particles.x.capacity()),
            mapped: false,
            particles,
            grid: Grid::new(nodes),
            elems: Elements::new(slots),
            acc: (0..threads).map(|_| Accum::new(nodes, slots)).collect(),
            held: vec![0; nodes],
            solid_touching: vec![false; solid_nodes],
            solid_pinned: vec![false; solid_nodes],
            smoothing: SmoothingScratch::new(nodes),
            shifts: Vec::new(),
            sort: SortScratch::default(),
            flags: Vec::new(),
            removed: Vec::new(),
            force_pressure: ForcePressure::default(),
            time: 0.0,
            steps: 0,
            dt: 0.0,
            limit: StepLimit::Acoustic,
            max_speed,
            initial,
            last: None,
            stage_times: None,
            geo,
        };
        mark_outlet_columns(&sim.geo, &sim.bounds, &mut sim.outlet);
        sim.particles.sort_by_cell(&sim.geo.mesh, &mut sim.sort);
        sim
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
    /// The mesh with its boundary layers.
    pub fn geometry(&self) -> &Geometry<D> {
        &self.geo
    }
    /// The points.
    pub fn particles(&self) -> &Particles<D> {
        &self.particles
    }
    /// Walls and openings, with the openings' running totals.
    pub fn boundaries(&self) -> &Boundaries<D> {
        &self.bounds
    }
    /// Material constants.
    pub fn water(&self) -> &Water {
        &self.water
    }
    /// Gravity (m/s²).
    pub fn gravity(&self) -> &Vector<D> {
        &self.gravity
    }
    /// Magnitude of gravity (m/s²).
    pub fn g(&self) -> f64 {
        self.g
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
    /// Largest point speed after the last step (m/s).
    pub fn max_speed(&self) -> f64 {
        self.max_speed
    }
    /// What the last step did; none before the first.
    pub fn last_step(&self) -> Option<&StepSummary> {
        self.last.as_ref()
    }
    /// The time step the next step may take, and the bound that sets it.
    pub fn stable_dt(&self) -> (f64, StepLimit) {
        self.stepper.dt(self.max_speed)
    }
    /// Mass of the points at t = 0, the inflow layers included (kg; per
    /// metre in 2D).
    pub fn initial_mass(&self) -> f64 {
        self.initial.0
    }
    /// Number of points at t = 0.
    pub fn initial_points(&self) -> usize {
        self.initial.1
    }
    /// Mass-balance error: |initial + inflow − outflow − now| relative to the
    /// larger of the initial and inflow mass.
    pub fn mass_balance_error(&self) -> f64 {
        let now = self.particles.total_mass();
        let (m0, m_in) = (self.initial.0, self.bounds.mass_in());
        let scale = m0.max(m_in).max(f64::MIN_POSITIVE);
        (m0 + m_in - self.bounds.mass_out() - now).abs() / scale
    }
    /// For every point, whether it is detached (spray) where it is now: every
    /// node of its element holds less than `options.detached_fill` of its
    /// full volume share, the rule the step applies ([`nearly_empty`]), with
    /// the point volumes mapped afresh. A pass over the points: for
    /// measurements, not for the step.
    pub fn detached_points(&self) -> Vec<bool> {
        let mesh = &self.geo.mesh;
        let share = self.options.detached_fill;
        let parts = &self.particles;
        let locs: Vec<_> = parts.x.iter().map(|x| mesh.locate(x)).collect();
        let mut volume = vec![0.0; mesh.node_count()];
        for (i, l) in locs.iter().enumerate() {
            if let Some(l) = l {
                for j in 0..=D {
                    volume[l.nodes[j]] += l.weights[j] * parts.volume(i);
                }
            }
        }
        let full = &self.bounds.nodes.full_volume;
        locs.iter().map(|l| l.is_some_and(|l| nearly_empty(&l.nodes[..=D], &volume, full, share))).collect()
    }
    /// Pressure of point `i` (Pa).
    pub fn pressure(&self, i: usize) -> f64 {
        self.water.pressure(self.particles.density[i])
    }

    /// Advances one step of the stable size.
    pub fn step(&mut self) -> Result<(), SolverError> {
        self.step_by(self.stable_dt().0)
    }

    /// Advances one explicit step of `dt`, at most the stable step (a run
    /// shortens steps to land on its sampling times). The stages, in order:
    pub fn step_by(&mut self, dt: f64) -> Result<(), SolverError> {
        let (stable, limit) = self.stable_dt();
        let dt = dt.min(stable);
        let (t0, t1) = (self.time, self.time + dt);
        let mut clock = StageClock::start(&self.stage_times);
        self.mapping(t0);
        clock.lap(&mut self.stage_times, Stage::Mapping);
        self.internal_force();
        clock.lap(&mut self.stage_times, Stage::InternalForce);
        self.nodal_acceleration(t0, t1, dt);
        clock.lap(&mut self.stage_times, Stage::NodalAcceleration);
        self.momentum_remap(t1, dt);
        clock.lap(&mut self.stage_times, Stage::MomentumRemap);
        self.strain(dt);
        clock.lap(&mut self.stage_times, Stage::Strain);
        let pass = self.point_pass(dt);
        clock.lap(&mut self.stage_times, Stage::PointPass);
        (self.time, self.steps, self.dt, self.limit) = (t1, self.steps + 1, dt, limit);
        monitor::check(&self.limits, &self.water, &self.particles, &self.flags, &pass, self.steps, self.time)?;
        self.remove_outflow_points(&pass);
        let points = self.particles.len();
        self.add_inflow_batches(t1, dt);
        self.sort_points();
        self.max_speed = pass.max_speed2.sqrt();
        self.last = Some(StepSummary { dt, points, pass });
        clock.finish(&mut self.stage_times, Stage::Bookkeeping);
        Ok(())
    }

    /// Mapping: the sums of the point mapping (the last point pass mapped the
    /// points; from scratch when it did not), the nodal velocities with their
    /// conditions (for the viscous rate), and which elements are filled.
    #[inline(never)]
    fn mapping(&mut self, t0: f64) {
        let Simulation { geo, bounds, particles, locs, acc, grid, elems, .. } = self;
        let mesh = &geo.mesh;
        if !self.mapped {
            map_to_grid(mesh, particles, locs, acc);
        }
        let (nodes, inflows) = (&bounds.nodes, &bounds.inflows);
        let velocity = |n, m, p: &Vector<D>| node_velocity(nodes, None, n, m, p, |i| inflows[i].velocity(t0));
        reduce_mapping(acc, grid, elems, velocity);
        if !bounds.solids.is_empty() {
            bounds.solids.apply_to_velocities(nodes, &grid.mass, &mut grid.velocity);
        }
        let fills = Fills { surface: self.options.free_surface_fill, detached: self.options.detached_fill };
        classify(mesh, &self.rule, &self.outlet, &grid.volume, &nodes.full_volume, fills, elems);
        if !bounds.solids.cut_elements.is_empty() {
            classify_cut(&self.rule, &bounds.solids.cut_elements, elems);
        }
    }

    /// Internal force with mixed integration, into the force buffers.
    #[inline(never)]
    fn internal_force(&mut self) {
        let (mesh, velocity) = (&self.geo.mesh, &self.grid.velocity);
        let pressure = self.options.force_smoothing.map(|gamma| {
            let (open, fp) = (&self.bounds.solids.open_share, &mut self.force_pressure);
            smooth_force_pressures(mesh, &self.water, &self.gravity, open, &self.elems, gamma, fp);
            fp.pressure.as_slice()
        });
        internal_force(mesh, &self.water, &self.rule, &self.elems, velocity, &mut self.acc, pressure);
        let cut = &self.bounds.solids.cut_elements;
        if !cut.is_empty() {
            cut_element_correction(mesh, &self.water, &self.rule, &self.elems, velocity, cut, &mut self.acc[0]);
        }
    }

    /// Outflow tractions, then `a = F/M + g` with the walls (on the velocity
    /// it leads to); inflow nodes follow the inflow history.
    #[inline(never)]
    fn nodal_acceleration(&mut self, t0: f64, t1: f64, dt: f64) {
        let Simulation { bounds, acc, grid, elems, water, .. } = self;
        let ns = simplices_per_cell(D);
        for out in &mut bounds.outflows {
            let ev = &elems.volume;
            let cell_volume = |c: usize| ev[c * ns..(c + 1) * ns].iter().sum();
            let fields = (grid.mass.as_slice(), grid.momentum.as_slice());
            out.apply_traction(water, self.g, dt, cell_volume, fields, &mut acc[0].force);
            // The traction acts on nodes of cells holding water: active nodes.
            acc[0].force_nodes = acc[0].force_nodes.union(grid.active);
        }
        if bounds.outflows.iter().any(|o| o.pressure.level_moves()) {
            // The levels moved: the next step's classification follows them.
            mark_outlet_columns(&self.geo, bounds, &mut self.outlet);
        }
        if !bounds.friction.is_empty() {
            let (held, touching) = (&self.held, &self.solid_touching);
            bounds.friction.apply(&bounds.nodes, &grid.mass, &grid.momentum, held, touching, &mut acc[0].force, dt);
            // Friction acts on nodes holding water: active nodes.
            acc[0].force_nodes = acc[0].force_nodes.union(grid.active);
        }
        let inflows = &bounds.inflows;
        let inflow_a = |i: usize| (inflows[i].velocity(t1) - inflows[i].velocity(t0)) / dt;
        nodal_accelerations(grid, acc, &bounds.nodes, &self.gravity, dt, &mut self.held, inflow_a);
        let (nodes, held) = (&bounds.nodes, &self.held);
        if !bounds.solids.is_empty() {
            let (touching, pinned) = (&mut self.solid_touching, &mut self.solid_pinned);
            bounds.solids.apply_to_accelerations(
                nodes,
                &grid.mass,
                &grid.momentum,
                held,
                &mut grid.accel,
                dt,
                touching,
                pinned,
            );
        }
    }

    /// The momentum the points map back once their velocities are updated,
    /// from their consistent mass matrix, and the nodal velocities from it.
    #[inline(never)]
    fn momentum_remap(&mut self, t1: f64, dt: f64) {
        let (nodes, inflows, held) = (&self.bounds.nodes, &self.bounds.inflows, &self.held);
        let velocity =
            |n: usize, m, p: &Vector<D>| node_velocity(nodes, Some(held[n]), n, m, p, |i| inflows[i].velocity(t1));
        remap_momentum(&self.geo.mesh, &self.elems, dt, &mut self.acc, &mut self.grid, velocity);
        let solids = &self.bounds.solids;
        if !solids.is_empty() {
            let grid = &mut self.grid;
            let (touching, pinned) = (&self.solid_touching, &self.solid_pinned);
            solids.hold_velocities(nodes, &grid.mass, held, touching, pinned, &mut grid.velocity);
        }
    }

    /// Volumetric strain increments, smoothed, and the element densities.
    #[inline(never)]
    fn strain(&mut self, dt: f64) {
        let o = &self.options;
        strain_increments(
            &self.geo.mesh,
            &self.grid.velocity,
            dt,
            o.strain_smoothing,
            &self.bounds.solids.open_share,
            &mut self.elems,
            &mut self.smoothing,
        );
        element_densities(&self.water, o.pressure_smoothing, &mut self.elems);
    }

    /// The pass over the points: velocities, positions, densities and the
    /// mapping for the next step.
    #[inline(never)]
    fn point_pass(&mut self, dt: f64) -> PassStats {
        let a = self.options.shifting;
        let shifting = if a > 0.0 && shifting::due(self.steps) {
            let (mesh, full) = (&self.geo.mesh, &self.bounds.nodes.full_volume);
            let scale = shifting::scale(a, mesh.h, self.max_speed, self.g, dt);
            element_shifts(mesh, &self.grid.volume, full, &self.elems, scale, &mut self.shifts);
            Some(self.shifts.as_slice())
        } else {
            None
        };
        let inputs = PointPassInputs {
            mesh: &self.geo.mesh,
            water: &self.water,
            velocity: &self.grid.velocity,
            accel: &self.grid.accel,
            node_volume: &self.grid.volume,
            full_volume: &self.bounds.nodes.full_volume,
            elems: &self.elems,
            smooth_pressure: self.options.pressure_smoothing,
            free_surface_fill: self.options.free_surface_fill,
            solids: (!self.bounds.solids.is_empty()).then_some(&self.bounds.solids),
            shifting,
            dt,
        };
        let pass = point_pass(&inputs, &mut self.particles, &mut self.locs, &mut self.flags, &mut self.acc);
        self.mapped = true;
        pass
    }

    /// Removes the points that entered an outflow layer and counts their mass
    /// (a few per step, so the last points move into their places). Flagged
    /// points were not mapped: the buffers still match.
    #[inline(never)]
    fn remove_outflow_points(&mut self, pass: &PassStats) {
        if pass.flagged == 0 {
            return;
        }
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
        self.locs.swap_remove_sorted(&self.removed);
    }

    /// New inflow batches once the last one has travelled a cell, mapped on
    /// top of the others.
    #[inline(never)]
    fn add_inflow_batches(&mut self, t1: f64, dt: f64) {
        let before = self.particles.len();
        let (mesh, ev, ns) = (&self.geo.mesh, &self.elems.volume, simplices_per_cell(D));
        let cell_volume = |c: usize| ev[c * ns..(c + 1) * ns].iter().sum();
        let (inflows, nodes) = (&mut self.bounds.inflows, &mut self.bounds.nodes);
        for inflow in inflows {
            inflow.advance(&mut self.particles, t1, dt, mesh, cell_volume);
            inflow.open(nodes);
        }
        if self.particles.len() != before {
            map_new_points(&self.geo.mesh, &self.particles, before, &mut self.locs, &mut self.acc[0]);
        }
    }

    /// Reorders the points by cell every `sort_interval` steps (memory
    /// locality only); the kept locations follow, the sums stay.
    #[inline(never)]
    fn sort_points(&mut self) {
        let every = self.options.sort_interval as u64;
        if every > 0 && self.steps.is_multiple_of(every) {
            self.particles.sort_by_cell(&self.geo.mesh, &mut self.sort);
            self.locs.permute(self.sort.order());
        }
    }
}

/// Marks the column next to each opening that prescribes a pressure as
/// integrated as filled (its missing water left through the boundary), but
/// only the cells that reach below the opening's present level: above it the
/// opening prescribes no pressure, and water there, a wave crest passing the
/// outlet, has a free surface as anywhere else. Next to a zero-pressure
/// opening, a free outfall, no cell is marked: weighting a partly filled
/// element with the whole element volume pushed nodes holding a sliver of a
/// falling nappe at up to 10⁶ m/s² and stopped the weir and dyke cases, and a
/// wave crest at a hydrostatic outlet (the jump at F1 = 4, cell y1/8) the same.
pub(crate) fn mark_outlet_columns<const D: usize>(geo: &Geometry<D>, bounds: &Boundaries<D>, outlet: &mut [bool]) {
    let ns = simplices_per_cell(D);
    let columns = || geo.outflows.iter().zip(&bounds.outflows).filter(|(_, o)| o.pressure != OutflowPressure::Zero);
    // Cleared first: a corner cell can be in two openings' columns.
    for (layer, _) in columns() {
        for &c in &layer.inner {
            outlet[c * ns..(c + 1) * ns].fill(false);
        }
    }
    for (layer, out) in columns() {
        for &c in &layer.inner {
            if geo.mesh.cell_min(c)[1] < out.level {
                outlet[c * ns..(c + 1) * ns].fill(true);
            }
        }
    }
}
