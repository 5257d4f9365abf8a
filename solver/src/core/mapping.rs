//! The mapping stage: point mass, momentum and volume to the nodes with the
//! linear shape functions, and point volume, mass and consistent mass summed
//! per element.
//!
//! The point pass ([`crate::core::point_pass`]) maps the points it moves, so
//! the mapping of most steps is only [`reduce_mapping`], the sum of the
//! per-thread buffers (with the nodal velocities computed on the way).
//! [`map_to_grid`] maps from scratch (the first step, after points were
//! reordered) and [`map_new_points`] adds an inflow batch.
//!
//! Each thread scatters its contiguous chunk of points into its own buffer.
//! Points are kept sorted by cell ([`crate::core::particles::Particles::sort_by_cell`]),
//! so a chunk touches a compact band of nodes; each buffer records that band
//! ([`Span`]), and clearing and summing cost the band, not the whole grid.
//! Nothing here allocates once the buffers exist.

use rayon::prelude::*;

use crate::core::fields::{edges, zero_outside, Accum, ElemSum, Elements, Grid, NodeSum, Span, MAX_EDGES, PAR_MIN};
use crate::core::locations::{locate, Locations};
use crate::core::mesh::{GridMesh, Vector, MAX_NODES};
use crate::core::particles::Particles;
use crate::core::unchecked::{at_mut, covers};

/// Adds one point's mass, momentum and volume to the nodes of its element
/// and its volume, mass and consistent mass to the element sums.
///
/// # Safety
/// The nodes are below `node.len()` and `e` below `elem.len()`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn scatter_point<const D: usize>(
    node: &mut [NodeSum<D>],
    elem: &mut [ElemSum],
    nodes: &[usize; MAX_NODES],
    w: &[f64; MAX_NODES],
    e: usize,
    m: f64,
    vol: f64,
    mv: Vector<D>,
    elem_span: &mut Span,
) {
    for j in 0..=D {
        // SAFETY: the caller's contract.
        let (s, wj) = (unsafe { at_mut(node, nodes[j]) }, w[j]);
        s.mass += wj * m;
        s.volume += wj * vol;
        s.momentum += mv * wj;
    }
    elem_span.cover(e, e);
    // SAFETY: the caller's contract.
    let s = unsafe { at_mut(elem, e) };
    s.volume += vol;
    s.mass += m;
    let mut k = 0;
    for i in 0..D {
        let mwi = m * w[i];
        for j in i + 1..=D {
            s.edge[k] += mwi * w[j];
            k += 1;
        }
    }
}

/// The mapping from scratch: locates every point, keeps its location, and
/// maps it into the scatter buffers (cleared first). Needed at the start and
/// after points were reordered; otherwise the point pass has done this.
/// [`reduce_mapping`] then sums the buffers.
pub fn map_to_grid<const D: usize>(
    mesh: &GridMesh<D>,
    parts: &Particles<D>,
    locs: &mut Locations,
    acc: &mut [Accum<D>],
) {
    let n = parts.len();
    locs.reset(n, mesh.element_slots());
    let k = acc.len();
    let size = n.div_ceil(k.max(1)).max(1);
    for a in acc.iter_mut() {
        a.clear_mapping();
        covers(&a.node, mesh.node_count(), "node buffer");
        covers(&a.elem, mesh.element_slots(), "element buffer");
    }
    locs.elem.par_chunks_mut(size).zip(locs.weights.par_chunks_mut(size)).zip(acc.par_iter_mut()).enumerate().for_each(
        |(t, ((elem, weights), a))| {
            let mut elements = Span::EMPTY;
            let (node, esum) = (&mut a.node[..], &mut a.elem[..]);
            let r = t * size..t * size + elem.len();
            let points =
                parts.x[r.clone()].iter().zip(&parts.v[r.clone()]).zip(&parts.mass[r.clone()]).zip(&parts.density[r]);
            for ((le, lw), (((x, v), &m), &rho)) in elem.iter_mut().zip(weights.iter_mut()).zip(points) {
                let loc = locate(mesh, x);
                let vol = m / rho;
                // SAFETY: a location's nodes and element are ids of `mesh`, which the buffers cover.
                unsafe { scatter_point(node, esum, &loc.nodes, &loc.weights, loc.elem, m, vol, v * m, &mut elements) };
                *le = loc.elem as u32;
                *lw = loc.weights;
            }
            a.nodes = Span::nodes_of(elements, mesh);
            a.elems = elements;
        },
    );
}

/// Maps the points `first..` (just created by an inflow) into buffer `a` on
/// top of what it holds, and appends their locations: the rest of the
/// mapping stays valid, so new points cost their own mapping only.
pub fn map_new_points<const D: usize>(
    mesh: &GridMesh<D>,
    parts: &Particles<D>,
    first: usize,
    locs: &mut Locations,
    a: &mut Accum<D>,
) {
    locs.check(first, mesh);
    covers(&a.node, mesh.node_count(), "node buffer");
    covers(&a.elem, mesh.element_slots(), "element buffer");
    let mut elements = Span::EMPTY;
    for p in first..parts.len() {
        let loc = locate(mesh, &parts.x[p]);
        let (m, rho) = (parts.mass[p], parts.density[p]);
        let vol = m / rho;
        // SAFETY: a location's nodes and element are ids of `mesh`, which the buffer covers.
        unsafe {
            scatter_point(
                &mut a.node,
                &mut a.elem,
                &loc.nodes,
                &loc.weights,
                loc.elem,
                m,
                vol,
                parts.v[p] * m,
                &mut elements,
            )
        };
        locs.elem.push(loc.elem as u32);
        locs.weights.push(loc.weights);
    }
    a.nodes = a.nodes.union(Span::nodes_of(elements, mesh));
    a.elems = a.elems.union(elements);
}

/// The mapping's sums: adds the scatter buffers into the nodal mass, momentum
/// and volume and the element sums, records the active spans, and sets each
/// active node's velocity to `velocity(node, mass, momentum)` (the nodal
/// solve with its conditions, done in the same pass over the nodes).
/// Outside the active nodes every nodal field is zero: no point reads there.
pub fn reduce_mapping<const D: usize>(
    acc: &[Accum<D>],
    grid: &mut Grid<D>,
    elems: &mut Elements,
    velocity: impl Fn(usize, f64, &Vector<D>) -> Vector<D> + Sync,
) {
    let nodes = acc.iter().fold(Span::EMPTY, |s, a| s.union(a.nodes));
    let elements = acc.iter().fold(Span::EMPTY, |s, a| s.union(a.elems));
    let zero = Vector::<D>::zeros();
    zero_outside(&mut grid.mass, grid.active, nodes, 0.0);
    zero_outside(&mut grid.momentum, grid.active, nodes, zero);
    zero_outside(&mut grid.volume, grid.active, nodes, 0.0);
    zero_outside(&mut grid.velocity, grid.active, nodes, zero);
    zero_outside(&mut grid.accel, grid.active, nodes, zero);
    let r = nodes.range();
    let lo = r.start;
    let out = grid.mass[r.clone()]
        .par_iter_mut()
        .zip(grid.momentum[r.clone()].par_iter_mut())
        .zip(grid.volume[r.clone()].par_iter_mut())
        .zip(grid.velocity[r].par_iter_mut());
    out.enumerate().with_min_len(PAR_MIN).for_each(|(i, (((m, p), v), u))| {
        let n = lo + i;
        // A buffer is zero outside its span: only the ones covering `n` are read
        // (with sorted points, two buffers overlap on a seam only).
        let mut s = NodeSum::ZERO;
        for a in acc.iter().filter(|a| a.nodes.contains(n)) {
            let t = &a.node[n];
            s.mass += t.mass;
            s.momentum += t.momentum;
            s.volume += t.volume;
        }
        (*m, *p, *v) = (s.mass, s.momentum, s.volume);
        *u = velocity(n, s.mass, &s.momentum);
    });
    zero_outside(&mut elems.volume, elems.active, elements, 0.0);
    zero_outside(&mut elems.mass, elems.active, elements, 0.0);
    zero_outside(&mut elems.edge_mass, elems.active, elements, [0.0; MAX_EDGES]);
    let r = elements.range();
    let lo = r.start;
    let out = elems.volume[r.clone()]
        .par_iter_mut()
        .zip(elems.mass[r.clone()].par_iter_mut())
        .zip(elems.edge_mass[r].par_iter_mut());
    out.enumerate().with_min_len(PAR_MIN).for_each(|(i, ((v, m), em))| {
        let mut s = ElemSum::ZERO;
        for a in acc.iter().filter(|a| a.elems.contains(lo + i)) {
            let t = &a.elem[lo + i];
            s.volume += t.volume;
            s.mass += t.mass;
            for q in 0..edges(D) {
                s.edge[q] += t.edge[q];
            }
        }
        (*v, *m, *em) = (s.volume, s.mass, s.edge);
    });
    grid.active = nodes;
    elems.active = elements;
}
