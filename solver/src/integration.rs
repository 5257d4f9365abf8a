//! Internal force with mixed integration (step 2).
//!
//! On a linear simplex the shape gradients are constant, so integrating
//! `Bᵀ σ` at the element's Gauss point or at its material points differs only
//! in the weight and the stress used:
//!
//! * **filled** element (point volume ≥ `fill_threshold` × element volume,
//!   or any water at all in an element next to an outflow opening, whose
//!   missing volume has left through the boundary rather than being a free
//!   surface): one Gauss point with the element volume and the
//!   volume-averaged point stress — the finite element integral of the continuum;
//! * **partly filled** element (the free surface): the points themselves,
//!   `Σ σ_p V_p`, so an element that is half empty carries half the force.
//!
//! The pressure part comes from the points: their volume-averaged pressure
//! `Σ V_p p_p / Σ V_p`, which for the linear equation of state is the
//! pressure of the element's mean density `Σ m_p / Σ V_p` (both sums are
//! made during the mapping); the viscous part `2 μ dev(ε̇)` from the velocity gradient of the
//! nodal velocities, which is the same for every point of the element.

use nalgebra::SMatrix;
use rayon::prelude::*;

use crate::constitutive::Water;
use crate::mesh::{GridMesh, Vector, MAX_NODES};
use crate::transfer::{Accum, Elements, Span, PAR_MIN};

/// How each element is integrated this step.
#[derive(Debug, Clone, Copy)]
pub struct IntegrationRule {
    /// Use the Gauss point in filled elements (mixed integration); otherwise
    /// always integrate at the points.
    pub mixed: bool,
    /// Point volume above which an element counts as filled.
    pub filled_volume: f64,
    /// Element volume.
    pub element_volume: f64,
}

impl IntegrationRule {
    /// Integration weight of element `e`.
    #[inline]
    pub fn weight(&self, elems: &Elements, e: usize) -> f64 {
        if self.mixed && elems.filled[e] {
            self.element_volume
        } else {
            elems.volume[e]
        }
    }
}

/// Marks the filled elements of this step. An element holding water is
/// filled when its point volume reaches the rule's threshold, or when it is
/// not at the free surface — every node's fill ratio (mapped point volume
/// over the node's share of element volume) is at least `surface_fill` — or
/// when it lies next to an outflow opening (`outlet`). The surface test is
/// Anura3D's: only elements that hold free-surface points are integrated at
/// the points, so the count of points an interior element happens to hold as
/// the point lattice crosses the grid does not switch its integration.
/// Filled elements are Gauss-integrated, smoothed, and hold no free-surface points.
#[allow(clippy::too_many_arguments)]
pub fn classify<const D: usize>(
    mesh: &GridMesh<D>,
    rule: &IntegrationRule,
    outlet: &[bool],
    node_volume: &[f64],
    full_volume: &[f64],
    surface_fill: f64,
    elems: &mut Elements,
) {
    // Outside the active slots there are no points: nothing is filled there.
    // `filled` was written last step over at most the slots active then.
    let r = elems.active.range();
    let lo = r.start;
    let (before, now) = (elems.classified, elems.active);
    crate::transfer::zero_outside(&mut elems.filled, before, now, false);
    elems.classified = now;
    let volume = &elems.volume;
    elems.filled[r].par_iter_mut().enumerate().with_min_len(PAR_MIN).for_each(|(i, f)| {
        let e = lo + i;
        let v = volume[e];
        *f = v > 0.0
            && (v >= rule.filled_volume
                || outlet[e]
                || mesh.element_nodes(e)[..=D]
                    .iter()
                    .all(|&n| full_volume[n] <= 0.0 || node_volume[n] >= surface_fill * full_volume[n]));
    });
}

/// Scatters `−Σ_e Bᵀ σ_e w_e` of every element holding points into the
/// force buffers of `acc`.
///
/// The active element slots ([`Elements::active`]) are split into one
/// contiguous block per buffer; each block scatters into its own buffer,
/// which records the nodes it touched. The nodal acceleration pass sums the
/// buffers ([`crate::grid::nodal_accelerations`]).
pub fn internal_force<const D: usize>(
    mesh: &GridMesh<D>,
    water: &Water,
    rule: &IntegrationRule,
    elems: &Elements,
    velocity: &[Vector<D>],
    acc: &mut [Accum<D>],
) {
    let active = elems.active.range();
    let (lo, n) = (active.start, active.len());
    let k = acc.len();
    let size = n.div_ceil(k.max(1));
    let (nn, ne) = (mesh.node_count(), mesh.element_slots());
    assert!(velocity.len() >= nn && elems.volume.len() >= ne && elems.mass.len() >= ne && elems.filled.len() >= ne);
    acc.par_iter_mut().enumerate().for_each(|(t, a)| {
        a.force[a.force_nodes.range()].fill(Vector::<D>::zeros());
        assert!(a.force.len() >= nn);
        let mut touched = Span::EMPTY;
        for e in (lo + t * size).min(lo + n)..(lo + (t + 1) * size).min(lo + n) {
            let vol = elems.volume[e];
            if vol <= 0.0 {
                continue;
            }
            // SAFETY: `e` is an element slot of `mesh`; `velocity` and the
            // force buffer cover its nodes (asserted above).
            let (nodes, _) = unsafe { mesh.element_unchecked(e) };
            let grads = mesh.element_grads(e);
            let l = if water.mu > 0.0 {
                let mut l = SMatrix::<f64, D, D>::zeros();
                for j in 0..=D {
                    // SAFETY: as above.
                    l += unsafe { velocity.get_unchecked(nodes[j]) } * grads[j].transpose();
                }
                Some(l)
            } else {
                None
            };
            // The volume-averaged point pressure Σ V p / Σ V: with a linear equation
            // of state, the pressure of the mean density Σ m / Σ V.
            let p = water.pressure(elems.mass[e] / vol);
            let f = element_force(water, rule.weight(elems, e), p, l.as_ref(), grads);
            for j in 0..=D {
                // SAFETY: as above.
                *unsafe { a.force.get_unchecked_mut(nodes[j]) } += f[j];
            }
            touched.cover(e, e);
        }
        a.force_nodes = Span::nodes_of(touched, mesh);
    });
}

/// Nodal forces `−Bᵀ σ w` of an element (first `D+1` used) with integration
/// weight `w`, mean point pressure `p` and velocity gradient `l` (none when
/// the fluid is inviscid: no viscous stress to compute).
#[inline(always)]
fn element_force<const D: usize>(
    water: &Water,
    w: f64,
    p: f64,
    l: Option<&SMatrix<f64, D, D>>,
    grads: &[Vector<D>; MAX_NODES],
) -> [Vector<D>; MAX_NODES] {
    let mut f = [Vector::<D>::zeros(); MAX_NODES];
    match l {
        Some(l) => {
            let mut sigma = water.viscous_stress(l);
            for d in 0..D {
                sigma[(d, d)] -= p;
            }
            for j in 0..=D {
                f[j] = -(sigma * grads[j] * w);
            }
        }
        // σ = −p I: the force is p w ∇N.
        None => {
            for j in 0..=D {
                f[j] = grads[j] * (p * w);
            }
        }
    }
    f
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::CellKind;
    use crate::scene::MaterialSpec;

    #[test]
    fn uniform_pressure_gives_no_interior_force() {
        let mut mesh = GridMesh::<2>::new(0.1, [0, 0], [3, 3]);
        for c in 0..mesh.cell_count() {
            mesh.set_kind(c, CellKind::Domain);
        }
        let n = mesh.element_slots();
        let ve = mesh.element_volume();
        let water = Water::new(&MaterialSpec::default());
        let mut elems = Elements::new(n);
        for e in 0..n {
            elems.volume[e] = ve;
            elems.mass[e] = water.density_for(100.0) * ve;
            elems.filled[e] = true;
        }
        let rule = IntegrationRule { mixed: true, filled_volume: 0.9 * ve, element_volume: ve };
        let vel = vec![Vector::<2>::zeros(); mesh.node_count()];
        let mut acc = [Accum::new(mesh.node_count(), n)];
        internal_force(&mesh, &water, &rule, &elems, &vel, &mut acc);
        let f = &acc[0].force;
        let interior = mesh.node_index([1, 1]);
        assert!(f[interior].norm() < 1e-9);
        // A boundary node is pushed outward by p × its share of the face (0.1 m).
        let left = mesh.node_index([0, 1]);
        assert!((f[left][0] + 100.0 * 0.1).abs() < 1e-9, "{:?}", f[left]);
    }
}
