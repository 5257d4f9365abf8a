//! Point ↔ grid transfers: the one pass over the points of a step, and
//! the sums around it.
//!
//! * [`move_points`] (steps 4–8, then step 1 of the next step):
//!   `v += Δt Σ N a`, `x += Δt Σ N v`, density from the (smoothed)
//!   volumetric strain increment of the element, free-surface and cavitation
//!   rules, where each point ends up; then, at the new position, point mass,
//!   momentum and volume to the nodes with the linear shape functions, and
//!   point volume, mass and consistent mass summed per element for the next
//!   step. Fusing the two saves a pass over the points and a location.
//! * [`map_to_grid`] (step 1 from scratch): the same mapping, for the first
//!   step and after points were added or reordered.
//! * [`remap_momentum`] (steps 4–5 on the nodes): the momentum the points
//!   map back after their velocity update, from their consistent mass
//!   matrix, so that the nodal velocities that move the points come from it
//!   (modified update-stress-last) without a second pass over the points.
//!
//! The point pass splits the points into as many contiguous chunks as there
//! are accumulation buffers (one per thread) and scatters into its own
//! buffer; [`reduce_mapping`] then sums the buffers. Points are kept sorted
//! by cell ([`crate::particles::Particles::sort_by_cell`]), so a chunk
//! touches a compact band of nodes; each buffer records that band
//! ([`Span`]), and clearing and summing cost the band, not the whole grid.
//! A point is located once per step, where the position pass leaves it, and
//! the location is kept ([`Locations`]) for the next position pass.
//! Nothing here allocates once the buffers exist.

use rayon::prelude::*;

use crate::constitutive::Water;
use crate::mesh::{CellKind, GridMesh, Location, Vector, MAX_NODES};
use crate::particles::{permute, Particles};

/// Items per parallel task in the node and element loops: a loop of fewer
/// than twice this many runs on one thread. Small enough that the free
/// overfall's grid (about 1500 active nodes, 2700 element slots) is split
/// between two threads; a task then still does tens of microseconds of work.
pub const PAR_MIN: usize = 1024;

/// A half-open index range `lo..hi` of a buffer that has been written; it
/// grows to cover every write, so a buffer that is zero outside its span can be
/// cleared and summed over the span alone.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Span {
    /// First index written.
    pub lo: usize,
    /// One past the last index written.
    pub hi: usize,
}

impl Span {
    /// Nothing written.
    pub const EMPTY: Span = Span { lo: usize::MAX, hi: 0 };

    /// All of `0..n`.
    #[inline]
    pub fn full(n: usize) -> Self {
        Span { lo: 0, hi: n }
    }
    /// Grows the span to cover `lo..=hi`.
    #[inline]
    pub fn cover(&mut self, lo: usize, hi: usize) {
        self.lo = self.lo.min(lo);
        self.hi = self.hi.max(hi + 1);
    }
    /// The smallest span covering both.
    #[inline]
    pub fn union(self, other: Span) -> Span {
        Span { lo: self.lo.min(other.lo), hi: self.hi.max(other.hi) }
    }
    /// The nodes of the elements in `elems` (see [`GridMesh::node_range_of_elements`]).
    #[inline]
    pub fn nodes_of<const D: usize>(elems: Span, mesh: &GridMesh<D>) -> Span {
        if elems.lo < elems.hi {
            let (lo, hi) = mesh.node_range_of_elements(elems.lo, elems.hi - 1);
            Span { lo, hi: hi + 1 }
        } else {
            Span::EMPTY
        }
    }
    /// Whether `i` lies in the span.
    #[inline]
    pub fn contains(self, i: usize) -> bool {
        self.lo <= i && i < self.hi
    }
    /// The indices, empty for an empty span.
    #[inline]
    pub fn range(self) -> std::ops::Range<usize> {
        if self.lo < self.hi {
            self.lo..self.hi
        } else {
            0..0
        }
    }
}

/// What one thread's points mapped to one node, kept together so that a
/// point's scatter touches one place per node.
#[derive(Debug, Clone, Copy)]
pub(crate) struct NodeSum<const D: usize> {
    mass: f64,
    volume: f64,
    /// The mapped momentum.
    momentum: Vector<D>,
}

impl<const D: usize> NodeSum<D> {
    const ZERO: Self = NodeSum {
        mass: 0.0,
        volume: 0.0,
        momentum: Vector::<D>::from_array_storage(nalgebra::ArrayStorage([[0.0; D]; 1])),
    };
}

/// What one thread's points mapped to one element: Σ V, Σ m and the
/// off-diagonal consistent mass Σ m N_i N_j ([`Elements::edge_mass`]), in
/// one cache line. (Σ V p needs no sum of its own: the equation of state is
/// linear, so it is `K (Σ m / ρ0 − Σ V)`.)
#[derive(Debug, Clone, Copy)]
pub(crate) struct ElemSum {
    volume: f64,
    mass: f64,
    edge: [f64; MAX_EDGES],
}

impl ElemSum {
    const ZERO: Self = ElemSum { volume: 0.0, mass: 0.0, edge: [0.0; MAX_EDGES] };
}

/// One thread's scatter targets. Every buffer is zero outside the span
/// recorded for it, so clearing and summing cost the part of the grid the
/// thread's points touch, not the whole grid.
#[derive(Debug, Clone)]
pub struct Accum<const D: usize> {
    node: Vec<NodeSum<D>>,
    /// Nodes written in `node`.
    nodes: Span,
    elem: Vec<ElemSum>,
    /// Element slots written in `elem`.
    elems: Span,
    /// Internal force and momentum remap scatter target ([`crate::integration::internal_force`]).
    pub(crate) force: Vec<Vector<D>>,
    /// Nodes written in `force`.
    pub(crate) force_nodes: Span,
}

impl<const D: usize> Accum<D> {
    /// Buffers sized for `nodes` nodes and `elements` element slots.
    pub fn new(nodes: usize, elements: usize) -> Self {
        Accum {
            node: vec![NodeSum::ZERO; nodes],
            nodes: Span::EMPTY,
            elem: vec![ElemSum::ZERO; elements],
            elems: Span::EMPTY,
            force: vec![Vector::<D>::zeros(); nodes],
            force_nodes: Span::EMPTY,
        }
    }

    /// Zeroes the mapping buffers where they were written.
    fn clear_mapping(&mut self) {
        self.node[self.nodes.range()].fill(NodeSum::ZERO);
        self.elem[self.elems.range()].fill(ElemSum::ZERO);
        self.nodes = Span::EMPTY;
        self.elems = Span::EMPTY;
    }
}

/// Zeroes `v` over `before` where it lies outside `now`.
pub(crate) fn zero_outside<T: Copy>(v: &mut [T], before: Span, now: Span, zero: T) {
    let (b, r) = (before.range(), now.range());
    if r.is_empty() {
        v[b].fill(zero);
        return;
    }
    if b.start < r.start {
        v[b.start..b.end.min(r.start)].fill(zero);
    }
    if b.end > r.end {
        v[b.start.max(r.end)..b.end].fill(zero);
    }
}

/// Nodal fields of one step.
#[derive(Debug, Clone)]
pub struct Grid<const D: usize> {
    /// Lumped mass.
    pub mass: Vec<f64>,
    /// Momentum (after mapping), later the remapped updated momentum.
    pub momentum: Vec<Vector<D>>,
    /// Mapped point volume Σ N V.
    pub volume: Vec<f64>,
    /// Velocity with the kinematic conditions applied.
    pub velocity: Vec<Vector<D>>,
    /// Acceleration with the kinematic conditions applied.
    pub accel: Vec<Vector<D>>,
    /// Nodes that can hold mass this step (`mass`, `momentum` and `volume` are
    /// zero outside).
    pub active: Span,
}

impl<const D: usize> Grid<D> {
    /// Zeroed fields for `nodes` nodes.
    pub fn new(nodes: usize) -> Self {
        let z = vec![Vector::<D>::zeros(); nodes];
        Grid {
            mass: vec![0.0; nodes],
            momentum: z.clone(),
            volume: vec![0.0; nodes],
            velocity: z.clone(),
            accel: z,
            active: Span::full(nodes),
        }
    }
}

/// Edges of a simplex in `d` dimensions (pairs of its `d + 1` nodes): 3 in
/// 2D, 6 in 3D (the entries of [`Elements::edge_mass`] in use).
pub const fn edges(d: usize) -> usize {
    d * (d + 1) / 2
}

/// Room for the edges of a simplex in up to three dimensions.
pub const MAX_EDGES: usize = edges(3);

/// Per-element sums of one step.
#[derive(Debug, Clone)]
pub struct Elements {
    /// Σ V_p of the element's points.
    pub volume: Vec<f64>,
    /// Σ m_p.
    pub mass: Vec<f64>,
    /// The off-diagonal part of the points' consistent mass matrix,
    /// `Σ_p m_p N_i N_j` for the node pairs `i < j` of the element (row by
    /// row: 01, 02, 12 in 2D; 01, 02, 03, 12, 13, 23 in 3D; the first
    /// [`edges`] entries used). With the lumped mass it gives the momentum the
    /// points map back once their velocities are updated ([`remap_momentum`]).
    pub edge_mass: Vec<[f64; MAX_EDGES]>,
    /// Volumetric strain increment of the step (smoothed where smoothing applies).
    pub strain: Vec<f64>,
    /// Whether the element counts as filled this step (see [`crate::integration::classify`]).
    pub filled: Vec<bool>,
    /// `1 / (1 + Δε_vol)`, the density factor of the step ([`element_densities`]).
    pub compression: Vec<f64>,
    /// New density of the points of a filled element under pressure smoothing.
    pub smoothed_density: Vec<f64>,
    /// Element slots that can hold points this step (`volume` and `mass` are
    /// zero outside).
    pub active: Span,
    /// Slots `filled` was last written over (it is false outside).
    pub(crate) classified: Span,
}

impl Elements {
    /// Zeroed sums for `n` element slots, all of them active.
    pub fn new(n: usize) -> Self {
        Elements {
            volume: vec![0.0; n],
            mass: vec![0.0; n],
            edge_mass: vec![[0.0; MAX_EDGES]; n],
            strain: vec![0.0; n],
            filled: vec![false; n],
            compression: vec![1.0; n],
            smoothed_density: vec![0.0; n],
            active: Span::full(n),
            classified: Span::full(n),
        }
    }
}

/// Where every point was when it was last mapped: its element and its shape
/// function values there.
///
/// The position pass has to locate each point at its new position anyway (to
/// know where it went), so it keeps the result; the next step's velocity and
/// position passes read it instead of locating again, and the mapping is done
/// in the same pass ([`move_points`]). Only this module writes it, so every
/// stored element id is one [`GridMesh::locate`] returned.
#[derive(Debug, Clone, Default)]
pub struct Locations {
    elem: Vec<u32>,
    weights: Vec<[f64; MAX_NODES]>,
    /// Element slots of the mesh the points were located on: every id in
    /// `elem` is below it.
    slots: usize,
    tmp_elem: Vec<u32>,
    tmp_weights: Vec<[f64; MAX_NODES]>,
}

impl Locations {
    /// Room for `capacity` points.
    pub fn with_capacity(capacity: usize) -> Self {
        Locations {
            elem: Vec::with_capacity(capacity),
            weights: Vec::with_capacity(capacity),
            slots: 0,
            tmp_elem: Vec::new(),
            tmp_weights: Vec::new(),
        }
    }

    /// Number of points located.
    pub fn len(&self) -> usize {
        self.elem.len()
    }

    /// True when no point is located.
    pub fn is_empty(&self) -> bool {
        self.elem.is_empty()
    }

    /// Removes the locations at `indices` as [`Particles::swap_remove_sorted`]
    /// removes the points.
    pub fn swap_remove_sorted(&mut self, indices: &[u32]) {
        for &i in indices.iter().rev() {
            self.elem.swap_remove(i as usize);
            self.weights.swap_remove(i as usize);
        }
    }

    /// Reorders the locations as [`Particles::sort_by_cell`] reordered the
    /// points (`order` from [`crate::particles::SortScratch::order`]).
    pub fn permute(&mut self, order: &[u32]) {
        permute(&mut self.elem, order, &mut self.tmp_elem);
        permute(&mut self.weights, order, &mut self.tmp_weights);
    }

    /// `n` locations on a mesh with `slots` element slots (new ones at element 0).
    fn reset(&mut self, n: usize, slots: usize) {
        assert!(slots > 0 && slots <= u32::MAX as usize, "element slots must fit a u32");
        self.slots = slots;
        self.elem.resize(n, 0);
        self.weights.resize(n, [0.0; MAX_NODES]);
    }

    /// Panics unless these are the locations of `n` points on `mesh`: the
    /// precondition of the unchecked indexing in the passes.
    fn check<const D: usize>(&self, n: usize, mesh: &GridMesh<D>) {
        assert!(self.elem.len() == n && self.weights.len() == n, "locations out of date");
        assert!(self.slots == mesh.element_slots(), "locations from another mesh");
    }
}

/// `&s[i]` without a bounds check.
///
/// The point passes index node and element fields by ids that come from
/// [`GridMesh::locate`] or from [`Locations`] (checked to belong to the same
/// mesh), so every id is below the mesh's node count or element slots, and
/// each pass asserts once ([`covers`]) that the slices it indexes are that
/// long. The per-access checks this leaves out were about a tenth of the
/// instructions of a step.
///
/// # Safety
/// `i < s.len()`.
#[inline(always)]
unsafe fn at<T>(s: &[T], i: usize) -> &T {
    debug_assert!(i < s.len());
    // SAFETY: the caller's contract.
    unsafe { s.get_unchecked(i) }
}

/// `&mut s[i]` without a bounds check (see [`at`]).
///
/// # Safety
/// `i < s.len()`.
#[inline(always)]
unsafe fn at_mut<T>(s: &mut [T], i: usize) -> &mut T {
    debug_assert!(i < s.len());
    // SAFETY: the caller's contract.
    unsafe { s.get_unchecked_mut(i) }
}

/// Panics unless `s` has at least `n` entries (see [`at`]).
#[inline]
fn covers<T>(s: &[T], n: usize, what: &str) {
    assert!(s.len() >= n, "{what}: {} entries for {n}", s.len());
}

#[inline]
fn locate<const D: usize>(mesh: &GridMesh<D>, x: &Vector<D>) -> Location {
    // Every point was checked to be inside the mesh at the end of the previous step.
    mesh.locate(x).expect("material point outside the grid")
}

/// Adds one point's mass, momentum and volume to the nodes of its element
/// and its volume, mass and consistent mass to the element sums.
///
/// # Safety
/// The nodes are below `node.len()` and `e` below `elem.len()`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn scatter_point<const D: usize>(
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

/// Step 1 from scratch: locates every point, keeps its location, and maps it
/// into the scatter buffers (cleared first). Needed at the start and after
/// points were added or reordered; otherwise [`move_points`] has done this.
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

/// Step 1, the sums: adds the scatter buffers into the nodal mass, momentum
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

/// Step 5, the nodal side of the velocity update: the momentum the points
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
/// the nodes; the points' own velocities are updated in [`move_points`],
/// from the same accelerations. The element
/// blocks and buffers are those of [`crate::integration::internal_force`].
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

/// The per-element part of the density update (step 7), computed once per
/// element instead of once per point: the factor `1 / (1 + Δε_vol)` and, with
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
                let r = m / v * *f;
                *rho = if r < water.rho_min { water.rho_min } else { r };
            }
        });
}

/// What the position pass saw, for the stability monitor and the report.
/// Only the extremes are kept: the monitor looks for the offending point
/// itself, in the rare step that fails.
#[derive(Debug, Clone, Copy)]
pub struct PassStats {
    /// Largest squared speed.
    pub max_speed2: f64,
    /// Smallest density.
    pub min_density: f64,
    /// Largest density.
    pub max_density: f64,
    /// Points with a non-finite position, velocity or density.
    pub non_finite: usize,
    /// Number of points flagged (removed by an outflow or outside the mesh).
    pub flagged: usize,
    /// Points that left the mesh where no outflow is (flagged [`FLAG_ESCAPED`]).
    pub escaped: usize,
    /// Points put back on a wall at a re-entrant corner.
    pub projected: usize,
}

impl PassStats {
    fn empty() -> Self {
        PassStats {
            max_speed2: 0.0,
            min_density: f64::INFINITY,
            max_density: f64::NEG_INFINITY,
            non_finite: 0,
            flagged: 0,
            escaped: 0,
            projected: 0,
        }
    }
    fn merge(a: Self, b: Self) -> Self {
        PassStats {
            max_speed2: a.max_speed2.max(b.max_speed2),
            min_density: a.min_density.min(b.min_density),
            max_density: a.max_density.max(b.max_density),
            non_finite: a.non_finite + b.non_finite,
            flagged: a.flagged + b.flagged,
            escaped: a.escaped + b.escaped,
            projected: a.projected + b.projected,
        }
    }
}

/// Flag of a point that left the mesh where there is no outflow.
pub const FLAG_ESCAPED: u8 = u8::MAX;

/// Flag of a point with a non-finite position, velocity or density (the
/// stability monitor stops the run before it is removed).
pub const FLAG_NON_FINITE: u8 = u8::MAX - 1;

/// Inputs of the position pass that do not change during it.
pub struct PositionInputs<'a, const D: usize> {
    /// The mesh.
    pub mesh: &'a GridMesh<D>,
    /// Material constants.
    pub water: &'a Water,
    /// Nodal velocities with conditions applied.
    pub velocity: &'a [Vector<D>],
    /// Nodal accelerations with conditions applied (the point velocity update).
    pub accel: &'a [Vector<D>],
    /// Mapped nodal point volume.
    pub node_volume: &'a [f64],
    /// Full volume share of each node.
    pub full_volume: &'a [f64],
    /// Element sums of the step, with [`element_densities`] computed.
    pub elems: &'a Elements,
    /// Whether the points of filled elements take the element's density.
    pub smooth_pressure: bool,
    /// Fill ratio under which a point of a partly filled element is on the free surface.
    pub free_surface_fill: f64,
    /// Time step.
    pub dt: f64,
}

/// Steps 5–8, and step 1 of the next step: moves the points, updates their
/// density (pressure smoothing, compression, free-surface and cavitation
/// rules), flags points that entered an outflow (flag = outflow id + 1) or
/// left the mesh ([`FLAG_ESCAPED`]), and maps every point that stays into
/// the scatter buffers at its new location, which it keeps in `locs`.
/// Flagged points are not mapped: they are removed before the next step.
pub fn move_points<const D: usize>(
    inp: &PositionInputs<'_, D>,
    parts: &mut Particles<D>,
    locs: &mut Locations,
    flags: &mut Vec<u8>,
    acc: &mut [Accum<D>],
) -> PassStats {
    let n = parts.len();
    let (mesh, elems) = (inp.mesh, inp.elems);
    locs.check(n, mesh);
    let (nn, ne) = (mesh.node_count(), mesh.element_slots());
    covers(inp.velocity, nn, "velocities");
    covers(inp.accel, nn, "accelerations");
    covers(inp.node_volume, nn, "node volumes");
    covers(inp.full_volume, nn, "full node volumes");
    covers(&elems.filled, ne, "filled elements");
    covers(&elems.compression, ne, "element compression");
    covers(&elems.smoothed_density, ne, "smoothed densities");
    flags.clear();
    flags.resize(n, 0);
    let k = acc.len();
    let size = n.div_ceil(k.max(1)).max(1);
    for a in acc.iter_mut() {
        a.clear_mapping();
        covers(&a.node, nn, "node buffer");
        covers(&a.elem, ne, "element buffer");
    }
    let mass = &parts.mass;
    parts
        .x
        .par_chunks_mut(size)
        .zip(parts.v.par_chunks_mut(size))
        .zip(parts.density.par_chunks_mut(size))
        .zip(locs.elem.par_chunks_mut(size))
        .zip(locs.weights.par_chunks_mut(size))
        .zip(flags.par_chunks_mut(size))
        .zip(acc.par_iter_mut())
        .enumerate()
        .map(|(t, ((((((x, v), density), elem), weights), flags), a))| {
            let mut st = PassStats::empty();
            let mut elements = Span::EMPTY;
            let (node, esum) = (&mut a.node[..], &mut a.elem[..]);
            let mass = &mass[t * size..t * size + x.len()];
            // Moving and mapping are separate loops over blocks small enough
            // to stay in the first-level cache: each loop keeps its values in
            // registers, which one loop doing both could not.
            let mut lo = 0;
            while lo < x.len() {
                let hi = (lo + MOVE_BLOCK).min(x.len());
                let b = lo..hi;
                let block = Block {
                    x: &mut x[b.clone()],
                    v: &mut v[b.clone()],
                    density: &mut density[b.clone()],
                    elem: &mut elem[b.clone()],
                    weights: &mut weights[b.clone()],
                    flags: &mut flags[b.clone()],
                };
                let any_flagged = move_block(inp, block, &mut st);
                let moved = Moved {
                    elem: &elem[b.clone()],
                    weights: &weights[b.clone()],
                    flags: &flags[b.clone()],
                    v: &v[b.clone()],
                    mass: &mass[b.clone()],
                    density: &density[b],
                };
                // SAFETY: the elements in `elem` are elements of `mesh` (kept
                // by `move_block` from `locate`), which the buffers cover.
                elements = elements.union(unsafe { map_block(&moved, mesh, node, esum, any_flagged) });
                lo = hi;
            }
            a.nodes = Span::nodes_of(elements, mesh);
            a.elems = elements;
            st
        })
        .reduce(PassStats::empty, PassStats::merge)
}

/// Points per block of [`move_points`]: about 40 kB of point data.
const MOVE_BLOCK: usize = 512;

/// The fields [`move_block`] updates, for one block of points.
struct Block<'a, const D: usize> {
    x: &'a mut [Vector<D>],
    v: &'a mut [Vector<D>],
    density: &'a mut [f64],
    elem: &'a mut [u32],
    weights: &'a mut [[f64; MAX_NODES]],
    flags: &'a mut [u8],
}

/// Steps 4–8 for one block: updates the points' velocities, moves the
/// points, updates their density, and leaves the new location of every point
/// that stays in `elem`/`weights`; points that leave are flagged instead.
/// Returns whether any point of the block is flagged.
///
/// The loop runs by index over the block's fields (one length check for
/// all of them) and keeps its sums and extremes in locals. A point that does
/// not land in a domain or inflow cell is only marked ([`PENDING`], its old
/// position and location kept) and settled after the loop ([`settle_block`]),
/// so that the common case makes no call and keeps its values in registers.
#[inline(always)]
fn move_block<const D: usize>(inp: &PositionInputs<'_, D>, b: Block<'_, D>, st: &mut PassStats) -> bool {
    let (mesh, water, elems) = (inp.mesh, inp.water, inp.elems);
    let (velocity, accel, filled, compression, smoothed) =
        (inp.velocity, inp.accel, &elems.filled[..], &elems.compression[..], &elems.smoothed_density[..]);
    let (dt, smooth_pressure, free_surface_fill) = (inp.dt, inp.smooth_pressure, inp.free_surface_fill);
    let (rho_min, rho0) = (water.rho_min, water.rho0);
    let n = b.x.len();
    assert!(
        b.v.len() == n && b.density.len() == n && b.elem.len() == n && b.weights.len() == n && b.flags.len() == n,
        "block fields of different lengths"
    );
    let mut finite = 0.0;
    let mut pending = false;
    // The extremes side by side (the compiler keeps them in vector registers).
    let mut max = [st.max_speed2, st.max_density, -st.min_density];
    for i in 0..n {
        // SAFETY: `i < n`, the length of every field of the block (asserted above).
        let (x, v, rho, le, lw) =
            unsafe { (at_mut(b.x, i), at_mut(b.v, i), at_mut(b.density, i), at_mut(b.elem, i), at_mut(b.weights, i)) };
        let e = *le as usize;
        // SAFETY: `e` is an element of `mesh` (`locs.check` in the caller),
        // its nodes are nodes of `mesh`; the node and element fields cover
        // them (asserted by the caller).
        let (nd, vn, an, filled) = unsafe {
            let nd = mesh.element_nodes_unchecked(e);
            (nd, gather(velocity, &nd, lw), gather(accel, &nd, lw), *at(filled, e))
        };
        // Step 4 (its nodal side is `remap_momentum`), then step 5.
        *v += an * dt;
        let to = *x + vn * dt;

        // SAFETY (both reads): `e` is an element of `mesh`, see above.
        let mut r = if smooth_pressure && filled {
            unsafe { *at(smoothed, e) }
        } else {
            // Clamped at cavitation (a NaN stays NaN for the check below).
            let r = *rho * unsafe { *at(compression, e) };
            if r < rho_min {
                rho_min
            } else {
                r
            }
        };
        // The fill ratio (three divisions) is only needed in partly filled elements.
        // SAFETY: `e` is an element of `mesh`, see above.
        if !filled
            && matches!(unsafe { mesh.element_kind_unchecked(e) }, CellKind::Domain)
            && fill_ratio(inp, &nd, lw) < free_surface_fill
        {
            // Free surface: no pressure (keep an expansion, drop a compression).
            if r > rho0 {
                r = rho0;
            }
        }
        *rho = r;
        let s2 = v.norm_squared();
        // A NaN or infinity anywhere makes the block's sum non-finite.
        finite += s2 + r + to.sum();
        // The least density as the greatest of its negation (exact, and NaN is skipped as before).
        for (m, a) in max.iter_mut().zip([s2, r, -r]) {
            *m = if a > *m { a } else { *m };
        }

        // Where the point went: the common case is a present cell.
        if let Some(loc) = mesh.locate_in_domain(&to) {
            *x = to;
            *le = loc.elem as u32;
            lw[..=D].copy_from_slice(&loc.weights[..=D]);
        } else {
            // SAFETY: `i < n`, see above.
            unsafe { *at_mut(b.flags, i) = PENDING };
            pending = true;
        }
    }
    [st.max_speed2, st.max_density] = [max[0], max[1]];
    st.min_density = -max[2];
    if pending {
        settle_block(inp, b.x, b.elem, b.weights, b.flags, st);
    }
    if !finite.is_finite() {
        flag_non_finite(b.x, b.v, b.density, b.flags, st);
        return true;
    }
    pending
}

/// Mark of a point that [`move_block`] left for [`settle_block`]: until
/// then the only flags set in a block are these marks, and `settle_block`
/// replaces each of them by the point's flag (0 if it stays).
const PENDING: u8 = 1;

/// `Σ_j f[nodes[j]] w_j` over an element's `D + 1` nodes, the sum started
/// from the first term (`0 + a` would cost an addition). [`move_block`] and
/// [`settle_block`] both use it, so they compute the same value.
///
/// # Safety
/// The nodes are below `f.len()`.
#[inline(always)]
unsafe fn gather<const D: usize>(f: &[Vector<D>], nodes: &[usize; MAX_NODES], w: &[f64; MAX_NODES]) -> Vector<D> {
    // SAFETY: the caller's contract.
    let mut s = unsafe { at(f, nodes[0]) } * w[0];
    for j in 1..=D {
        // SAFETY: the caller's contract.
        s += unsafe { at(f, nodes[j]) } * w[j];
    }
    s
}

/// The rare case of [`move_block`], after its loop: every [`PENDING`] point,
/// still at its old position and location, did not land in a domain or
/// inflow cell. Moves it to where [`destination`] leaves it (projecting it
/// back where it cut a corner) and locates it there, or flags it if it
/// entered an outflow or left the mesh.
#[cold]
#[inline(never)]
fn settle_block<const D: usize>(
    inp: &PositionInputs<'_, D>,
    x: &mut [Vector<D>],
    elem: &mut [u32],
    weights: &mut [[f64; MAX_NODES]],
    flags: &mut [u8],
    st: &mut PassStats,
) {
    let mesh = inp.mesh;
    covers(inp.velocity, mesh.node_count(), "velocities");
    let points = x.iter_mut().zip(elem.iter_mut().zip(weights.iter_mut()));
    for ((x, (le, lw)), flag) in points.zip(flags.iter_mut()) {
        if *flag == 0 {
            continue;
        }
        // The step `move_block` made, again (the same operations, so the same value).
        // SAFETY: `*le` is still the element `move_block` read, an element
        // of `mesh`, whose nodes the velocities cover (asserted above).
        let vn = unsafe { gather(inp.velocity, &mesh.element_nodes_unchecked(*le as usize), lw) };
        let mut to = *x + vn * inp.dt;
        let loc = match destination(mesh, x, &mut to) {
            Destination::Stay => Some(locate(mesh, &to)),
            Destination::Projected => {
                st.projected += 1;
                Some(locate(mesh, &to))
            }
            Destination::Outflow(id) => {
                *flag = id as u8 + 1;
                st.flagged += 1;
                None
            }
            Destination::Escaped => {
                *flag = FLAG_ESCAPED;
                st.flagged += 1;
                st.escaped += 1;
                None
            }
        };
        *x = to;
        if let Some(loc) = loc {
            *flag = 0;
            *le = loc.elem as u32;
            lw[..=D].copy_from_slice(&loc.weights[..=D]);
        }
    }
}

/// Flags the points of a block with a non-finite position, velocity or
/// density ([`FLAG_NON_FINITE`]), so that they are not mapped, and counts
/// them instead of what [`move_block`] counted them as.
#[cold]
fn flag_non_finite<const D: usize>(
    x: &[Vector<D>],
    v: &[Vector<D>],
    density: &[f64],
    flags: &mut [u8],
    st: &mut PassStats,
) {
    for (((x, v), &r), flag) in x.iter().zip(v).zip(density).zip(flags) {
        if (v.norm_squared() + r + x.sum()).is_finite() {
            continue;
        }
        if *flag != 0 {
            st.flagged -= 1;
        }
        if *flag == FLAG_ESCAPED {
            st.escaped -= 1;
        }
        *flag = FLAG_NON_FINITE;
        st.non_finite += 1;
    }
}

/// What [`map_block`] reads of one block of moved points.
struct Moved<'a, const D: usize> {
    elem: &'a [u32],
    weights: &'a [[f64; MAX_NODES]],
    flags: &'a [u8],
    v: &'a [Vector<D>],
    mass: &'a [f64],
    density: &'a [f64],
}

/// Step 1 for one block of moved points: maps every unflagged point at its
/// location into the scatter buffers, and returns the span of the element
/// slots it wrote. `any_flagged` is false only if no point of the block is
/// flagged.
///
/// # Safety
/// Every element in `b.elem` of an unflagged point is an element of `mesh`,
/// and `node` and `esum` cover the mesh's nodes and element slots.
#[inline(always)]
unsafe fn map_block<const D: usize>(
    b: &Moved<'_, D>,
    mesh: &GridMesh<D>,
    node: &mut [NodeSum<D>],
    esum: &mut [ElemSum],
    any_flagged: bool,
) -> Span {
    // Two copies of the loop: most blocks have no flagged point.
    if any_flagged {
        // SAFETY: the caller's contract.
        unsafe { map_points::<D, true>(b, mesh, node, esum) }
    } else {
        // SAFETY: the caller's contract.
        unsafe { map_points::<D, false>(b, mesh, node, esum) }
    }
}

/// The loop of [`map_block`], skipping flagged points if `SKIP`; the span
/// is kept in a local, so that it stays in registers.
///
/// # Safety
/// As [`map_block`], and no point is flagged unless `SKIP`.
#[inline(always)]
unsafe fn map_points<const D: usize, const SKIP: bool>(
    b: &Moved<'_, D>,
    mesh: &GridMesh<D>,
    node: &mut [NodeSum<D>],
    esum: &mut [ElemSum],
) -> Span {
    let Moved { elem, weights, flags, v, mass, density } = *b;
    let n = elem.len();
    assert!(
        weights.len() == n && flags.len() == n && v.len() == n && mass.len() == n && density.len() == n,
        "block fields of different lengths"
    );
    let mut span = Span::EMPTY;
    for i in 0..n {
        // SAFETY: `i < n`, the length of every field of the block (asserted above).
        if SKIP && unsafe { *at(flags, i) } != 0 {
            continue;
        }
        // SAFETY: as above; then the caller's contract.
        unsafe {
            let (e, w, m) = (*at(elem, i) as usize, at(weights, i), *at(mass, i));
            let vol = m / *at(density, i);
            let nd = mesh.element_nodes_unchecked(e);
            scatter_point(node, esum, &nd, w, e, m, vol, at(v, i) * m, &mut span);
        }
    }
    span
}

/// Nodal fill ratio (mapped point volume over the node's full share)
/// interpolated to a point; nodes without a full share count as full.
#[inline]
fn fill_ratio<const D: usize>(inp: &PositionInputs<'_, D>, nodes: &[usize; MAX_NODES], w: &[f64; MAX_NODES]) -> f64 {
    let mut fill = 0.0;
    for j in 0..=D {
        let nd = nodes[j];
        let full = inp.full_volume[nd];
        fill += w[j] * if full > 0.0 { inp.node_volume[nd] / full } else { 1.0 };
    }
    fill
}

enum Destination {
    Stay,
    Projected,
    Outflow(u16),
    Escaped,
}

/// Where a point that moved from `old` to `x` ends up; a point that cut a
/// re-entrant corner into an absent cell is moved back along the axes that
/// took it out, onto the face of the cell it came from.
fn destination<const D: usize>(mesh: &GridMesh<D>, old: &Vector<D>, x: &mut Vector<D>) -> Destination {
    let kind = |p: &Vector<D>| mesh.cell_of(p).map_or(CellKind::Absent, |c| mesh.kind(c));
    match kind(x) {
        CellKind::Domain | CellKind::Inflow(_) => return Destination::Stay,
        CellKind::Outflow(i) => return Destination::Outflow(i),
        CellKind::Absent => {}
    }
    let h = mesh.h;
    let mut fixed = *x;
    for d in 0..D {
        let mut probe = *old;
        probe[d] = x[d];
        if !kind(&probe).present() {
            let lo = mesh.origin[d] + ((old[d] - mesh.origin[d]) / h).floor() * h;
            let eps = 1e-9 * h;
            fixed[d] = fixed[d].clamp(lo + eps, lo + h - eps);
        }
    }
    match kind(&fixed) {
        CellKind::Absent => Destination::Escaped,
        CellKind::Outflow(i) => {
            *x = fixed;
            Destination::Outflow(i)
        }
        _ => {
            *x = fixed;
            Destination::Projected
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
