//! Point shifting: moves points away from where they crowd.
//!
//! A point's density follows its element's strain, so the pressure does not
//! see points that gather without the element compressing: where the
//! discrete velocity field converges at a wall (a stagnation corner, a bed
//! under a falling jet), points collect in a sheet on the wall while their
//! density stays at ρ0. Left alone, such clumps grow for the whole run: in
//! the weir and dyke cases they held 3–5 % of the points after 10 s, and
//! depths read from point volumes counted them as water.
//!
//! The remedy is a small shift of each point down the gradient of the
//! nodes' overfill `ψ = max(V/V_full − 1, 0)` (the points' mapped volume
//! over the node's full volume share, above one): `δx = −A h U Δt ∇ψ`, a
//! diffusion of the crowding with coefficient `A h U`, where `U` is the
//! larger of the fastest point and the cell's gravity wave speed `√(g h)`.
//! Only overfill drives it, so a free surface (fill below one) is not spread
//! into the air, and water at rest on a regular lattice (fill one) does not
//! move. Velocities and masses are not touched: momentum and mass are
//! conserved exactly. This is the particle shifting SPH uses against
//! clustering (Xu et al. 2009, Lind et al. 2012), driven by the MPM's own
//! nodal fill instead of a kernel sum.

use rayon::prelude::*;

use crate::core::fields::{Elements, PAR_MIN};
use crate::core::mesh::{simplices_per_cell, CellKind, GridMesh, Vector, MAX_NODES};

/// Overfill of one node: how far its mapped point volume exceeds its full
/// volume share, as a share of it (0 where it does not, or has no share).
#[inline]
pub fn overfill(volume: f64, full: f64) -> f64 {
    if full > 0.0 {
        (volume / full - 1.0).max(0.0)
    } else {
        0.0
    }
}

/// Points are shifted every this many steps, by the shift of as many steps:
/// the crowding it undoes builds over seconds, and an element pass every
/// step cost 10 % of the weir's run time.
pub const EVERY: u64 = 10;

/// Whether the step after `steps` steps shifts the points.
#[inline]
pub fn due(steps: u64) -> bool {
    steps.is_multiple_of(EVERY)
}

/// The shift's scale `A h U Δt` (m²) for [`EVERY`] steps of `dt`:
/// coefficient `a`, cell `h`, fastest point `speed`, gravity `g`.
pub fn scale(a: f64, h: f64, speed: f64, g: f64, dt: f64) -> f64 {
    a * h * speed.max((g * h).sqrt()) * dt * EVERY as f64
}

/// The shift of a point of an element with nodes `nodes` and shape
/// gradients `grads`, given each node's overfill: `−scale Σ_j ψ_j ∇N_j`
/// (the gradient is constant over a linear simplex, so every point of the
/// element moves alike).
#[inline(always)]
pub fn shift<const D: usize>(
    psi: impl Fn(usize) -> f64,
    nodes: &[usize; MAX_NODES],
    grads: &[Vector<D>; MAX_NODES],
    scale: f64,
) -> Vector<D> {
    let mut g = grads[0] * psi(nodes[0]);
    for j in 1..=D {
        g += grads[j] * psi(nodes[j]);
    }
    g * -scale
}

/// The shift of the points of every active element, into `out` (one entry
/// per element slot; entries outside the active elements are left as they
/// were, no point is there): zero for spray and in the boundary layers,
/// whose points the openings move. Once per element rather than per point.
pub fn element_shifts<const D: usize>(
    mesh: &GridMesh<D>,
    node_volume: &[f64],
    full_volume: &[f64],
    elems: &Elements,
    scale: f64,
    out: &mut Vec<Vector<D>>,
) {
    out.resize(mesh.element_slots(), Vector::zeros());
    let r = elems.active.range();
    let lo = r.start;
    let psi = |n: usize| overfill(node_volume[n], full_volume[n]);
    out[r].par_iter_mut().enumerate().with_min_len(PAR_MIN).for_each(|(k, s)| {
        let e = lo + k;
        // `detached` (spray) is only ever set on elements that are not filled.
        let domain = matches!(mesh.kind(e / simplices_per_cell(D)), CellKind::Domain);
        *s = if domain && !elems.detached[e] && elems.volume[e] > 0.0 {
            shift(psi, &mesh.element_nodes(e), mesh.element_grads(e), scale)
        } else {
            Vector::zeros()
        };
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::mesh::GridMesh;

    #[test]
    fn only_volume_above_the_full_share_counts() {
        assert_eq!(overfill(0.5, 1.0), 0.0);
        assert_eq!(overfill(1.0, 1.0), 0.0);
        assert!((overfill(1.5, 1.0) - 0.5).abs() < 1e-15);
        assert_eq!(overfill(3.0, 0.0), 0.0);
    }

    #[test]
    fn the_scale_has_a_floor_at_the_gravity_wave_speed() {
        let (h, g, dt): (f64, f64, f64) = (0.01, 9.81, 1e-4);
        let floor = (g * h).sqrt();
        let n = EVERY as f64;
        assert!((scale(0.1, h, 0.0, g, dt) - 0.1 * h * floor * dt * n).abs() < 1e-18);
        assert!((scale(0.1, h, 2.0, g, dt) - 0.1 * h * 2.0 * dt * n).abs() < 1e-18);
    }

    /// Against the gradient taken by finite differences of the interpolated
    /// overfill: a point moves from the crowded node towards the others,
    /// and a uniform overfill moves nothing.
    #[test]
    fn points_move_down_the_overfill_gradient() {
        let mesh = GridMesh::<2>::new(0.1, [0, 0], [2, 2]);
        let mut psi = vec![0.0; mesh.node_count()];
        let crowded = mesh.node_index([1, 1]);
        psi[crowded] = 2.0;
        for e in 0..mesh.element_slots() {
            let nodes = mesh.element_nodes(e);
            let grads = mesh.element_grads(e);
            let s = shift(|n| psi[n], &nodes, grads, 1.0);
            // The interpolated overfill at the element's centroid and a step
            // along the shift: it must fall.
            let at = |x: &Vector<2>| {
                let l = mesh.locate(x).unwrap();
                (0..=2).map(|j| l.weights[j] * psi[l.nodes[j]]).sum::<f64>()
            };
            let c = (0..=2).map(|j| mesh.node_position(nodes[j])).sum::<Vector<2>>() / 3.0;
            if nodes[..=2].contains(&crowded) {
                assert!(s.norm() > 0.0);
                assert!(at(&(c + s * 1e-4)) < at(&c), "element {e}: shift {s:?} does not lower the overfill");
                // Its size: the gradient's, 2 / h along an edge direction.
                assert!((s.norm() - 2.0 / 0.1).abs() < 1e-9 || (s.norm() - 2.0 * 2f64.sqrt() / 0.1).abs() < 1e-9);
            } else {
                assert_eq!(s.norm(), 0.0);
            }
        }
        let uniform = vec![0.7; mesh.node_count()];
        for e in 0..mesh.element_slots() {
            let s = shift(|n| uniform[n], &mesh.element_nodes(e), mesh.element_grads(e), 1.0);
            assert!(s.norm() < 1e-12);
        }
    }
}
