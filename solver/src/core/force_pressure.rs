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

use crate::core::fields::{Elements, Span};
use crate::core::mesh::{simplices_per_cell, GridMesh, Vector};
use crate::core::water::Water;

/// The smoothed pressures and the buffers that compute them; sized once,
/// nothing allocated per step.
#[derive(Debug, Clone, Default)]
pub struct ForcePressure {
    /// Per element slot, the pressure its force uses (Pa); meaningful for
    /// the active filled elements (the others use their own).
    pub pressure: Vec<f64>,
    /// Per node, `[Σ φ, count]` over the filled elements around it.
    sums: Vec<[f64; 2]>,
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
    let (nn, ne) = (mesh.node_count(), mesh.element_slots());
    out.pressure.resize(ne, 0.0);
    out.sums.resize(nn, [0.0; 2]);
    if out.shift.len() != ne {
        let centroids: Vec<Vector<D>> = (0..ns)
            .map(|s| mesh.local_vertices(s)[..=D].iter().sum::<Vector<D>>() * (mesh.h / (D as f64 + 1.0)))
            .collect();
        out.shift = (0..ne).map(|e| -water.rho0 * gravity.dot(&(mesh.cell_min(e / ns) + centroids[e % ns]))).collect();
    }
    let r = elems.active.range();
    let shift = &out.shift;
    // Only the nodes of active elements are read: clear them.
    out.sums[Span::nodes_of(elems.active, mesh).range()].fill([0.0; 2]);
    for e in r.clone() {
        if elems.volume[e] <= 0.0 {
            continue;
        }
        out.pressure[e] = water.pressure(elems.mass[e] / elems.volume[e]);
        if smoothed(elems, open, e) {
            let phi = out.pressure[e] + shift[e];
            for &n in &mesh.element_nodes(e)[..=D] {
                out.sums[n][0] += phi;
                out.sums[n][1] += 1.0;
            }
        }
    }
    for e in r {
        if !smoothed(elems, open, e) {
            continue;
        }
        let nodes = mesh.element_nodes(e);
        let mean = nodes[..=D].iter().map(|&n| out.sums[n][0] / out.sums[n][1]).sum::<f64>() / (D as f64 + 1.0);
        let s = shift[e];
        let own = out.pressure[e] + s;
        out.pressure[e] = (1.0 - gamma) * own + gamma * mean - s;
    }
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

    /// The centroid of element `e`, from its nodes.
    fn centroid(mesh: &GridMesh<2>, e: usize) -> Vector<2> {
        mesh.element_nodes(e)[..3].iter().map(|&n| mesh.node_position(n)).sum::<Vector<2>>() / 3.0
    }

    /// Hydrostatic water (the pressure linear in the height, gravity's
    /// slope) keeps every element's pressure, at the edges of the filled
    /// block too, where a node sees elements on one side only.
    #[test]
    fn water_at_rest_keeps_its_pressures() {
        let water = Water::new(1000.0, 2e6, 0.0, 0.0);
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
        let water = Water::new(1000.0, 2e6, 0.0, 0.0);
        let g = Vector::<2>::zeros();
        let spike = 2 * (1 + 4);
        let (mesh, elems) = filled_grid(4, |_, e| if e == spike { 1001.0 } else { 1000.0 });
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
        let water = Water::new(1000.0, 2e6, 0.0, 0.0);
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

    /// Elements a solid cuts keep their own pressure and feed no mean.
    #[test]
    fn cut_elements_keep_their_own_pressure() {
        let water = Water::new(1000.0, 2e6, 0.0, 0.0);
        let g = Vector::<2>::zeros();
        let spike = 2 * (1 + 4);
        let (mesh, elems) = filled_grid(4, |_, e| if e == spike { 1001.0 } else { 1000.0 });
        let mut open = vec![1.0; mesh.element_slots()];
        open[spike] = 0.5;
        let mut fp = ForcePressure::default();
        smooth_force_pressures(&mesh, &water, &g, &open, &elems, 0.5, &mut fp);
        assert_eq!(fp.pressure[spike], water.pressure(1001.0));
        assert!((0..mesh.element_slots()).filter(|&e| e != spike).all(|e| fp.pressure[e].abs() < 1e-9));
    }
}
