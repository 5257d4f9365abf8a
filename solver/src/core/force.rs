//! The internal force stage, with mixed integration.
//!
//! On a linear simplex the shape gradients are constant, so integrating
//! `Bᵀ σ` at the element's Gauss point or at its material points differs only
//! in the weight and the stress used:
//!
//! * **filled** element (point volume ≥ `fill_threshold` × element volume,
//!   or any water at all in an element next to an opening that prescribes a
//!   pressure, not a zero-pressure outfall, whose missing volume has left
//!   through the boundary rather than being a free surface): one Gauss point
//!   with the element volume and the volume-averaged point stress — the
//!   finite element integral of the continuum;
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

use crate::core::fields::{zero_outside, Accum, Elements, Span, PAR_MIN};
use crate::core::mesh::{simplices_per_cell, GridMesh, Vector, MAX_NODES};
use crate::core::water::{viscous_stress, Water};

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

/// Marks the filled and the detached elements of this step.
///
/// An element holding water is **filled** when its point volume reaches the
/// rule's threshold, or when it is not at the free surface — every node's
/// fill ratio (mapped point volume over the node's share of element volume)
/// is at least `fills.surface` — or when it lies next to an outflow opening
/// that prescribes a pressure (`outlet`) and holds more than spray. The
/// surface test is Anura3D's: only elements that hold
/// free-surface points are integrated at the points, so the count of points
/// an interior element happens to hold as the point lattice crosses the grid
/// does not switch its integration. Filled elements are Gauss-integrated,
/// smoothed, and hold no free-surface points.
///
/// An element holding water is **detached** when every node's fill ratio is
/// below `fills.detached`: its points are spray, alone or nearly alone
/// around their nodes, with no bulk to push them. The point pass then moves
/// them with the nodal velocity (for an isolated point, its own velocity
/// plus gravity and any wall contact: ballistic) and gives them no pressure.
pub fn classify<const D: usize>(
    mesh: &GridMesh<D>,
    rule: &IntegrationRule,
    outlet: &[bool],
    node_volume: &[f64],
    full_volume: &[f64],
    fills: Fills,
    elems: &mut Elements,
) {
    // Outside the active slots there are no points: nothing is filled there.
    // `filled` and `detached` were written last step over at most the slots active then.
    let r = elems.active.range();
    let lo = r.start;
    let (before, now) = (elems.classified, elems.active);
    zero_outside(&mut elems.filled, before, now, false);
    zero_outside(&mut elems.detached, before, now, false);
    elems.classified = now;
    let volume = &elems.volume;
    let out = elems.filled[r.clone()].par_iter_mut().zip(elems.detached[r].par_iter_mut());
    out.enumerate().with_min_len(PAR_MIN).for_each(|(i, (f, det))| {
        let e = lo + i;
        let v = volume[e];
        let nodes = mesh.element_nodes(e);
        let fill_at_least =
            |share: f64| nodes[..=D].iter().all(|&n| full_volume[n] <= 0.0 || node_volume[n] >= share * full_volume[n]);
        let by_volume = v > 0.0 && (v >= rule.filled_volume || fill_at_least(fills.surface));
        // Only an element not filled by its volume can be spray (tested only then:
        // this runs for every element each step); spray next to an opening is
        // spray, the opening's rule is for the bulk.
        let spray = v > 0.0 && !by_volume && nearly_empty(&nodes[..=D], node_volume, full_volume, fills.detached);
        *f = by_volume || (v > 0.0 && outlet[e] && !spray);
        *det = !*f && spray;
    });
}

/// The detachment rule: true when every one of `nodes` holds less than
/// `share` of its full volume (mapped point volume over the node's share of
/// element volume). The points of such an element are spray.
#[inline]
pub fn nearly_empty(nodes: &[usize], node_volume: &[f64], full_volume: &[f64], share: f64) -> bool {
    nodes.iter().all(|&n| full_volume[n] > 0.0 && node_volume[n] < share * full_volume[n])
}

/// The nodal fill ratios that classify an element: at least `surface` at
/// every node, no free surface; below `detached` at every node, spray.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fills {
    /// Fill ratio from which a node is not at the free surface.
    pub surface: f64,
    /// Fill ratio under which a node is nearly empty.
    pub detached: f64,
}

/// Scatters `−Σ_e Bᵀ σ_e w_e` of every element holding points into the
/// force buffers of `acc`.
///
/// The active element slots ([`Elements::active`]) are split into one
/// contiguous block per buffer; each block scatters into its own buffer,
/// which records the nodes it touched. The nodal acceleration pass sums the
/// buffers ([`crate::core::nodes::nodal_accelerations`]).
pub fn internal_force<const D: usize>(
    mesh: &GridMesh<D>,
    water: &Water,
    rule: &IntegrationRule,
    elems: &Elements,
    velocity: &[Vector<D>],
    acc: &mut [Accum<D>],
    pressure: Option<&[f64]>,
) {
    let active = elems.active.range();
    let (lo, n) = (active.start, active.len());
    let k = acc.len();
    let size = n.div_ceil(k.max(1));
    let (nn, ne) = (mesh.node_count(), mesh.element_slots());
    assert!(velocity.len() >= nn && elems.volume.len() >= ne && elems.mass.len() >= ne && elems.filled.len() >= ne);
    assert!(active.end <= ne);
    assert!(pressure.is_none_or(|p| p.len() >= ne));
    let c = ForceConstants::new(mesh, rule);
    acc.par_iter_mut().enumerate().for_each(|(t, a)| {
        a.force[a.force_nodes.range()].fill(Vector::<D>::zeros());
        assert!(a.force.len() >= nn);
        let block = (lo + t * size).min(lo + n)..(lo + (t + 1) * size).min(lo + n);
        // The inviscid loop computes no velocity gradient; the branch is taken once here.
        // SAFETY: `block` lies in the active slots, which are element slots
        // of `mesh` (asserted above); `velocity` and `a.force` cover its
        // nodes, and the element sums its slots (asserted above).
        unsafe {
            let (b, f) = (block.clone(), &mut a.force);
            match (water.mu > 0.0, pressure) {
                (true, None) => force_block::<D, true, false>(mesh, water, &c, elems, b, velocity, f, &[]),
                (false, None) => force_block::<D, false, false>(mesh, water, &c, elems, b, velocity, f, &[]),
                (true, Some(p)) => force_block::<D, true, true>(mesh, water, &c, elems, b, velocity, f, p),
                (false, Some(p)) => force_block::<D, false, true>(mesh, water, &c, elems, b, velocity, f, p),
            }
        }
        a.force_nodes = Span::nodes_of(occupied(&elems.volume, block), mesh);
    });
}

/// Cut elements (a solid's surface runs through them, so only the share `φ`
/// of their volume can hold water), given as `(element, φ)`: a filled one
/// is integrated at its Gauss point with its open volume `φ V_e` (the
/// element volume of the continuum it stands for), so the force
/// [`internal_force`] gave it with `V_e` is corrected by `(φ − 1) V_e`,
/// added into `a`'s force buffer. Nothing to do without solids (`cut`
/// empty) or without mixed integration.
pub fn cut_element_correction<const D: usize>(
    mesh: &GridMesh<D>,
    water: &Water,
    rule: &IntegrationRule,
    elems: &Elements,
    velocity: &[Vector<D>],
    cut: &[(u32, f64)],
    a: &mut Accum<D>,
) {
    if !rule.mixed {
        return;
    }
    let (inv_h, ns) = (1.0 / mesh.h, simplices_per_cell(D));
    let mut touched = Span::EMPTY;
    for &(e, open) in cut {
        let e = e as usize;
        let vol = elems.volume[e];
        if vol <= 0.0 || !elems.filled[e] {
            continue;
        }
        let nodes = mesh.element_nodes(e);
        let p = water.pressure(elems.mass[e] / vol);
        let a_w = (open - 1.0) * rule.element_volume * inv_h;
        let f = mesh.with_simplex_perm(e % ns, |perm| {
            if water.mu > 0.0 {
                let v: [Vector<D>; MAX_NODES] =
                    std::array::from_fn(|j| if j <= D { velocity[nodes[j]] } else { Vector::<D>::zeros() });
                element_force(water.mu, perm, inv_h, a_w, p, Some(&v))
            } else {
                element_force(water.mu, perm, inv_h, a_w, p, None)
            }
        });
        for j in 0..=D {
            a.force[nodes[j]] += f[j];
        }
        touched.cover(e, e);
    }
    a.force_nodes = a.force_nodes.union(Span::nodes_of(touched, mesh));
}

/// [`classify`] for cut elements `(element, φ)`: one whose point volume
/// reaches the threshold share of its open volume `φ V_e` is filled too
/// (and so not detached).
pub fn classify_cut(rule: &IntegrationRule, cut: &[(u32, f64)], elems: &mut Elements) {
    let share = rule.filled_volume / rule.element_volume;
    for &(e, open) in cut {
        let v = elems.volume[e as usize];
        if v > 0.0 && v >= share * open * rule.element_volume {
            elems.filled[e as usize] = true;
            elems.detached[e as usize] = false;
        }
    }
}

/// The elements of `block` that hold points lie in the returned span: it is
/// `block` without the empty slots at its ends.
fn occupied(volume: &[f64], block: std::ops::Range<usize>) -> Span {
    let v = &volume[block.clone()];
    match (v.iter().position(|&x| x > 0.0), v.iter().rposition(|&x| x > 0.0)) {
        (Some(first), Some(last)) => {
            let mut s = Span::EMPTY;
            s.cover(block.start + first, block.start + last);
            s
        }
        _ => Span::EMPTY,
    }
}

/// What the element force needs of the mesh and the rule, taken once per step.
#[derive(Debug, Clone, Copy)]
struct ForceConstants {
    /// `1 / h`.
    inv_h: f64,
    mixed: bool,
    element_volume: f64,
}

impl ForceConstants {
    fn new<const D: usize>(mesh: &GridMesh<D>, rule: &IntegrationRule) -> Self {
        ForceConstants { inv_h: 1.0 / mesh.h, mixed: rule.mixed, element_volume: rule.element_volume }
    }
}

/// Scatters the nodal forces of the elements of `block` into `force`, with
/// (`VISCOUS`) or without the viscous stress; with `SMOOTHED`, a filled
/// element's pressure is `pressure[e]` ([`crate::core::force_pressure`]).
///
/// # Safety
/// `block` holds element slots of `mesh` that the element sums cover, and
/// `velocity` and `force` cover the mesh's nodes; with `SMOOTHED`,
/// `pressure` covers the element slots.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn force_block<const D: usize, const VISCOUS: bool, const SMOOTHED: bool>(
    mesh: &GridMesh<D>,
    water: &Water,
    c: &ForceConstants,
    elems: &Elements,
    block: std::ops::Range<usize>,
    velocity: &[Vector<D>],
    force: &mut [Vector<D>],
    pressure: &[f64],
) {
    let ns = simplices_per_cell(D);
    // A copy in registers: the loop reads its constants every element.
    let water = *water;
    let b = block.clone();
    let sums = elems.volume[b.clone()].iter().zip(&elems.mass[b.clone()]).zip(&elems.filled[b]);
    for (e, ((&vol, &mass), &filled)) in block.zip(sums) {
        if vol <= 0.0 {
            continue;
        }
        // SAFETY: `e` is an element slot of `mesh` and `velocity` and `force`
        // cover its nodes (the contract).
        let (nodes, _) = unsafe { mesh.element_unchecked(e) };
        let w = if c.mixed && filled { c.element_volume } else { vol };
        // The volume-averaged point pressure Σ V p / Σ V: with a linear equation
        // of state, the pressure of the mean density Σ m / Σ V.
        let p = if SMOOTHED && filled {
            // SAFETY: `e` is an element slot, which `pressure` covers (the contract).
            unsafe { *pressure.get_unchecked(e) }
        } else {
            water.pressure(mass / vol)
        };
        // Inlined: one copy of the element's force per simplex type.
        let f = mesh.with_simplex_perm(
            e % ns,
            #[inline(always)]
            |perm| {
                if VISCOUS {
                    let mut v = [Vector::<D>::zeros(); MAX_NODES];
                    for j in 0..=D {
                        // SAFETY: as above.
                        v[j] = unsafe { *velocity.get_unchecked(nodes[j]) };
                    }
                    element_force(water.mu, perm, c.inv_h, w * c.inv_h, p, Some(&v))
                } else {
                    element_force(water.mu, perm, c.inv_h, w * c.inv_h, p, None)
                }
            },
        );
        for j in 0..=D {
            // SAFETY: as above.
            *unsafe { force.get_unchecked_mut(nodes[j]) } += f[j];
        }
    }
}

/// Nodal forces `−Bᵀ σ w` (first `D+1` used) of a simplex with axis order
/// `perm` (see [`GridMesh::with_simplex_perm`]) and edge `h`, with
/// `a = w/h` for the integration weight `w`, mean point pressure `p`,
/// viscosity `mu` and the nodal velocities `v` (none when the fluid is
/// inviscid: no viscous stress to compute).
///
/// With these gradients `−σ ∇N_j w` needs no product: writing
/// `c_k = (w/h) σ e[πk]` (column `πk` of the stress), the forces are
/// `c_0`, `c_k − c_(k−1)` and `−c_(D−1)`. Likewise column `πk` of `h L`,
/// the velocity gradient times `h`, is `v_(k+1) − v_k`; the viscous stress is
/// linear in `L`, so that of `h L` is `h` times the element's.
#[inline(always)]
fn element_force<const D: usize>(
    mu: f64,
    perm: [usize; D],
    inv_h: f64,
    a: f64,
    p: f64,
    v: Option<&[Vector<D>; MAX_NODES]>,
) -> [Vector<D>; MAX_NODES] {
    let mut c = [Vector::<D>::zeros(); D];
    match v {
        Some(v) => {
            let mut hl = SMatrix::<f64, D, D>::zeros();
            for k in 0..D {
                hl.set_column(perm[k], &(v[k + 1] - v[k]));
            }
            // (w/h) × the viscous stress of L = hL / h: the stress is linear in μ
            // and in L, so it is that of viscosity (w/h) μ/h at hL.
            let sigma = viscous_stress(a * inv_h * mu, &hl);
            for k in 0..D {
                c[k] = sigma.column(perm[k]).into_owned();
                c[k][perm[k]] -= a * p;
            }
        }
        // σ = −p I.
        None => {
            for k in 0..D {
                c[k][perm[k]] = -(a * p);
            }
        }
    }
    let mut f = [Vector::<D>::zeros(); MAX_NODES];
    f[0] = c[0];
    for k in 1..D {
        f[k] = c[k] - c[k - 1];
    }
    f[D] = -c[D - 1];
    f
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::mesh::CellKind;

    /// Uniform pseudo-random numbers in `[-1, 1)`.
    fn noise(seed: &mut u64) -> f64 {
        *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (*seed >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    }

    /// The structured force (columns of σ) equals `−Σ Bᵀ σ w` from the
    /// gradient vectors, for every simplex type, with and without viscosity.
    fn check_structured_force<const D: usize>(mu: f64) {
        let mut mesh = GridMesh::<D>::new(0.1, [0; D], [3; D]);
        for c in 0..mesh.cell_count() {
            mesh.set_kind(c, CellKind::Domain);
        }
        let (n, nn, ve) = (mesh.element_slots(), mesh.node_count(), mesh.element_volume());
        // A soft water, so that the pressure's round-off (relative to K) does not
        // hide the viscous part's.
        let water = Water::new(1000.0, 100.0, mu, 0.0);
        let mut seed = 7u64;
        let mut elems = Elements::new(n);
        for e in 0..n {
            let r = noise(&mut seed);
            // Some empty elements, some partly filled, some filled.
            elems.volume[e] = if r < -0.6 { 0.0 } else { ve * (0.5 + 0.5 * r.abs()) };
            elems.mass[e] = water.rho0 * elems.volume[e] * (1.0 + 1e-2 * noise(&mut seed));
            elems.filled[e] = elems.volume[e] > 0.0 && r > 0.2;
        }
        let rule = IntegrationRule { mixed: true, filled_volume: 0.9 * ve, element_volume: ve };
        let vel: Vec<Vector<D>> = (0..nn).map(|_| Vector::<D>::from_fn(|_, _| noise(&mut seed))).collect();
        let mut acc = [Accum::new(nn, n), Accum::new(nn, n)];
        internal_force(&mesh, &water, &rule, &elems, &vel, &mut acc, None);
        let f: Vec<Vector<D>> = (0..nn).map(|i| acc[0].force[i] + acc[1].force[i]).collect();
        let mut want = vec![Vector::<D>::zeros(); nn];
        for e in (0..n).filter(|&e| elems.volume[e] > 0.0) {
            let (nodes, grads) = (mesh.element_nodes(e), mesh.element_grads(e));
            let mut l = SMatrix::<f64, D, D>::zeros();
            for j in 0..=D {
                l += vel[nodes[j]] * grads[j].transpose();
            }
            let mut sigma = water.viscous_stress(&l);
            let p = water.pressure(elems.mass[e] / elems.volume[e]);
            for d in 0..D {
                sigma[(d, d)] -= p;
            }
            for j in 0..=D {
                want[nodes[j]] -= sigma * grads[j] * rule.weight(&elems, e);
            }
        }
        let scale = want.iter().fold(0.0f64, |m, w| m.max(w.amax()));
        assert!(scale > 0.0);
        for (i, (a, b)) in f.iter().zip(&want).enumerate() {
            assert!((a - b).amax() <= 1e-12 * scale, "node {i}: {a:?} vs {b:?}");
        }
    }

    #[test]
    fn structured_force_matches_the_gradient_vectors() {
        for mu in [0.0, 1e-3, 1.0] {
            check_structured_force::<2>(mu);
            check_structured_force::<3>(mu);
        }
    }

    #[test]
    fn uniform_pressure_gives_no_interior_force() {
        let mut mesh = GridMesh::<2>::new(0.1, [0, 0], [3, 3]);
        for c in 0..mesh.cell_count() {
            mesh.set_kind(c, CellKind::Domain);
        }
        let n = mesh.element_slots();
        let ve = mesh.element_volume();
        let water = Water::new(1000.0, 2.0e7, 1.0e-3, 0.0);
        let mut elems = Elements::new(n);
        for e in 0..n {
            elems.volume[e] = ve;
            elems.mass[e] = water.density_for(100.0) * ve;
            elems.filled[e] = true;
        }
        let rule = IntegrationRule { mixed: true, filled_volume: 0.9 * ve, element_volume: ve };
        let vel = vec![Vector::<2>::zeros(); mesh.node_count()];
        let mut acc = [Accum::new(mesh.node_count(), n)];
        internal_force(&mesh, &water, &rule, &elems, &vel, &mut acc, None);
        let f = &acc[0].force;
        let interior = mesh.node_index([1, 1]);
        assert!(f[interior].norm() < 1e-9);
        // A boundary node is pushed outward by p × its share of the face (0.1 m).
        let left = mesh.node_index([0, 1]);
        assert!((f[left][0] + 100.0 * 0.1).abs() < 1e-9, "{:?}", f[left]);
    }
}
