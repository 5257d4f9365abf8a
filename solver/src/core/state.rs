//! The state of a simulation that a checkpoint keeps: everything a step
//! reads that an earlier step wrote, so that a simulation restored from it
//! steps on exactly as the one it was taken from (at the same thread count,
//! bit for bit).
//!
//! Kept: the points and where each was last located, time, step count, the
//! last step and its bound, the largest speed (the next step's size), the
//! mapping sums the last point pass left in each thread's buffers (the next
//! step starts from them, and summing them afresh in another order would
//! change the last bits), the axes the walls held, the solid contacts, and
//! what the inflows and outflows changed ([`InflowState`], [`OutflowState`]).
//!
//! Not kept: what is rebuilt from the scene (mesh, geometry, element lists,
//! boundary conditions, the stepper) and what every step recomputes before
//! reading it (nodal and element fields, forces, scratch). The buffers are
//! stored over their written spans only.

use serde::{Deserialize, Serialize};

use crate::core::boundary::inflow::InflowState;
use crate::core::boundary::outflow::OutflowState;
use crate::core::fields::{Span, MAX_EDGES};
use crate::core::mesh::{Vector, MAX_NODES};
use crate::core::point_pass::PassStats;
use crate::core::simulation::{Simulation, StepSummary};
use crate::core::timestep::StepLimit;
use crate::error::CheckpointError;

/// A simulation's state, as [`Simulation::save_state`] takes it and
/// [`Simulation::restore_state`] puts it back; serialisable, opaque.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimState {
    dimension: u32,
    time: f64,
    steps: u64,
    dt: f64,
    limit: StepLimit,
    max_speed: f64,
    initial: (f64, u64),
    mapped: bool,
    last: Option<(f64, u64, PassStats)>,
    /// Positions and velocities, `D` numbers a point.
    x: Vec<f64>,
    v: Vec<f64>,
    mass: Vec<f64>,
    density: Vec<f64>,
    loc_elem: Vec<u32>,
    /// `MAX_NODES` shape function values a point.
    loc_weights: Vec<f64>,
    held: Vec<u8>,
    solid_touching: Vec<bool>,
    acc: Vec<AccState>,
    inflows: Vec<InflowState>,
    outflows: Vec<OutflowState>,
}

/// One thread's mapping sums over their spans.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct AccState {
    nodes: (u64, u64),
    /// Mass, volume, momentum (`2 + D` numbers) per node of the span.
    node: Vec<f64>,
    elems: (u64, u64),
    /// Volume, mass, edge masses (`2 + MAX_EDGES`) per element slot of the span.
    elem: Vec<f64>,
}

impl SimState {
    /// Simulated time of the state (s).
    pub fn time(&self) -> f64 {
        self.time
    }
    /// Steps taken to reach it.
    pub fn steps(&self) -> u64 {
        self.steps
    }
    /// Number of points.
    pub fn points(&self) -> usize {
        self.mass.len()
    }
}

fn flatten<const D: usize>(v: &[Vector<D>]) -> Vec<f64> {
    let mut out = Vec::with_capacity(v.len() * D);
    for x in v {
        out.extend(x.iter());
    }
    out
}

fn unflatten<const D: usize>(v: &[f64]) -> Vec<Vector<D>> {
    v.chunks_exact(D).map(Vector::<D>::from_column_slice).collect()
}

fn span_of(s: Span) -> (u64, u64) {
    let r = s.range();
    (r.start as u64, r.end as u64)
}

fn bad(what: impl Into<String>) -> CheckpointError {
    CheckpointError::Inconsistent(what.into())
}

impl<const D: usize> Simulation<D> {
    /// The state a checkpoint keeps (see the module doc): a copy, the
    /// simulation goes on unchanged.
    pub fn save_state(&self) -> SimState {
        let p = &self.particles;
        let acc = self
            .acc
            .iter()
            .map(|a| {
                let mut node = Vec::with_capacity(a.nodes.range().len() * (2 + D));
                for s in &a.node[a.nodes.range()] {
                    node.extend([s.mass, s.volume]);
                    node.extend(s.momentum.iter());
                }
                let mut elem = Vec::with_capacity(a.elems.range().len() * (2 + MAX_EDGES));
                for s in &a.elem[a.elems.range()] {
                    elem.extend([s.volume, s.mass]);
                    elem.extend(s.edge);
                }
                AccState { nodes: span_of(a.nodes), node, elems: span_of(a.elems), elem }
            })
            .collect();
        SimState {
            dimension: D as u32,
            time: self.time,
            steps: self.steps,
            dt: self.dt,
            limit: self.limit,
            max_speed: self.max_speed,
            initial: (self.initial.0, self.initial.1 as u64),
            mapped: self.mapped,
            last: self.last.map(|s| (s.dt, s.points as u64, s.pass)),
            x: flatten(&p.x),
            v: flatten(&p.v),
            mass: p.mass.clone(),
            density: p.density.clone(),
            loc_elem: self.locs.elem.clone(),
            loc_weights: self.locs.weights.iter().flatten().copied().collect(),
            held: self.held.clone(),
            solid_touching: self.solid_touching.clone(),
            acc,
            inflows: self.bounds.inflows.iter().map(|i| i.state()).collect(),
            outflows: self.bounds.outflows.iter().map(|o| o.state()).collect(),
        }
    }

    /// Puts back a state from [`Simulation::save_state`] of a simulation
    /// built from the same setup. Everything is checked against this
    /// simulation's mesh before anything changes: a state that does not fit
    /// (another mesh, another number of openings, a point off the mesh, a
    /// non-finite number) is refused and leaves the simulation as it was.
    ///
    /// Saved at another thread count, the per-thread mapping sums are added
    /// into the first buffer: the run goes on correctly, but no longer bit
    /// for bit as the one it came from.
    pub fn restore_state(&mut self, s: &SimState) -> Result<(), CheckpointError> {
        let mesh = &self.geo.mesh;
        let (nodes, slots, n) = (mesh.node_count(), mesh.element_slots(), s.mass.len());
        if s.dimension as usize != D {
            return Err(bad(format!("a {}D state for a {D}D simulation", s.dimension)));
        }
        if s.x.len() != n * D || s.v.len() != n * D || s.density.len() != n {
            return Err(bad("point arrays of different lengths"));
        }
        if s.loc_elem.len() != n || s.loc_weights.len() != n * MAX_NODES {
            return Err(bad("point locations do not match the points"));
        }
        if s.loc_elem.iter().any(|&e| e as usize >= slots) {
            return Err(bad("a point located in an element the mesh does not have"));
        }
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if !(finite(&s.x) && finite(&s.v) && finite(&s.mass) && finite(&s.density) && finite(&s.loc_weights)) {
            return Err(bad("a point holds a non-finite number"));
        }
        let x: Vec<Vector<D>> = unflatten(&s.x);
        if x.iter().any(|x| mesh.locate(x).is_none()) {
            return Err(bad("a point outside the mesh"));
        }
        if s.held.len() != nodes || s.solid_touching.len() != self.solid_touching.len() {
            return Err(bad("node arrays of another mesh"));
        }
        if s.inflows.len() != self.bounds.inflows.len() || s.outflows.len() != self.bounds.outflows.len() {
            return Err(bad("another number of inflows or outflows"));
        }
        for a in &s.acc {
            let ok = |(lo, hi): (u64, u64), len: usize, per: usize, size: usize| {
                lo <= hi && hi as usize <= size && (hi - lo) as usize * per == len
            };
            if !ok(a.nodes, a.node.len(), 2 + D, nodes) || !ok(a.elems, a.elem.len(), 2 + MAX_EDGES, slots) {
                return Err(bad("mapping sums outside the mesh"));
            }
        }
        if s.acc.is_empty() {
            return Err(bad("no mapping sums"));
        }
        let mut inflows = self.bounds.inflows.clone();
        for (i, st) in inflows.iter_mut().zip(&s.inflows) {
            i.restore(st).map_err(bad)?;
        }

        // Checked: now change.
        self.bounds.inflows = inflows;
        for i in &self.bounds.inflows {
            i.open(&mut self.bounds.nodes);
        }
        for (o, st) in self.bounds.outflows.iter_mut().zip(&s.outflows) {
            o.restore(st);
        }
        crate::core::simulation::mark_outlet_columns(&self.geo, &self.bounds, &mut self.outlet);
        let p = &mut self.particles;
        p.x = x;
        p.v = unflatten(&s.v);
        p.mass = s.mass.clone();
        p.density = s.density.clone();
        self.locs.reset(n, slots);
        self.locs.elem.copy_from_slice(&s.loc_elem);
        for (w, c) in self.locs.weights.iter_mut().zip(s.loc_weights.chunks_exact(MAX_NODES)) {
            w.copy_from_slice(c);
        }
        self.held.copy_from_slice(&s.held);
        self.solid_touching.copy_from_slice(&s.solid_touching);
        let same_threads = s.acc.len() == self.acc.len();
        for a in &mut self.acc {
            a.clear_mapping();
        }
        for (k, saved) in s.acc.iter().enumerate() {
            let a = &mut self.acc[if same_threads { k } else { 0 }];
            let (lo, hi) = (saved.nodes.0 as usize, saved.nodes.1 as usize);
            // The same buffer: the numbers as they were (adding them to zero
            // would turn a -0.0 into 0.0); another thread count: their sum.
            let put = |sum: &mut f64, v: f64| *sum = if same_threads { v } else { *sum + v };
            for (sum, c) in a.node[lo..hi].iter_mut().zip(saved.node.chunks_exact(2 + D)) {
                put(&mut sum.mass, c[0]);
                put(&mut sum.volume, c[1]);
                for d in 0..D {
                    put(&mut sum.momentum[d], c[2 + d]);
                }
            }
            if lo < hi {
                a.nodes.cover(lo, hi - 1);
            }
            let (lo, hi) = (saved.elems.0 as usize, saved.elems.1 as usize);
            for (sum, c) in a.elem[lo..hi].iter_mut().zip(saved.elem.chunks_exact(2 + MAX_EDGES)) {
                put(&mut sum.volume, c[0]);
                put(&mut sum.mass, c[1]);
                for (e, &v) in sum.edge.iter_mut().zip(&c[2..]) {
                    put(e, v);
                }
            }
            if lo < hi {
                a.elems.cover(lo, hi - 1);
            }
        }
        (self.time, self.steps, self.dt, self.limit) = (s.time, s.steps, s.dt, s.limit);
        self.max_speed = s.max_speed;
        self.initial = (s.initial.0, s.initial.1 as usize);
        self.mapped = s.mapped;
        self.last = s.last.map(|(dt, points, pass)| StepSummary { dt, points: points as usize, pass });
        Ok(())
    }
}
