//! Force-pressure smoothing (`integration.force_smoothing`, off by default):
//! the pressure a filled element's internal force uses, blended towards the
//! mean of its neighbours'.
//!
//! Linear simplices carry one pressure per element, and the pressures of
//! neighbouring elements scatter: the points' densities follow their own
//! elements' strain, so the noise that points crossing element borders and
//! the one-sided density rules (cavitation, the free surface) leave behind
//! stays in the field. The force feels all of it. Here the force of a filled
//! element takes `(1 − γ) φ_e + γ φ̄_e`, with `φ = p − ρ0 g·x` the piezometric
//! pressure at the element's centroid and `φ̄_e` the mean over its nodes of
//! the filled elements' `φ` around each. At rest `φ` is uniform, so water at
//! rest is left as it is, next to walls and the surface too, where a
//! node sees elements on one side only. The densities, so the points'
//! volumes, are not touched: unlike a smoothing of the densities, this
//! cannot move volume from where the points are.
//!
//! Elements a solid cuts keep their own pressure and feed no node mean, as
//! partly filled ones do. With γ = 1 the mode that alternates between the
//! elements around a node would average out at every node and meet no
//! force, so the weight stays below 1 (the strain smoothing's β = 1 shows
//! the same, docs/METHOD.md "One step").

use rayon::prelude::*;

use crate::core::fields::{Elements, Span, PAR_MIN};
use crate::core::mesh::{simplices_per_cell, GridMesh, Vector};
use crate::core::node_means::NodeMeans;
use crate::core::water::Water;

/// The smoothed pressures and the buffers that compute them; sized on the
/// first step that uses them, nothing allocated per step after it.
#[derive(Debug, Clone, Default)]
pub struct ForcePressure {
    /// Per element slot, the pressure its force uses (Pa); meaningful for
    /// the active filled elements (the others use their own).
    pub pressure: Vec<f64>,
    /// The node means of the filled elements' `φ` around each node.
    means: NodeMeans,
    /// Per element slot, the piezometric shift `−ρ0 g·x` at its centroid
    /// (the grid does not move: computed once).
    shift: Vec<f64>,
}

/// Whether element `e`'s pressure takes part in the smoothing: filled,
/// holding points, and not cut by a solid (`open` is empty without solids).
#[inline]
fn smoothed(elems: &Elements, open: &[f64], e: usize) -> bool {
    elems.filled[e] && elems.volume[e] > 0.0 && (open.is_empty() || open[e] >= 1.0)
}

/// Sets `out.pressure` for the active elements: the pressure of each one's
/// mean density, blended with weight `gamma` towards the node means of the
/// filled elements' piezometric pressure where [`smoothed`] holds. `open`
/// holds the open shares of the element slots where solids cut the mesh
/// (empty without solids).
pub fn smooth_force_pressures<const D: usize>(
    mesh: &GridMesh<D>,
    water: &Water,
    gravity: &Vector<D>,
    open: &[f64],
    elems: &Elements,
    gamma: f64,
    out: &mut ForcePressure,
) {
    let ns = simplices_per_cell(D);
    let ne = mesh.element_slots();
    assert!(elems.volume.len() >= ne && elems.filled.len() >= ne && elems.mass.len() >= ne);
    assert!(open.is_empty() || open.len() >= ne);
    out.pressure.resize(ne, 0.0);
    out.means.size_for(mesh.node_count());
    if out.shift.len() != ne {
        let centroids: Vec<Vector<D>> = (0..ns)
            .map(|s| mesh.local_vertices(s)[..=D].iter().sum::<Vector<D>>() * (mesh.h / (D as f64 + 1.0)))
            .collect();
        out.shift = (0..ne).map(|e| -water.rho0 * gravity.dot(&(mesh.cell_min(e / ns) + centroids[e % ns]))).collect();
    }
    let r = elems.active.range();
    let lo = r.start;
    let shift = &out.shift;
    // Each element's own pressure, its piezometric one scattered to its nodes.
    out.means.scatter(lo, &mut out.pressure[r.clone()], |first, block, b| {
        let sums = b.sums_mut();
        let mut touched = Span::EMPTY;
        for (e, p) in (first..).zip(block.iter_mut()) {
            if elems.volume[e] <= 0.0 {
                continue;
            }
            *p = water.pressure(elems.mass[e] / elems.volume[e]);
            if smoothed(elems, open, e) {
                let phi = *p + shift[e];
                for &n in &mesh.element_nodes(e)[..=D] {
                    sums[n][0] += phi;
                    sums[n][1] += 1.0;
                }
                touched.cover(e, e);
            }
        }
        Span::nodes_of(touched, mesh)
    });
    let mean = out.means.means();
    let w_mean = gamma / (D as f64 + 1.0);
    out.pressure[r].par_iter_mut().enumerate().with_min_len(PAR_MIN).for_each(|(i, p)| {
        let e = lo + i;
        if smoothed(elems, open, e) {
            let node_mean: f64 = mesh.element_nodes(e)[..=D].iter().map(|&n| mean[n]).sum();
            let s = shift[e];
            *p = (1.0 - gamma) * (*p + s) + w_mean * node_mean - s;
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::mesh::CellKind;

    /// A `cells`² grid of cell 0.1 m whose every element is filled, with the
    /// element densities `rho(e)` (mass over a unit volume).
    fn filled_grid(cells: usize, rho: impl Fn(&GridMesh<2>, usize) -> f64) -> (GridMesh<2>, Elements) {
        let mut mesh = GridMesh::<2>::new(0.1, [0, 0], [cells, cells]);
        for c in 0..mesh.cell_count() {
            mesh.set_kind(c, CellKind::Domain);
        }
        let ne = mesh.element_slots();
        let mut elems = Elements::new(ne);
        for e in 0..ne {
            elems.volume[e] = 1.0;
            elems.mass[e] = rho(&mesh, e);
            elems.filled[e] = true;
        }
        let mut active = Span::EMPTY;
        active.cover(0, ne - 1);
        elems.active = active;
        (mesh, elems)
    }

    /// Inviscid water, no cavitation limit to meet here.
    fn water() -> Water {
        Water::new(1000.0, 2e6, 0.0, 0.0)
    }

    /// A 4 × 4 grid of still water without gravity, one element of which
    /// (returned last) is compressed to 1001 kg/m³.
    fn spike_grid() -> (GridMesh<2>, Elements, usize) {
        let spike = 2 * (1 + 4);
        let (mesh, elems) = filled_grid(4, |_, e| if e == spike { 1001.0 } else { 1000.0 });
        (mesh, elems, spike)
    }

    /// The centroid of element `e`, from its nodes.
    fn centroid(mesh: &GridMesh<2>, e: usize) -> Vector<2> {
        mesh.element_nodes(e)[..3].iter().map(|&n| mesh.node_position(n)).sum::<Vector<2>>() / 3.0
    }

    /// Hydrostatic water (the pressure linear in the height, gravity's
    /// slope) keeps every element's pressure, at the edges of the filled
    /// block too, where a node sees elements on one side only.
    #[test]
    fn water_at_rest_keeps_its_pressures() {
        let water = water();
        let g = Vector::<2>::new(0.0, -9.81);
        let (mesh, elems) =
            filled_grid(4, |m, e| water.density_for(1000.0 * 9.81 * (0.5 - centroid(m, e)[1])).max(1000.0));
        let mut fp = ForcePressure::default();
        smooth_force_pressures(&mesh, &water, &g, &[], &elems, 0.5, &mut fp);
        for e in 0..mesh.element_slots() {
            let p = water.pressure(elems.mass[e]);
            assert!(
                (fp.pressure[e] - p).abs() < 1e-7 * p.abs().max(1.0),
                "element {e}: {} against {p}",
                fp.pressure[e]
            );
        }
    }

    /// One element's excess pressure is spread: it keeps `1 − γ` of it plus
    /// its share of the node means, and its neighbours take some.
    #[test]
    fn a_pressure_spike_is_spread_over_its_neighbours() {
        let (water, g) = (water(), Vector::<2>::zeros());
        let (mesh, elems, spike) = spike_grid();
        let dp = water.pressure(1001.0);
        let mut fp = ForcePressure::default();
        for gamma in [0.0, 0.5] {
            smooth_force_pressures(&mesh, &water, &g, &[], &elems, gamma, &mut fp);
            // Its three nodes each average it with the five other elements around them (interior nodes).
            let expected = (1.0 - gamma) * dp + gamma * dp / 6.0;
            assert!(
                (fp.pressure[spike] - expected).abs() < 1e-9 * dp,
                "γ {gamma}: {} against {expected}",
                fp.pressure[spike]
            );
            let spread: f64 = (0..mesh.element_slots()).filter(|&e| e != spike).map(|e| fp.pressure[e]).sum();
            assert!((spread > 0.0) == (gamma > 0.0), "γ {gamma}: the neighbours took {spread}");
        }
    }

    /// Each call starts afresh: the buffers kept from a step with other
    /// pressures give the same result as new ones, at every element.
    #[test]
    fn a_step_keeps_nothing_of_the_last() {
        let water = water();
        let g = Vector::<2>::new(0.0, -9.81);
        let (mesh, before) = filled_grid(4, |_, e| 1000.0 + 0.01 * (e % 7) as f64);
        let (_, now) = filled_grid(4, |_, e| 1000.5 + 0.02 * (e % 5) as f64);
        let mut kept = ForcePressure::default();
        smooth_force_pressures(&mesh, &water, &g, &[], &before, 0.5, &mut kept);
        smooth_force_pressures(&mesh, &water, &g, &[], &now, 0.5, &mut kept);
        let mut fresh = ForcePressure::default();
        smooth_force_pressures(&mesh, &water, &g, &[], &now, 0.5, &mut fresh);
        assert_eq!(kept.pressure, fresh.pressure);
    }

    /// On several threads the result is the plain serial rule's: each
    /// smoothed element blends its own `φ` with the mean of its nodes' means
    /// of the smoothed elements' `φ`, with empty, partly filled and cut
    /// elements among them.
    #[test]
    fn threads_match_the_plain_rule() {
        let water = water();
        let g = Vector::<2>::new(0.0, -9.81);
        let (mesh, mut elems) = filled_grid(6, |_, e| 1000.0 + 0.37 * ((e * 7919) % 13) as f64);
        let ne = mesh.element_slots();
        for e in 0..ne {
            elems.volume[e] = if e % 11 == 3 { 0.0 } else { 1.0 };
            elems.filled[e] = e % 7 != 2;
        }
        let open: Vec<f64> = (0..ne).map(|e| if e % 9 == 4 { 0.6 } else { 1.0 }).collect();
        let gamma = 0.4;
        let phi = |e: usize| water.pressure(elems.mass[e] / elems.volume[e]) - 1000.0 * g.dot(&centroid(&mesh, e));
        let smoothed = |e: usize| elems.filled[e] && elems.volume[e] > 0.0 && open[e] >= 1.0;
        let node_mean = |n: usize| {
            let around: Vec<usize> =
                (0..ne).filter(|&e| smoothed(e) && mesh.element_nodes(e)[..3].contains(&n)).collect();
            around.iter().map(|&e| phi(e)).sum::<f64>() / around.len() as f64
        };
        let pool = rayon::ThreadPoolBuilder::new().num_threads(3).build().unwrap();
        let mut fp = ForcePressure::default();
        pool.install(|| smooth_force_pressures(&mesh, &water, &g, &open, &elems, gamma, &mut fp));
        for e in (0..ne).filter(|&e| elems.volume[e] > 0.0) {
            let own = water.pressure(elems.mass[e] / elems.volume[e]);
            let want = if smoothed(e) {
                let mean = mesh.element_nodes(e)[..3].iter().map(|&n| node_mean(n)).sum::<f64>() / 3.0;
                (1.0 - gamma) * phi(e) + gamma * mean - (phi(e) - own)
            } else {
                own
            };
            assert!(
                (fp.pressure[e] - want).abs() < 1e-9 * want.abs().max(1.0),
                "element {e}: {} against {want}",
                fp.pressure[e]
            );
        }
    }

    /// Elements a solid cuts keep their own pressure and feed no mean.
    #[test]
    fn cut_elements_keep_their_own_pressure() {
        let (water, g) = (water(), Vector::<2>::zeros());
        let (mesh, elems, spike) = spike_grid();
        let mut open = vec![1.0; mesh.element_slots()];
        open[spike] = 0.5;
        let mut fp = ForcePressure::default();
        smooth_force_pressures(&mesh, &water, &g, &open, &elems, 0.5, &mut fp);
        assert_eq!(fp.pressure[spike], water.pressure(1001.0));
        assert!((0..mesh.element_slots()).filter(|&e| e != spike).all(|e| fp.pressure[e].abs() < 1e-9));
    }
}
