//! The fields a step works on, as flat arrays: nodal fields ([`Grid`]),
//! per-element sums ([`Elements`]), the per-thread scatter buffers
//! ([`Accum`]) and the index spans ([`Span`]) that let a buffer be cleared
//! and summed over the part of the grid it touched.
//!
//! Every stage reads and writes these; none of them holds physics.

use crate::core::mesh::{GridMesh, Vector};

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

impl Default for Span {
    /// Nothing written ([`Span::EMPTY`]).
    fn default() -> Self {
        Span::EMPTY
    }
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
    pub(crate) mass: f64,
    pub(crate) volume: f64,
    /// The mapped momentum.
    pub(crate) momentum: Vector<D>,
}

impl<const D: usize> NodeSum<D> {
    pub(crate) const ZERO: Self = NodeSum {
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
    pub(crate) volume: f64,
    pub(crate) mass: f64,
    pub(crate) edge: [f64; MAX_EDGES],
}

impl ElemSum {
    pub(crate) const ZERO: Self = ElemSum { volume: 0.0, mass: 0.0, edge: [0.0; MAX_EDGES] };
}

/// One thread's scatter targets. Every buffer is zero outside the span
/// recorded for it, so clearing and summing cost the part of the grid the
/// thread's points touch, not the whole grid.
#[derive(Debug, Clone)]
pub struct Accum<const D: usize> {
    pub(crate) node: Vec<NodeSum<D>>,
    /// Nodes written in `node`.
    pub(crate) nodes: Span,
    pub(crate) elem: Vec<ElemSum>,
    /// Element slots written in `elem`.
    pub(crate) elems: Span,
    /// Internal force and momentum remap scatter target ([`crate::core::force::internal_force`]).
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
    pub(crate) fn clear_mapping(&mut self) {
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
    /// points map back once their velocities are updated
    /// ([`crate::core::remap::remap_momentum`]).
    pub edge_mass: Vec<[f64; MAX_EDGES]>,
    /// Volumetric strain increment of the step (smoothed where smoothing applies).
    pub strain: Vec<f64>,
    /// Whether the element counts as filled this step (see [`crate::core::force::classify`]).
    pub filled: Vec<bool>,
    /// Whether the element holds detached water (spray) this step: every
    /// node nearly empty (see [`crate::core::force::classify`]).
    pub detached: Vec<bool>,
    /// `1 / (1 + Δε_vol)`, the density factor of the step
    /// ([`crate::core::strain::element_densities`]).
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
            detached: vec![false; n],
            compression: vec![1.0; n],
            smoothed_density: vec![0.0; n],
            active: Span::full(n),
            classified: Span::full(n),
        }
    }
}
