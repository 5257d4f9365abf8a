//! Volumetric strain increment per element and its smoothing (step 6).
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

use crate::mesh::{GridMesh, Vector};
use crate::transfer::{zero_outside, Elements, Span, PAR_MIN};

/// Node-sized scratch for the smoothing average: the node means, and one
/// pair of scatter buffers per thread (zero outside their spans).
#[derive(Debug, Clone)]
pub struct SmoothingScratch {
    sum: Vec<f64>,
    /// Nodes of `sum` written last step.
    summed: Span,
    threads: Vec<NodeSums>,
    /// Element slots of `strain` written last step.
    strained: Span,
}

/// One thread's Σ V_e Δε_e and Σ V_e per node.
#[derive(Debug, Clone)]
struct NodeSums {
    sum: Vec<f64>,
    weight: Vec<f64>,
    nodes: Span,
}

impl SmoothingScratch {
    /// Scratch for `nodes` nodes, one buffer pair per thread of the current pool.
    pub fn new(nodes: usize) -> Self {
        let threads = rayon::current_num_threads().max(1);
        SmoothingScratch {
            sum: vec![0.0; nodes],
            summed: Span::EMPTY,
            threads: (0..threads)
                .map(|_| NodeSums { sum: vec![0.0; nodes], weight: vec![0.0; nodes], nodes: Span::EMPTY })
                .collect(),
            strained: Span::EMPTY,
        }
    }
}

/// Computes `Δε_vol = Δt ∇·v` for every element holding points and, when
/// `smooth` holds a weight β, replaces the values of filled elements by
/// β × smoothed + (1 − β) × own. Only the active element slots
/// ([`Elements::active`]) are visited; `strain` is zero outside them.
///
/// Three passes: element values (scattering the filled ones to their nodes
/// on the way), node means, and the smoothed element values.
pub fn strain_increments<const D: usize>(
    mesh: &GridMesh<D>,
    velocity: &[Vector<D>],
    dt: f64,
    smooth: Option<f64>,
    elems: &mut Elements,
    scratch: &mut SmoothingScratch,
) {
    let active = elems.active;
    let r = active.range();
    let (lo, n) = (r.start, r.len());
    zero_outside(&mut elems.strain, scratch.strained, active, 0.0);
    scratch.strained = active;
    assert!(velocity.len() >= mesh.node_count() && elems.volume.len() >= mesh.element_slots());
    let k = scratch.threads.len();
    let size = n.div_ceil(k).max(1);
    // Every element has the same volume on this mesh, so the volume weights are
    // equal; they are kept explicit for an unstructured mesh.
    let ve = mesh.element_volume();
    let (volume, filled) = (&elems.volume, &elems.filled);
    // Buffers that get no chunk (fewer elements than threads) must not keep last step's sums.
    for b in scratch.threads.iter_mut().skip(n.div_ceil(size)) {
        b.sum[b.nodes.range()].fill(0.0);
        b.weight[b.nodes.range()].fill(0.0);
        b.nodes = Span::EMPTY;
    }
    elems.strain[r.clone()].par_chunks_mut(size).zip(scratch.threads.par_iter_mut()).enumerate().for_each(
        |(t, (strain, b))| {
            b.sum[b.nodes.range()].fill(0.0);
            b.weight[b.nodes.range()].fill(0.0);
            let mut touched = Span::EMPTY;
            let (sum, weight) = (&mut b.sum[..], &mut b.weight[..]);
            for (i, s) in strain.iter_mut().enumerate() {
                let e = lo + t * size + i;
                if volume[e] <= 0.0 {
                    *s = 0.0;
                    continue;
                }
                // SAFETY: `e` is an active element slot of `mesh` and `velocity` covers its nodes (asserted above).
                let (nodes, _) = unsafe { mesh.element_unchecked(e) };
                let grads = mesh.element_grads(e);
                let mut div = 0.0;
                for j in 0..=D {
                    // SAFETY: as above.
                    div += unsafe { velocity.get_unchecked(nodes[j]) }.dot(&grads[j]);
                }
                *s = div * dt;
                if smooth.is_some() && filled[e] {
                    for &nd in &nodes[..=D] {
                        sum[nd] += ve * *s;
                        weight[nd] += ve;
                    }
                    touched.cover(e, e);
                }
            }
            b.nodes = Span::nodes_of(touched, mesh);
        },
    );
    let Some(beta) = smooth else { return };
    node_means(scratch);
    let mean = &scratch.sum;
    let inv = 1.0 / (D as f64 + 1.0);
    elems.strain[r].par_iter_mut().zip(filled[lo..lo + n].par_iter()).enumerate().with_min_len(PAR_MIN).for_each(
        |(i, (s, &f))| {
            if f {
                let nodes = mesh.element_nodes(lo + i);
                let acc: f64 = nodes[..=D].iter().map(|&nd| mean[nd]).sum();
                *s = beta * acc * inv + (1.0 - beta) * *s;
            }
        },
    );
}

/// Sums the threads' node buffers and leaves in `scratch.sum` the
/// volume-weighted mean of the filled elements' values at each node they
/// touch (zero elsewhere).
fn node_means(scratch: &mut SmoothingScratch) {
    let span = scratch.threads.iter().fold(Span::EMPTY, |s, b| s.union(b.nodes));
    zero_outside(&mut scratch.sum, scratch.summed, span, 0.0);
    scratch.summed = span;
    let r = span.range();
    let lo = r.start;
    let threads = &scratch.threads;
    scratch.sum[r].par_iter_mut().enumerate().with_min_len(PAR_MIN).for_each(|(i, m)| {
        let i = lo + i;
        let (mut a, mut w) = (0.0, 0.0);
        for b in threads {
            a += b.sum[i];
            w += b.weight[i];
        }
        *m = if w > 0.0 { a / w } else { 0.0 };
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::CellKind;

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
        strain_increments(&mesh, &vel, 1.0, Some(1.0), &mut elems, &mut scratch);
        assert!(elems.strain.iter().all(|s| (s + 0.02).abs() < 1e-12));
        // A single moving node: the raw strain is concentrated, the smoothed one spread.
        let mut vel = vec![Vector::<2>::zeros(); mesh.node_count()];
        vel[mesh.node_index([3, 3])] = Vector::<2>::new(1.0, 0.0);
        strain_increments(&mesh, &vel, 1.0, None, &mut elems, &mut scratch);
        let raw_total: f64 = elems.strain.iter().sum();
        let raw_max = elems.strain.iter().fold(0.0f64, |a, b| a.max(b.abs()));
        strain_increments(&mesh, &vel, 1.0, Some(1.0), &mut elems, &mut scratch);
        let smooth_total: f64 = elems.strain.iter().sum();
        let smooth_max = elems.strain.iter().fold(0.0f64, |a, b| a.max(b.abs()));
        assert!(smooth_max < raw_max);
        assert!((smooth_total - raw_total).abs() < 1e-9, "volume change is kept");
    }
}
