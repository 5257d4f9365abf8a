//! The strain stage: the volumetric strain increment of each element, its
//! smoothing, and the per-element part of the density update.
//!
//! Linear simplices in nearly incompressible flow lock and show a checkerboard
//! of element pressures; points crossing element borders add noise. Strain
//! smoothing, as Anura3D does it: the volumetric strain increment of each
//! filled element is volume-averaged to its nodes, and the element takes the
//! mean of its nodes' values. Only the volumetric part changes (the normal
//! components are shifted equally); the viscous stress uses the unsmoothed
//! rate. Partly filled elements (the free surface) keep their own value, so
//! the surface neither feeds nor takes the interior's average.

use rayon::prelude::*;

use crate::core::fields::{zero_outside, Elements, Span, PAR_MIN};
use crate::core::mesh::{simplices_per_cell, GridMesh, Vector};
use crate::core::node_means::NodeMeans;
use crate::core::water::Water;

/// Node-sized scratch for the smoothing average, and the element slots the
/// strain was written at last step.
#[derive(Debug, Clone)]
pub struct SmoothingScratch {
    means: NodeMeans,
    /// Element slots of `strain` written last step.
    strained: Span,
}

impl SmoothingScratch {
    /// Scratch for `nodes` nodes, one buffer per thread of the current pool.
    pub fn new(nodes: usize) -> Self {
        SmoothingScratch { means: NodeMeans::new(nodes), strained: Span::EMPTY }
    }
}

/// Computes `Δε_vol = Δt ∇·v` for every element holding points and, when
/// `smooth` holds a weight β, replaces the values of filled elements by
/// β × smoothed + (1 − β) × own. The node means weight each element by the
/// volume water can fill in it, `φ_e V_e` with `open` the open shares φ_e
/// of the element slots where solids cut the mesh (empty: every φ_e is 1):
/// weighted by the whole `V_e`, a cut element's strain counted for more
/// water than it holds and fed a growing current along sloped banks at
/// rest (docs/VALIDATION.md, "Trapezoid at rest, fifth round"). Only the
/// active element slots ([`Elements::active`]) are visited; `strain` is
/// zero outside them.
///
/// Three passes: element values (scattering the filled ones to their nodes
/// on the way), node means, and the smoothed element values.
///
/// On a Kuhn simplex with axis order π ([`GridMesh::with_simplex_perm`]) the
/// divergence needs no gradient vectors: `∇·v = Σ_k (v_(k+1) − v_k)[πk] / h`.
pub fn strain_increments<const D: usize>(
    mesh: &GridMesh<D>,
    velocity: &[Vector<D>],
    dt: f64,
    smooth: Option<f64>,
    open: &[f64],
    elems: &mut Elements,
    scratch: &mut SmoothingScratch,
) {
    let active = elems.active;
    let r = active.range();
    let (lo, n) = (r.start, r.len());
    zero_outside(&mut elems.strain, scratch.strained, active, 0.0);
    scratch.strained = active;
    let (nn, ne) = (mesh.node_count(), mesh.element_slots());
    assert!(velocity.len() >= nn && elems.volume.len() >= ne && elems.filled.len() >= ne && r.end <= ne);
    assert!(scratch.means.covers(nn));
    assert!(open.is_empty() || open.len() >= ne);
    let dt_h = dt / mesh.h;
    // Every element has the same volume on this mesh, so the volume weights are
    // equal; they are kept explicit for an unstructured mesh.
    let ve = mesh.element_volume();
    let (volume, filled) = (&elems.volume, &elems.filled);
    scratch.means.scatter(lo, &mut elems.strain[r.clone()], |first, strain, b| {
        let sums = b.sums_mut();
        let block = first..first + strain.len();
        let own = volume[block.clone()].iter().zip(&filled[block.clone()]);
        for ((e, s), (&vol, &f)) in block.clone().zip(strain.iter_mut()).zip(own) {
            if vol <= 0.0 {
                *s = 0.0;
                continue;
            }
            // SAFETY: `e` is an active element slot of `mesh` and `velocity` covers its nodes (asserted above).
            let (nodes, _) = unsafe { mesh.element_unchecked(e) };
            // Σ_k (v_(k+1) − v_k)[πk], one copy per simplex type.
            // (`D!` written here, not captured: the closure would read it from memory.)
            let div_h = mesh.with_simplex_perm(
                e % simplices_per_cell(D),
                #[inline(always)]
                |perm| {
                    // SAFETY: as above.
                    let v = |j: usize, d: usize| unsafe { velocity.get_unchecked(nodes[j])[d] };
                    let mut div = v(1, perm[0]) - v(0, perm[0]);
                    for k in 1..D {
                        div += v(k + 1, perm[k]) - v(k, perm[k]);
                    }
                    div
                },
            );
            *s = div_h * dt_h;
            if smooth.is_some() && f {
                // SAFETY: `open` is empty or covers every element slot (asserted above).
                let w = if open.is_empty() { ve } else { ve * unsafe { *open.get_unchecked(e) } };
                let add = [w * *s, w];
                for &nd in &nodes[..=D] {
                    // SAFETY: the buffers cover every node (asserted above).
                    let x = unsafe { sums.get_unchecked_mut(nd) };
                    x[0] += add[0];
                    x[1] += add[1];
                }
            }
        }
        if smooth.is_some() {
            Span::nodes_of(ends(filled, block), mesh)
        } else {
            Span::EMPTY
        }
    });
    let Some(beta) = smooth else { return };
    let mean = scratch.means.means();
    let (w_mean, w_own) = (beta / (D as f64 + 1.0), 1.0 - beta);
    elems.strain[r].par_iter_mut().zip(filled[lo..lo + n].par_iter()).enumerate().with_min_len(PAR_MIN).for_each(
        |(i, (s, &f))| {
            if f {
                // SAFETY: `lo + i` is an active element slot and `mean` covers every node (asserted above).
                let (nodes, _) = unsafe { mesh.element_unchecked(lo + i) };
                // SAFETY: the nodes of an element of `mesh`, which `mean` covers (asserted above).
                let m = |j: usize| unsafe { *mean.get_unchecked(nodes[j]) };
                let mut acc = m(0);
                for j in 1..=D {
                    acc += m(j);
                }
                *s = w_mean * acc + w_own * *s;
            }
        },
    );
}

/// The elements of `block` marked in `marked` lie in the returned span: it is
/// `block` without the unmarked slots at its ends.
fn ends(marked: &[bool], block: std::ops::Range<usize>) -> Span {
    let m = &marked[block.clone()];
    let mut s = Span::EMPTY;
    if let (Some(first), Some(last)) = (m.iter().position(|&x| x), m.iter().rposition(|&x| x)) {
        s.cover(block.start + first, block.start + last);
    }
    s
}

/// The per-element part of the density update, computed once per element
/// instead of once per point: the factor `1 / (1 + Δε_vol)` and, with
/// pressure smoothing, the new density the points of a filled element share
/// (the element's mean density, compressed, clamped at cavitation).
pub fn element_densities(water: &Water, smooth_pressure: bool, elems: &mut Elements) {
    let r = elems.active.range();
    let (strain, mass, volume, filled) =
        (&elems.strain[r.clone()], &elems.mass[r.clone()], &elems.volume[r.clone()], &elems.filled[r.clone()]);
    let sums = strain.par_iter().zip(filled).zip(mass).zip(volume);
    elems.compression[r.clone()]
        .par_iter_mut()
        .zip(elems.smoothed_density[r].par_iter_mut())
        .zip(sums)
        .with_min_len(PAR_MIN)
        .for_each(|((f, rho), (((&s, &filled), &m), &v))| {
            *f = 1.0 / (1.0 + s);
            if smooth_pressure && filled {
                *rho = water.compress(m / v, *f);
            }
        });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::mesh::CellKind;

    /// The structured divergence and the smoothing agree with the gradient
    /// vectors and a plain per-node average, for every simplex type.
    fn check_against_dense<const D: usize>() {
        let mut mesh = GridMesh::<D>::new(0.1, [0; D], [3; D]);
        for c in 0..mesh.cell_count() {
            mesh.set_kind(c, CellKind::Domain);
        }
        let (n, nn, ve) = (mesh.element_slots(), mesh.node_count(), mesh.element_volume());
        let mut seed = 11u64;
        let mut noise = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 52) as f64 - 1.0
        };
        let mut elems = Elements::new(n);
        for e in 0..n {
            let r = noise();
            elems.volume[e] = if r < -0.6 { 0.0 } else { ve * (0.5 + 0.5 * r.abs()) };
            elems.filled[e] = elems.volume[e] > 0.0 && r > 0.0;
        }
        let vel: Vec<Vector<D>> = (0..nn).map(|_| Vector::<D>::from_fn(|_, _| noise())).collect();
        let dt = 1e-3;
        let raw: Vec<f64> = (0..n)
            .map(|e| {
                if elems.volume[e] <= 0.0 {
                    return 0.0;
                }
                let (nodes, grads) = (mesh.element_nodes(e), mesh.element_grads(e));
                (0..=D).map(|j| vel[nodes[j]].dot(&grads[j])).sum::<f64>() * dt
            })
            .collect();
        let mut scratch = SmoothingScratch::new(nn);
        strain_increments(&mesh, &vel, dt, None, &[], &mut elems, &mut scratch);
        let tol = 1e-12 * raw.iter().fold(0.0f64, |m, s| m.max(s.abs()));
        for e in 0..n {
            assert!((elems.strain[e] - raw[e]).abs() <= tol, "element {e}: {} vs {}", elems.strain[e], raw[e]);
        }
        // The smoothing, once on the uncut mesh and once with some elements cut
        // (open shares φ in (0, 1)): node means weighted by φ V_e.
        let cut: Vec<f64> =
            (0..n).map(|_| noise()).map(|r| if r > 0.3 { 0.05 + 0.9 * (r - 0.3) / 0.7 } else { 1.0 }).collect();
        for open in [&[][..], &cut[..]] {
            let phi = |e: usize| if open.is_empty() { 1.0 } else { open[e] };
            let beta = 0.7;
            let (mut sum, mut weight) = (vec![0.0; nn], vec![0.0; nn]);
            for e in (0..n).filter(|&e| elems.filled[e]) {
                for &nd in &mesh.element_nodes(e)[..=D] {
                    sum[nd] += phi(e) * ve * raw[e];
                    weight[nd] += phi(e) * ve;
                }
            }
            strain_increments(&mesh, &vel, dt, Some(beta), open, &mut elems, &mut scratch);
            for e in 0..n {
                let want = if elems.filled[e] {
                    let nodes = mesh.element_nodes(e);
                    let mean: f64 = nodes[..=D].iter().map(|&nd| sum[nd] / weight[nd]).sum::<f64>() / (D as f64 + 1.0);
                    beta * mean + (1.0 - beta) * raw[e]
                } else {
                    raw[e]
                };
                assert!((elems.strain[e] - want).abs() <= tol, "element {e}: {} vs {want}", elems.strain[e]);
            }
        }
    }

    #[test]
    fn structured_divergence_and_smoothing_match_the_dense_ones() {
        check_against_dense::<2>();
        check_against_dense::<3>();
    }

    #[test]
    fn smoothing_keeps_uniform_compression_and_spreads_a_spike() {
        let mut mesh = GridMesh::<2>::new(1.0, [0, 0], [6, 6]);
        for c in 0..mesh.cell_count() {
            mesh.set_kind(c, CellKind::Domain);
        }
        let n_el = mesh.element_slots();
        let ve = mesh.element_volume();
        let mut elems = Elements::new(n_el);
        elems.volume.fill(ve);
        elems.filled.fill(true);
        // Uniform compression v = −0.01 x: Δε = −0.02 Δt everywhere, smoothing keeps it.
        let vel: Vec<Vector<2>> = (0..mesh.node_count()).map(|n| mesh.node_position(n) * -0.01).collect();
        let mut scratch = SmoothingScratch::new(mesh.node_count());
        strain_increments(&mesh, &vel, 1.0, Some(1.0), &[], &mut elems, &mut scratch);
        assert!(elems.strain.iter().all(|s| (s + 0.02).abs() < 1e-12));
        // A single moving node: the raw strain is concentrated, the smoothed one spread.
        let mut vel = vec![Vector::<2>::zeros(); mesh.node_count()];
        vel[mesh.node_index([3, 3])] = Vector::<2>::new(1.0, 0.0);
        strain_increments(&mesh, &vel, 1.0, None, &[], &mut elems, &mut scratch);
        let raw_total: f64 = elems.strain.iter().sum();
        let raw_max = elems.strain.iter().fold(0.0f64, |a, b| a.max(b.abs()));
        strain_increments(&mesh, &vel, 1.0, Some(1.0), &[], &mut elems, &mut scratch);
        let smooth_total: f64 = elems.strain.iter().sum();
        let smooth_max = elems.strain.iter().fold(0.0f64, |a, b| a.max(b.abs()));
        assert!(smooth_max < raw_max);
        assert!((smooth_total - raw_total).abs() < 1e-9, "volume change is kept");
    }
}
