//! The momentum remap (modified update-stress-last): the momentum the points
//! map back after their velocity update, from their consistent mass matrix,
//! so that the nodal velocities that move the points come from it without a
//! second pass over the points.

use rayon::prelude::*;

use crate::core::fields::{Accum, Elements, Grid, Span, PAR_MIN};
use crate::core::mesh::{GridMesh, Vector, MAX_NODES};
use crate::core::unchecked::{at, at_mut, covers};

/// The nodal side of the velocity update: the momentum the points
/// map back after `v += Δt Σ N a`, without a pass over the points.
///
/// The points have not moved since they were mapped, so the updated momentum
/// of node `i` is `Σ_p N_i m_p (v_p + Δt Σ_j N_j a_j) = p_i + Δt Σ_j M_ij a_j`
/// with `M_ij = Σ_p m_p N_i N_j` the points' consistent mass matrix. Its rows
/// sum to the lumped mass `m_i` (the shape functions sum to one), so
/// `Σ_j M_ij a_j = m_i a_i + Σ_{j≠i} M_ij (a_j − a_i)`: the lumped update plus
/// a correction along each element edge, from the off-diagonal entries the
/// mapping summed ([`Elements::edge_mass`]). This adds both to
/// `grid.momentum` (the mapped momentum) and sets each active node's
/// velocity from it, `velocity(node, mass, momentum)`, in the same pass over
/// the nodes; the points' own velocities are updated in the point pass
/// ([`crate::core::point_pass::point_pass`]),
/// from the same accelerations. The element
/// blocks and buffers are those of [`crate::core::force::internal_force`].
pub fn remap_momentum<const D: usize>(
    mesh: &GridMesh<D>,
    elems: &Elements,
    dt: f64,
    acc: &mut [Accum<D>],
    grid: &mut Grid<D>,
    velocity: impl Fn(usize, f64, &Vector<D>) -> Vector<D> + Sync,
) {
    let active = elems.active.range();
    let (lo, n) = (active.start, active.len());
    let k = acc.len();
    let size = n.div_ceil(k.max(1));
    let (nn, ne) = (mesh.node_count(), mesh.element_slots());
    let accel = &grid.accel[..];
    covers(accel, nn, "accelerations");
    covers(&elems.mass, ne, "element masses");
    covers(&elems.edge_mass, ne, "element edge masses");
    let zero = Vector::<D>::zeros();
    acc.par_iter_mut().enumerate().for_each(|(t, a)| {
        a.force[a.force_nodes.range()].fill(zero);
        covers(&a.force, nn, "force buffer");
        let force = &mut a.force[..];
        let mut touched = Span::EMPTY;
        for e in (lo + t * size).min(lo + n)..(lo + (t + 1) * size).min(lo + n) {
            // SAFETY: `e` is an element slot of `mesh`, which the element
            // fields cover; its nodes are nodes of `mesh`, which `accel` and
            // `force` cover.
            unsafe {
                if *at(&elems.mass, e) <= 0.0 {
                    continue;
                }
                let (nodes, _) = mesh.element_unchecked(e);
                let em = at(&elems.edge_mass, e);
                let mut an = [zero; MAX_NODES];
                for j in 0..=D {
                    an[j] = *at(accel, nodes[j]) * dt;
                }
                let mut dp = [zero; MAX_NODES];
                let mut q = 0;
                for i in 0..D {
                    for j in i + 1..=D {
                        let d = (an[j] - an[i]) * em[q];
                        dp[i] += d;
                        dp[j] -= d;
                        q += 1;
                    }
                }
                for j in 0..=D {
                    *at_mut(force, nodes[j]) += dp[j];
                }
            }
            touched.cover(e, e);
        }
        a.force_nodes = Span::nodes_of(touched, mesh);
    });
    // Every node an element with points touched holds mass, so it lies in
    // `grid.active`; the buffers are zero elsewhere.
    let r = grid.active.range();
    let first = r.start;
    let (mass, acc) = (&grid.mass[r.clone()], &*acc);
    let out = grid.momentum[r.clone()].par_iter_mut().zip(grid.velocity[r].par_iter_mut());
    out.zip(mass).enumerate().with_min_len(PAR_MIN).for_each(|(i, ((p, v), &m))| {
        let i = first + i;
        let mut s = *p + accel[i] * (m * dt);
        for a in acc.iter().filter(|a| a.force_nodes.contains(i)) {
            s += a.force[i];
        }
        *p = s;
        *v = velocity(i, m, &s);
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::fields::Elements;
    use crate::core::locations::Locations;
    use crate::core::mapping::{map_to_grid, reduce_mapping};
    use crate::core::mesh::CellKind;
    use crate::core::particles::Particles;

    /// `n` points spread over a `cells`-cube of cell 0.1 m, with masses,
    /// densities and velocities that differ from point to point.
    fn scattered<const D: usize>(cells: usize, n: usize) -> (GridMesh<D>, Particles<D>) {
        let mut mesh = GridMesh::<D>::new(0.1, [0; D], [cells; D]);
        for c in 0..mesh.cell_count() {
            mesh.set_kind(c, CellKind::Domain);
        }
        let mut seed = 12345u64;
        let mut unit = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut parts = Particles::with_capacity(n);
        for _ in 0..n {
            let x = Vector::<D>::from_fn(|_, _| 0.1 * cells as f64 * (0.001 + 0.998 * unit()));
            let v = Vector::<D>::from_fn(|_, _| unit() - 0.5);
            parts.push(x, v, 0.5 + unit(), 990.0 + 20.0 * unit());
        }
        (mesh, parts)
    }

    /// The momentum remapped from the points' consistent mass matrix equals
    /// the momentum the points map back after `v += Δt Σ N a`, computed
    /// point by point as the step did before.
    fn remap_equals_point_remap<const D: usize>() {
        let (mesh, parts) = scattered::<D>(3, 400);
        let (nn, ne) = (mesh.node_count(), mesh.element_slots());
        for threads in [1, 3] {
            let mut acc: Vec<Accum<D>> = (0..threads).map(|_| Accum::new(nn, ne)).collect();
            let mut locs = Locations::default();
            let (mut grid, mut elems) = (Grid::<D>::new(nn), Elements::new(ne));
            map_to_grid(&mesh, &parts, &mut locs, &mut acc);
            reduce_mapping(&acc, &mut grid, &mut elems, |_, _, _| Vector::<D>::zeros());
            for (i, a) in grid.accel.iter_mut().enumerate() {
                *a = Vector::<D>::from_fn(|d, _| ((i * 7 + d * 3) % 11) as f64 - 5.0);
            }
            let dt = 1e-3;
            let mut expected = vec![Vector::<D>::zeros(); nn];
            for p in 0..parts.len() {
                let loc = mesh.locate(&parts.x[p]).unwrap();
                let mut v = parts.v[p];
                for j in 0..=D {
                    v += grid.accel[loc.nodes[j]] * (dt * loc.weights[j]);
                }
                for j in 0..=D {
                    expected[loc.nodes[j]] += v * (parts.mass[p] * loc.weights[j]);
                }
            }
            let mapped = grid.momentum.clone();
            remap_momentum(&mesh, &elems, dt, &mut acc, &mut grid, |_, _, _| Vector::<D>::zeros());
            let scale = expected.iter().fold(0.0f64, |m, p| m.max(p.amax()));
            let err = expected.iter().zip(&grid.momentum).fold(0.0f64, |m, (a, b)| m.max((a - b).amax()));
            assert!(err < 1e-12 * scale, "{D}D, {threads} buffers: remap differs by {err:e} of {scale:e}");
            // The edge terms matter: the lumped update alone is off by far more.
            let lumped = (0..nn).fold(0.0f64, |m, i| {
                let p = mapped[i] + grid.accel[i] * (grid.mass[i] * dt);
                m.max((p - expected[i]).amax())
            });
            assert!(lumped > 1e3 * err.max(1e-15 * scale), "{D}D: lumped update off by only {lumped:e}");
        }
    }

    #[test]
    fn remap_from_the_mass_matrix_equals_the_point_remap_2d() {
        remap_equals_point_remap::<2>();
    }

    #[test]
    fn remap_from_the_mass_matrix_equals_the_point_remap_3d() {
        remap_equals_point_remap::<3>();
    }
}
