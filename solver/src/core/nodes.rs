//! The nodal solves of a step: velocity from momentum, acceleration from
//! force, with the wall and inflow conditions.
//!
//! Each is independent per node. The velocity is computed inside the passes
//! that sum a node's momentum ([`node_velocity`]); the acceleration is a
//! pass of its own, run in parallel in blocks large enough that a small grid
//! does not pay for the threads.

use rayon::prelude::*;

use crate::core::boundary::{NodeConditions, NO_INFLOW};
use crate::core::fields::{Accum, Grid, PAR_MIN};
use crate::core::mesh::Vector;

/// The velocity of node `n` with mass `m` and momentum `p`: `p / m` (zero
/// without mass), the walls held on the axes `held` says, or where the
/// velocity is in contact if `held` is `None`; an inflow node given its
/// inflow's velocity `inflow_v(i)`. The passes that sum a node's mass and
/// momentum call it on the way: the mapping with `None`
/// ([`crate::core::mapping::reduce_mapping`]), the remap with the axes the
/// step's accelerations held ([`crate::core::remap::remap_momentum`]).
#[inline]
pub fn node_velocity<const D: usize>(
    nodes: &NodeConditions,
    held: Option<u8>,
    n: usize,
    m: f64,
    p: &Vector<D>,
    inflow_v: impl Fn(usize) -> Vector<D>,
) -> Vector<D> {
    let mut v = if m > 0.0 { p / m } else { Vector::<D>::zeros() };
    match held {
        Some(mask) => NodeConditions::hold(mask, &mut v),
        None => nodes.apply_walls(n, &mut v),
    }
    if nodes.inflow[n] != NO_INFLOW {
        v = inflow_v(nodes.inflow[n] as usize);
    }
    v
}

/// `a = F / m + g` at every active node (zero where there is no mass), with
/// `F` the sum of the force buffers of `acc` (internal force and
/// tractions), walls applied to the step `dt` it makes from the node's
/// mapped velocity (the axes they hold written to `held`), inflow nodes
/// given their inflow's acceleration `inflow_a(i)`. Every node a buffer
/// wrote holds mass, so it is active.
pub fn nodal_accelerations<const D: usize>(
    grid: &mut Grid<D>,
    acc: &[Accum<D>],
    nodes: &NodeConditions,
    gravity: &Vector<D>,
    dt: f64,
    held: &mut [u8],
    inflow_a: impl Fn(usize) -> Vector<D> + Sync,
) {
    let r = grid.active.range();
    let lo = r.start;
    for a in acc {
        assert!(a.force.len() >= r.end, "force buffer shorter than the grid");
    }
    let (mass, momentum) = (&grid.mass[r.clone()], &grid.momentum[r.clone()]);
    let inputs = mass.par_iter().zip(momentum).zip(held[r.clone()].par_iter_mut());
    grid.accel[r].par_iter_mut().zip(inputs).enumerate().with_min_len(PAR_MIN).for_each(|(i, (out, ((&m, p), h)))| {
        let n = lo + i;
        let mut a = if m > 0.0 {
            let mut f = Vector::<D>::zeros();
            // A buffer is zero outside the nodes it wrote.
            for b in acc.iter().filter(|b| b.force_nodes.contains(n)) {
                f += b.force[n];
            }
            f / m + gravity
        } else {
            Vector::<D>::zeros()
        };
        *h = if m > 0.0 { nodes.apply_walls_to_acceleration(n, &(p / m), &mut a, dt) } else { 0 };
        if nodes.inflow[n] != NO_INFLOW {
            a = inflow_a(nodes.inflow[n] as usize);
        }
        *out = a;
    });
}
