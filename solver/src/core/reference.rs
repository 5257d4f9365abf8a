//! A plain reference implementation of one whole step, for the tests: per
//! point and per element as docs/METHOD.md states it, with the dense shape
//! gradients, the classical point-by-point MUSL remap, no fused passes, no
//! unchecked access, no per-thread buffers.
//!
//! It calls the same physical rules as the fast step (the equation of state,
//! the cavitation clamp, the free-surface rule, the viscous stress, the wall
//! conditions, the opening machinery), so that a rule the fast path stops
//! calling shows up as a difference; everything the fast step fuses,
//! restructures or reorders is recomputed here the long way.

use nalgebra::SMatrix;

use crate::core::boundary::walls::{destination, Destination};
use crate::core::boundary::{NodeConditions, NO_INFLOW};
use crate::core::force::nearly_empty;
use crate::core::mesh::{simplices_per_cell, CellKind, Location, Vector};
use crate::core::particles::{Particles, SortScratch};
use crate::core::shifting;
use crate::core::water::at_free_surface;
use crate::core::Simulation;

/// What the reference step did, besides the new points.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Events {
    /// Points put back on a wall after cutting a re-entrant corner.
    pub projected: usize,
    /// Points put back on a solid's surface.
    pub kept_out: usize,
    /// Points whose density the cavitation clamp raised.
    pub clamped: usize,
    /// Points whose compression the free-surface rule dropped.
    pub surface: usize,
    /// Points in detached elements (spray), moved with the nodal velocity.
    pub detached: usize,
    /// Points removed by outflows.
    pub removed: usize,
    /// Points created by inflows.
    pub created: usize,
    /// Points point shifting moved.
    pub shifted: usize,
    /// Whether the points were re-sorted.
    pub sorted: bool,
}

/// The points after one step of `dt` from the state of `sim`, computed the
/// plain way, and what happened on the way.
pub(crate) fn step<const D: usize>(sim: &Simulation<D>, dt: f64) -> (Particles<D>, Events) {
    let mesh = &sim.geo.mesh;
    let water = sim.water;
    let nc = &sim.bounds.nodes;
    let (nn, ne) = (mesh.node_count(), mesh.element_slots());
    let (t0, t1) = (sim.time, sim.time + dt);
    let mut p = sim.particles.clone();
    let n = p.len();
    let mut ev = Events::default();
    let locs: Vec<Location> = p.x.iter().map(|x| mesh.locate(x).expect("inside the grid")).collect();

    // Mapping: nodal mass, momentum and volume; element volume and mass.
    let (mut m, mut mv, mut vol) = (vec![0.0; nn], vec![Vector::<D>::zeros(); nn], vec![0.0; nn]);
    let (mut ev_vol, mut ev_mass) = (vec![0.0; ne], vec![0.0; ne]);
    for (i, l) in locs.iter().enumerate() {
        let vp = p.mass[i] / p.density[i];
        for j in 0..=D {
            let (nd, w) = (l.nodes[j], l.weights[j]);
            m[nd] += w * p.mass[i];
            mv[nd] += p.v[i] * (w * p.mass[i]);
            vol[nd] += w * vp;
        }
        ev_vol[l.elem] += vp;
        ev_mass[l.elem] += p.mass[i];
    }
    let inflow_v = |nd: usize, t: f64| sim.bounds.inflows[nc.inflow[nd] as usize].velocity(t);
    let node_velocity = |nd: usize, mom: &Vector<D>, held: Option<u8>, t: f64| {
        let mut u = if m[nd] > 0.0 { mom / m[nd] } else { Vector::<D>::zeros() };
        match held {
            Some(mask) => NodeConditions::hold(mask, &mut u),
            None => nc.apply_walls(nd, &mut u),
        }
        if nc.inflow[nd] != NO_INFLOW {
            u = inflow_v(nd, t);
        }
        u
    };
    let mut u0: Vec<Vector<D>> = (0..nn).map(|nd| node_velocity(nd, &mv[nd], None, t0)).collect();
    let solids = &sim.bounds.solids;
    solids.apply_to_velocities(nc, &m, &mut u0);
    // The open share of each element (below 1 where a solid cuts it).
    let mut open = vec![1.0; ne];
    for &(e, phi) in &solids.cut_elements {
        open[e as usize] = phi;
    }

    // Which elements are filled (Gauss-integrated, smoothed, no free surface).
    let opt = &sim.options;
    let spray = |e: usize| {
        ev_vol[e] > 0.0 && nearly_empty(&mesh.element_nodes(e)[..=D], &vol, &nc.full_volume, opt.detached_fill)
    };
    let filled: Vec<bool> = (0..ne)
        .map(|e| {
            let v = ev_vol[e];
            v > 0.0
                && (v >= sim.rule.filled_volume * open[e]
                    || (sim.outlet[e] && !spray(e))
                    || mesh.element_nodes(e)[..=D]
                        .iter()
                        .all(|&nd| nc.full_volume[nd] <= 0.0 || vol[nd] >= opt.free_surface_fill * nc.full_volume[nd]))
        })
        .collect();

    // Which elements hold detached water (spray): every node nearly empty.
    let detached: Vec<bool> = (0..ne)
        .map(|e| {
            ev_vol[e] > 0.0
                && !filled[e]
                && nearly_empty(&mesh.element_nodes(e)[..=D], &vol, &nc.full_volume, opt.detached_fill)
        })
        .collect();

    // Internal force −Σ Bᵀ σ w with the dense gradients.
    let mut force = vec![Vector::<D>::zeros(); nn];
    for e in (0..ne).filter(|&e| ev_vol[e] > 0.0) {
        let (nodes, grads) = (mesh.element_nodes(e), mesh.element_grads(e));
        let mut l = SMatrix::<f64, D, D>::zeros();
        for j in 0..=D {
            l += u0[nodes[j]] * grads[j].transpose();
        }
        let mut sigma = water.viscous_stress(&l);
        let pressure = water.pressure(ev_mass[e] / ev_vol[e]);
        for d in 0..D {
            sigma[(d, d)] -= pressure;
        }
        // A filled cut element is integrated with its open volume.
        let w = if opt.mixed && filled[e] { open[e] * sim.rule.element_volume } else { ev_vol[e] };
        for j in 0..=D {
            force[nodes[j]] -= sigma * grads[j] * w;
        }
    }
    // Outflow tractions (on copies: they keep a level state).
    let ns = simplices_per_cell(D);
    for out in &mut sim.bounds.outflows.clone() {
        let cell_volume = |c: usize| (0..ns).map(|s| ev_vol[c * ns + s]).sum();
        out.apply_traction(&water, sim.g, dt, cell_volume, (&m, &mv), &mut force);
    }
    // Bed friction, a force like the tractions.
    sim.bounds.friction.apply(nc, &m, &mv, &sim.held, &sim.solid_touching, &mut force, dt);

    // Nodal accelerations with the walls (which decide the axes they hold
    // for the step) and the inflow history.
    let mut held = vec![0u8; nn];
    let mut accel: Vec<Vector<D>> = (0..nn)
        .map(|nd| {
            let mut a = Vector::<D>::zeros();
            if m[nd] > 0.0 {
                a = force[nd] / m[nd] + sim.gravity;
                held[nd] = nc.apply_walls_to_acceleration(nd, &(mv[nd] / m[nd]), &mut a, dt);
            }
            if nc.inflow[nd] != NO_INFLOW {
                a = (inflow_v(nd, t1) - inflow_v(nd, t0)) / dt;
            }
            a
        })
        .collect();
    // The solids' walls.
    let (mut touching, mut pinned) = (vec![false; solids.nodes.len()], vec![false; solids.nodes.len()]);
    solids.apply_to_accelerations(nc, &m, &mv, &held, &mut accel, dt, &mut touching, &mut pinned);

    // Point velocities, then the classical MUSL remap of the updated momentum.
    let mut mv1 = vec![Vector::<D>::zeros(); nn];
    let mut v1 = p.v.clone();
    for (i, l) in locs.iter().enumerate() {
        for j in 0..=D {
            v1[i] += accel[l.nodes[j]] * (dt * l.weights[j]);
        }
        for j in 0..=D {
            mv1[l.nodes[j]] += v1[i] * (p.mass[i] * l.weights[j]);
        }
    }
    let mut u1: Vec<Vector<D>> = (0..nn).map(|nd| node_velocity(nd, &mv1[nd], Some(held[nd]), t1)).collect();
    solids.hold_velocities(nc, &m, &held, &touching, &pinned, &mut u1);
    // Detached points take the nodal velocity, the others keep their update.
    for (i, l) in locs.iter().enumerate() {
        p.v[i] = if detached[l.elem] {
            ev.detached += 1;
            (0..=D).fold(Vector::<D>::zeros(), |s, j| s + u1[l.nodes[j]] * l.weights[j])
        } else {
            v1[i]
        };
    }

    // Volumetric strain increments, smoothed over the filled elements.
    let mut strain = vec![0.0; ne];
    for e in (0..ne).filter(|&e| ev_vol[e] > 0.0) {
        let (nodes, grads) = (mesh.element_nodes(e), mesh.element_grads(e));
        strain[e] = (0..=D).map(|j| u1[nodes[j]].dot(&grads[j])).sum::<f64>() * dt;
    }
    if let Some(beta) = opt.strain_smoothing {
        let ve = mesh.element_volume();
        let (mut sum, mut weight) = (vec![0.0; nn], vec![0.0; nn]);
        // Weighted by the volume water can fill: φ V_e.
        for e in (0..ne).filter(|&e| filled[e]) {
            for &nd in &mesh.element_nodes(e)[..=D] {
                sum[nd] += open[e] * ve * strain[e];
                weight[nd] += open[e] * ve;
            }
        }
        let own = strain.clone();
        for e in (0..ne).filter(|&e| filled[e]) {
            let nodes = mesh.element_nodes(e);
            let mean = nodes[..=D].iter().map(|&nd| sum[nd] / weight[nd]).sum::<f64>() / (D + 1) as f64;
            strain[e] = beta * mean + (1.0 - beta) * own[e];
        }
    }

    // Densities and positions, point by point.
    let mut flags = vec![0u8; n];
    for (i, l) in locs.iter().enumerate() {
        let e = l.elem;
        let factor = 1.0 / (1.0 + strain[e]);
        let before = if opt.pressure_smoothing && filled[e] { ev_mass[e] / ev_vol[e] } else { p.density[i] };
        let mut rho = water.compress(before, factor);
        if rho != before * factor {
            ev.clamped += 1;
        }
        if detached[e] {
            rho = water.detached();
        } else if !filled[e] && mesh.kind(l.cell) == CellKind::Domain {
            let fill: f64 = (0..=D)
                .map(|j| {
                    let nd = l.nodes[j];
                    let full = nc.full_volume[nd];
                    l.weights[j] * if full > 0.0 { vol[nd] / full } else { 1.0 }
                })
                .sum();
            if at_free_surface(fill, opt.free_surface_fill) {
                let r = water.free_surface(rho);
                ev.surface += (r != rho) as usize;
                rho = r;
            }
        }
        p.density[i] = rho;
        let mut step = Vector::<D>::zeros();
        for j in 0..=D {
            step += u1[l.nodes[j]] * l.weights[j];
        }
        let old = p.x[i];
        let mut to = old + step * dt;
        // Point shifting: down the gradient of the nodes' overfill, except
        // for spray and in the boundary layers.
        if opt.shifting > 0.0 && shifting::due(sim.steps) && !detached[e] && mesh.kind(l.cell) == CellKind::Domain {
            let scale = shifting::scale(opt.shifting, mesh.h, sim.max_speed, sim.g, dt);
            let grads = mesh.element_grads(e);
            let from = to;
            for j in 0..=D {
                let nd = l.nodes[j];
                to -= grads[j] * (shifting::overfill(vol[nd], nc.full_volume[nd]) * scale);
            }
            ev.shifted += (to != from) as usize;
        }
        match destination(mesh, &old, &mut to) {
            Destination::Stay => {}
            Destination::Projected => ev.projected += 1,
            Destination::Outflow(o) => flags[i] = o as u8 + 1,
            Destination::Escaped => panic!("point {i} left the mesh in the reference step"),
        }
        // A point that entered a solid is put back on its surface.
        if flags[i] == 0 && !solids.is_empty() {
            let at = mesh.locate(&to).expect("inside the grid");
            let before = to;
            if solids.keep_out(at.elem, &at.nodes, &at.weights, &mut to) {
                if mesh.locate_in_domain(&to).is_some() {
                    ev.kept_out += 1;
                } else {
                    to = before;
                }
            }
        }
        p.x[i] = to;
    }

    // Points out at the outflows, in at the inflows, and the sorting.
    let removed: Vec<u32> = (0..n as u32).filter(|&i| flags[i as usize] != 0).collect();
    ev.removed = removed.len();
    p.swap_remove_sorted(&removed);
    let before = p.len();
    let cell_volume = |c: usize| (0..ns).map(|s| ev_vol[c * ns + s]).sum();
    for inflow in &mut sim.bounds.inflows.clone() {
        inflow.advance(&mut p, t1, dt, mesh, cell_volume);
    }
    ev.created = p.len() - before;
    let every = opt.sort_interval as u64;
    if every > 0 && (sim.steps + 1).is_multiple_of(every) {
        p.sort_by_cell(mesh, &mut SortScratch::default());
        ev.sorted = true;
    }
    (p, ev)
}
