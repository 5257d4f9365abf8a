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

use crate::integration::velocity_gradient;
use crate::mesh::{GridMesh, Vector};
use crate::transfer::Elements;

/// Node-sized scratch for the smoothing average.
#[derive(Debug, Clone)]
pub struct SmoothingScratch {
    sum: Vec<f64>,
    weight: Vec<f64>,
}

impl SmoothingScratch {
    /// Scratch for `nodes` nodes.
    pub fn new(nodes: usize) -> Self {
        SmoothingScratch { sum: vec![0.0; nodes], weight: vec![0.0; nodes] }
    }
}

/// Computes `Δε_vol = Δt ∇·v` for every element holding points and, when
/// `smooth` holds a weight β, replaces the values of filled elements by
/// β × smoothed + (1 − β) × own.
pub fn strain_increments<const D: usize>(
    mesh: &GridMesh<D>,
    velocity: &[Vector<D>],
    dt: f64,
    smooth: Option<f64>,
    elems: &mut Elements,
    scratch: &mut SmoothingScratch,
) {
    let volume = &elems.volume;
    elems.strain.par_iter_mut().enumerate().with_min_len(4096).for_each(|(e, s)| {
        *s = if volume[e] > 0.0 { velocity_gradient(mesh, e, velocity).trace() * dt } else { 0.0 };
    });
    let Some(beta) = smooth else { return };
    scratch.sum.fill(0.0);
    scratch.weight.fill(0.0);
    // Every element has the same volume on this mesh, so the volume weights are
    // equal; they are kept explicit for an unstructured mesh.
    let ve = mesh.element_volume();
    for e in 0..elems.volume.len() {
        if !elems.filled[e] {
            continue;
        }
        for &n in &mesh.element_nodes(e)[..=D] {
            scratch.sum[n] += ve * elems.strain[e];
            scratch.weight[n] += ve;
        }
    }
    let (sum, weight) = (&scratch.sum, &scratch.weight);
    let filled = &elems.filled;
    elems.strain.par_iter_mut().enumerate().with_min_len(4096).for_each(|(e, s)| {
        if !filled[e] {
            return;
        }
        let nodes = mesh.element_nodes(e);
        let mut acc = 0.0;
        for &n in &nodes[..=D] {
            acc += sum[n] / weight[n];
        }
        *s = beta * acc / (D as f64 + 1.0) + (1.0 - beta) * *s;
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
