//! The background mesh: a structured box grid split into simplices.
//!
//! Every grid cell is split by the Kuhn (Freudenthal) rule into `D!` simplices:
//! 2 triangles per square, 6 tetrahedra per cube. Simplex `π` of a cell is the
//! set of local coordinates with `ξ[π0] ≥ ξ[π1] ≥ …`; its vertices are the
//! corner path `0 → e[π0] → e[π0]+e[π1] → … → (1,…,1)`. The split is the same
//! in every cell, so neighbouring cells share faces exactly (a conforming
//! mesh), and a point is located in O(1): floor to the cell, sort the `D`
//! local coordinates, read off the barycentric weights.
//!
//! The element kernels rely on this structure: every element of a cell type
//! has the same shape gradients, `±e[πk]/h` ([`GridMesh::with_simplex_perm`]),
//! so the internal force and the strain divergence are differences of nodal
//! values instead of products with gradient vectors. An unstructured simplex
//! mesh would need kernels of its own (the dense formulas their tests compare
//! against are a start).

use nalgebra::SVector;

/// A point or vector in `D` dimensions.
pub type Vector<const D: usize> = SVector<f64, D>;

/// Most nodes an element has (a tetrahedron).
pub const MAX_NODES: usize = 4;

/// What a grid cell is part of.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CellKind {
    /// Not part of the mesh: a point that gets here has left the mesh.
    Absent,
    /// Inside the computational domain.
    Domain,
    /// In the layer of inflow elements of inflow opening `i`.
    Inflow(u16),
    /// In the layer of outflow elements of outflow opening `i`.
    Outflow(u16),
}

impl CellKind {
    /// True for every cell that has elements (domain and boundary layers).
    #[inline]
    pub fn present(self) -> bool {
        !matches!(self, CellKind::Absent)
    }
}

/// Where a point is: its element, the element's nodes and the point's weights.
#[derive(Debug, Clone, Copy)]
pub struct Location {
    /// Grid cell index.
    pub cell: usize,
    /// Element index (`cell * D! + simplex type`).
    pub elem: usize,
    /// Simplex type within the cell (selects the shape gradients).
    pub stype: usize,
    /// Node indices (first `D+1` used).
    pub nodes: [usize; MAX_NODES],
    /// Shape function values = barycentric coordinates (first `D+1` used).
    pub weights: [f64; MAX_NODES],
}

/// One of the `D!` congruent simplex shapes of a cell.
#[derive(Debug, Clone)]
struct SimplexType<const D: usize> {
    /// Axis order π: the simplex holds ξ[π0] ≥ ξ[π1] ≥ ….
    perm: [usize; D],
    /// Node offsets from the cell's first node.
    node_offsets: [usize; MAX_NODES],
    /// ∇N of each vertex (constant on a linear simplex), already divided by h.
    grads: [Vector<D>; MAX_NODES],
}

/// A uniform grid of `cells` cells of edge `h`, its lower corner at `origin`.
#[derive(Debug, Clone)]
pub struct GridMesh<const D: usize> {
    /// Lower corner of the grid (a node).
    pub origin: Vector<D>,
    /// Integer grid coordinates of the origin (origin = `origin_index * h`).
    pub origin_index: [i64; D],
    /// Cell edge (m).
    pub h: f64,
    /// 1 / h, so that every point location uses the same multiplication.
    inv_h: f64,
    /// Number of cells along each axis.
    pub cells: [usize; D],
    cell_stride: [usize; D],
    node_stride: [usize; D],
    kinds: Vec<CellKind>,
    types: Vec<SimplexType<D>>,
    /// Node offsets of every simplex type, in a fixed-size table (eight rows
    /// for at most six types) that the point passes index without a check.
    offsets: [[u32; MAX_NODES]; 8],
    /// Shape gradients of every simplex type, fixed-size for the same reason.
    grads: [[Vector<D>; MAX_NODES]; 8],
    /// `cells` as floats, the bounds of point location.
    cells_f: [f64; D],
    /// First node of every cell, precomputed: element passes would otherwise
    /// pay two integer divisions per axis and element.
    base_nodes: Vec<u32>,
    /// Simplex type by the pattern of pairwise comparisons of the local
    /// coordinates (see [`order_code`]); patterns no point can produce map to 0.
    type_by_order: [u8; 8],
}

/// Cell index `⌊r⌋` along one axis of `cells` cells (as a float), `None`
/// outside (`r` in grid units; NaN is outside).
///
/// The range is checked first, so truncation equals the floor: on the x86-64
/// baseline (no SSE4.1 `roundsd`) `f64::floor` is a libm call, and it was 7 %
/// of a step. The float bound is precomputed because a `usize → f64`
/// conversion is several instructions there.
#[inline]
fn grid_index(r: f64, cells: f64) -> Option<usize> {
    if r >= 0.0 && r < cells {
        // SAFETY: `r` is finite and in `[0, cells)`, and a grid has far fewer
        // than 2³¹ cells per axis, so the value fits an `i32`. (A checked `as`
        // conversion adds saturation tests to the hottest line of a step.)
        Some(unsafe { r.to_int_unchecked::<i32>() } as usize)
    } else {
        None
    }
}

/// Number of simplices per cell, `D!`.
///
/// `#[inline]` matters: without it a caller in another crate (the service, a
/// benchmark) gets a call and then divides element ids by a value it does not
/// know, which made a step there about a quarter slower.
#[inline]
pub const fn simplices_per_cell(d: usize) -> usize {
    match d {
        1 => 1,
        2 => 2,
        3 => 6,
        _ => panic!("dimension must be 1 to 3"),
    }
}

/// Axis orders π of the Kuhn simplex types of a square (2D) and a cube (3D),
/// indexed by simplex type: the lexicographic order of [`permutations`].
const KUHN_PERMS_2: [[usize; 2]; 2] = [[0, 1], [1, 0]];
const KUHN_PERMS_3: [[usize; 3]; 6] = [[0, 1, 2], [0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]];

/// Axis order of simplex type `s`, folded to a constant when `s` is one.
#[inline(always)]
fn kuhn_perm<const D: usize>(s: usize) -> [usize; D] {
    std::array::from_fn(|i| match D {
        2 => KUHN_PERMS_2[s % 2][i],
        3 => KUHN_PERMS_3[s % 6][i],
        _ => i,
    })
}

fn permutations<const D: usize>() -> Vec<[usize; D]> {
    fn rec<const D: usize>(cur: &mut Vec<usize>, out: &mut Vec<[usize; D]>) {
        if cur.len() == D {
            let mut p = [0; D];
            p.copy_from_slice(cur);
            out.push(p);
            return;
        }
        for a in 0..D {
            if !cur.contains(&a) {
                cur.push(a);
                rec(cur, out);
                cur.pop();
            }
        }
    }
    let mut out = Vec::new();
    rec::<D>(&mut Vec::new(), &mut out);
    out
}

/// Bit pattern of the pairwise comparisons `ξ[i] < ξ[j]`, `i < j`, one bit
/// per pair. It names the axis order that a stable sort by decreasing `ξ`
/// gives (ties keep the lower axis first), without sorting.
#[inline]
fn order_code<const D: usize>(xi: &[f64; D]) -> usize {
    let mut code = 0;
    let mut bit = 0;
    for i in 0..D {
        for j in i + 1..D {
            code |= ((xi[i] < xi[j]) as usize) << bit;
            bit += 1;
        }
    }
    code
}

/// `xi` sorted into decreasing order by a sorting network (at most three
/// compare-exchanges for `D ≤ 3`): the simplex's barycentric weights are the
/// gaps between these values, read without looking up the axis order.
#[inline(always)]
fn sorted_decreasing<const D: usize>(mut s: [f64; D]) -> [f64; D] {
    #[inline(always)]
    fn exchange<const D: usize>(s: &mut [f64; D], i: usize, j: usize) {
        let (a, b) = (s[i], s[j]);
        // Plain comparisons (not `f64::max`): the values are finite here,
        // so `a > b` and `a < b` differ only where `a == b`, and either
        // value does then (at most the sign of a zero weight changes). Two
        // different tests make a `maxsd` and a `minsd`; one test for both
        // made the compiler select between swapped vector lanes.
        s[i] = if a > b { a } else { b };
        s[j] = if a < b { a } else { b };
    }
    if D >= 2 {
        exchange(&mut s, 0, 1);
    }
    if D >= 3 {
        exchange(&mut s, 1, 2);
        exchange(&mut s, 0, 1);
    }
    s
}

/// The comparison pattern [`order_code`] gives for points whose axis order is `perm`.
fn order_code_of_perm<const D: usize>(perm: &[usize; D]) -> usize {
    let pos = |a: usize| perm.iter().position(|&p| p == a).expect("a permutation");
    let mut code = 0;
    let mut bit = 0;
    for i in 0..D {
        for j in i + 1..D {
            code |= ((pos(i) > pos(j)) as usize) << bit;
            bit += 1;
        }
    }
    code
}

impl<const D: usize> GridMesh<D> {
    /// A grid of `cells` cells whose first node sits at `origin_index * h`; all cells absent.
    pub fn new(h: f64, origin_index: [i64; D], cells: [usize; D]) -> Self {
        let mut cell_stride = [0; D];
        let mut node_stride = [0; D];
        let (mut cs, mut ns) = (1, 1);
        for d in 0..D {
            cell_stride[d] = cs;
            node_stride[d] = ns;
            cs *= cells[d];
            ns *= cells[d] + 1;
        }
        let origin = Vector::<D>::from_fn(|d, _| origin_index[d] as f64 * h);
        let types = permutations::<D>()
            .into_iter()
            .map(|perm| {
                let mut node_offsets = [0; MAX_NODES];
                let mut grads = [Vector::<D>::zeros(); MAX_NODES];
                let mut off = 0;
                for k in 0..D {
                    off += node_stride[perm[k]];
                    node_offsets[k + 1] = off;
                }
                grads[0][perm[0]] = -1.0 / h;
                for k in 1..D {
                    grads[k][perm[k - 1]] = 1.0 / h;
                    grads[k][perm[k]] = -1.0 / h;
                }
                grads[D][perm[D - 1]] = 1.0 / h;
                SimplexType { perm, node_offsets, grads }
            })
            .collect::<Vec<SimplexType<D>>>();
        // At most three pairs (D ≤ 3), so eight patterns.
        let mut type_by_order = [0u8; 8];
        for (s, t) in types.iter().enumerate() {
            type_by_order[order_code_of_perm(&t.perm)] = s as u8;
        }
        // `locate` relies on both.
        assert!(D > 2 || (0..types.len()).all(|s| type_by_order[s] as usize == s));
        assert!(cell_stride[0] == 1 && node_stride[0] == 1);
        let mut offsets = [[0u32; MAX_NODES]; 8];
        let mut grads = [[Vector::<D>::zeros(); MAX_NODES]; 8];
        for (s, t) in types.iter().enumerate() {
            offsets[s] = t.node_offsets.map(|o| o as u32);
            grads[s] = t.grads;
        }
        let cell_count: usize = cells.iter().product();
        assert!(cells.iter().all(|&c| c < i32::MAX as usize), "too many cells along an axis");
        assert!(cells.iter().map(|c| c + 1).product::<usize>() <= u32::MAX as usize, "grid too large");
        let base_nodes = (0..cell_count)
            .map(|c| (0..D).map(|d| ((c / cell_stride[d]) % cells[d]) * node_stride[d]).sum::<usize>() as u32)
            .collect();
        GridMesh {
            origin,
            origin_index,
            h,
            inv_h: 1.0 / h,
            cells,
            cell_stride,
            node_stride,
            cells_f: cells.map(|c| c as f64),
            kinds: vec![CellKind::Absent; cell_count],
            types,
            offsets,
            grads,
            base_nodes,
            type_by_order,
        }
    }

    /// Total number of grid cells (present or not).
    pub fn cell_count(&self) -> usize {
        self.kinds.len()
    }
    /// Total number of grid nodes.
    pub fn node_count(&self) -> usize {
        self.cells.iter().map(|c| c + 1).product()
    }
    /// Total number of element slots (`cells × D!`).
    pub fn element_slots(&self) -> usize {
        self.kinds.len() * simplices_per_cell(D)
    }
    /// Volume of every element (h^D / D!).
    pub fn element_volume(&self) -> f64 {
        self.h.powi(D as i32) / simplices_per_cell(D) as f64
    }
    /// Shortest element edge, the length `l_e` of the CFL bound (h for both shapes).
    pub fn min_edge(&self) -> f64 {
        self.h
    }
    /// Smallest altitude of an element (h/√2 for both shapes).
    pub fn min_altitude(&self) -> f64 {
        self.types.iter().flat_map(|t| t.grads[..=D].iter().map(|g| 1.0 / g.norm())).fold(f64::INFINITY, f64::min)
    }

    /// Kind of cell `c`.
    #[inline]
    pub fn kind(&self, c: usize) -> CellKind {
        self.kinds[c]
    }
    /// Sets the kind of cell `c`.
    pub fn set_kind(&mut self, c: usize, k: CellKind) {
        self.kinds[c] = k;
    }

    /// Cell index of integer cell coordinates relative to the grid, if inside.
    #[inline]
    pub fn cell_index(&self, ijk: [i64; D]) -> Option<usize> {
        let mut c = 0;
        for d in 0..D {
            if ijk[d] < 0 || ijk[d] >= self.cells[d] as i64 {
                return None;
            }
            c += ijk[d] as usize * self.cell_stride[d];
        }
        Some(c)
    }
    /// Integer coordinates (relative to the grid) of cell `c`.
    pub fn cell_coords(&self, c: usize) -> [i64; D] {
        let mut out = [0; D];
        for d in 0..D {
            out[d] = ((c / self.cell_stride[d]) % self.cells[d]) as i64;
        }
        out
    }
    /// Kind of the cell at relative coordinates, `Absent` outside the grid.
    pub fn kind_at(&self, ijk: [i64; D]) -> CellKind {
        self.cell_index(ijk).map_or(CellKind::Absent, |c| self.kinds[c])
    }
    /// Lower corner of cell `c`.
    pub fn cell_min(&self, c: usize) -> Vector<D> {
        let ijk = self.cell_coords(c);
        Vector::<D>::from_fn(|d, _| self.origin[d] + ijk[d] as f64 * self.h)
    }
    /// Integer coordinates (relative to the grid) of node `n`.
    pub fn node_coords(&self, n: usize) -> [i64; D] {
        let mut out = [0; D];
        for d in 0..D {
            out[d] = ((n / self.node_stride[d]) % (self.cells[d] + 1)) as i64;
        }
        out
    }
    /// Position of node `n`.
    pub fn node_position(&self, n: usize) -> Vector<D> {
        let ijk = self.node_coords(n);
        Vector::<D>::from_fn(|d, _| self.origin[d] + ijk[d] as f64 * self.h)
    }
    /// Node index of relative integer node coordinates (must be inside).
    pub fn node_index(&self, ijk: [i64; D]) -> usize {
        (0..D).map(|d| ijk[d] as usize * self.node_stride[d]).sum()
    }
    /// First node of cell `c` (its lower corner).
    #[inline]
    fn cell_base_node(&self, c: usize) -> usize {
        self.base_nodes[c] as usize
    }

    /// Cell containing `x` (by floor), without looking at its kind.
    #[inline]
    pub fn cell_of(&self, x: &Vector<D>) -> Option<usize> {
        let mut c = 0;
        for d in 0..D {
            let i = grid_index((x[d] - self.origin[d]) * self.inv_h, self.cells_f[d])?;
            c += i * self.cell_stride[d];
        }
        Some(c)
    }

    /// Locates `x`: its cell, element, nodes and shape function values.
    ///
    /// Returns `None` outside the grid. The cell may be [`CellKind::Absent`];
    /// callers check [`GridMesh::kind`].
    // Always inlined: in 3D the compiler otherwise keeps it out of line, and the
    // large returned value then goes through memory (about a third of a step).
    #[inline(always)]
    pub fn locate(&self, x: &Vector<D>) -> Option<Location> {
        let inv_h = self.inv_h;
        let r: [f64; D] = std::array::from_fn(|d| (x[d] - self.origin[d]) * inv_h);
        // One branch for all axes: the tests are combined without
        // short-circuiting (NaN is outside). In range, truncation equals the
        // floor (see [`grid_index`]).
        let mut inside = true;
        for d in 0..D {
            inside &= (r[d] >= 0.0) & (r[d] < self.cells_f[d]);
        }
        if !inside {
            return None;
        }
        // SAFETY: every `r[d]` is finite and in `[0, cells)`, which fits an
        // `i32` (checked in `new`).
        let i: [i32; D] = std::array::from_fn(|d| unsafe { r[d].to_int_unchecked::<i32>() });
        // The indices are non-negative, so `as u32` widens them for free.
        // The first axis has stride 1 (`new`) in both numberings.
        let mut c = i[0] as u32 as usize;
        let mut base = c;
        for d in 1..D {
            c += i[d] as u32 as usize * self.cell_stride[d];
            base += i[d] as u32 as usize * self.node_stride[d];
        }
        let xi: [f64; D] = std::array::from_fn(|d| r[d] - i[d] as f64);
        // The order of the axes by decreasing local coordinate names the simplex.
        // Masked: the tables have eight rows, so indexing needs no check. Up
        // to two dimensions the table is the identity (one pattern per type).
        let code = order_code(&xi);
        let stype = if D <= 2 { code } else { (self.type_by_order[code & 7] & 7) as usize };
        // The weights are the gaps between the sorted local coordinates.
        let s = sorted_decreasing(xi);
        let mut weights = [0.0; MAX_NODES];
        weights[0] = 1.0 - s[0];
        for k in 1..D {
            weights[k] = s[k - 1] - s[k];
        }
        weights[D] = s[D - 1];
        let off = &self.offsets[stype];
        let mut nodes = [0; MAX_NODES];
        for k in 0..=D {
            nodes[k] = base + off[k] as usize;
        }
        Some(Location { cell: c, elem: c * simplices_per_cell(D) + stype, stype, nodes, weights })
    }

    /// Shape function gradients of simplex type `stype` (first `D+1` used).
    #[inline]
    pub fn grads(&self, stype: usize) -> &[Vector<D>; MAX_NODES] {
        &self.types[stype].grads
    }

    /// Shape function gradients of element `e` (first `D+1` used).
    #[inline]
    pub fn element_grads(&self, e: usize) -> &[Vector<D>; MAX_NODES] {
        &self.grads[e % simplices_per_cell(D)]
    }

    /// Calls `f` with the axis order π of simplex type `s` (`s < D!`), so
    /// that the vertices of the element are the corner path
    /// `0 → e[π0] → e[π0]+e[π1] → …` and its shape gradients are
    /// `∇N_0 = −e[π0]/h`, `∇N_k = (e[π(k−1)] − e[πk])/h`, `∇N_D = e[π(D−1)]/h`.
    ///
    /// Each simplex type gets its own copy of `f` with π a constant, so an
    /// element pass can use that structure (a gradient component is a
    /// difference of two nodal values, a force a column of the stress)
    /// instead of multiplying by the mostly zero gradient vectors.
    #[inline(always)]
    pub(crate) fn with_simplex_perm<R>(&self, s: usize, f: impl FnOnce([usize; D]) -> R) -> R {
        debug_assert!(s < simplices_per_cell(D));
        match s {
            0 => f(kuhn_perm::<D>(0)),
            1 if D >= 2 => f(kuhn_perm::<D>(1)),
            2 if D >= 3 => f(kuhn_perm::<D>(2)),
            3 if D >= 3 => f(kuhn_perm::<D>(3)),
            4 if D >= 3 => f(kuhn_perm::<D>(4)),
            5 if D >= 3 => f(kuhn_perm::<D>(5)),
            _ => unreachable!("simplex type {s} of {} in {D}D", simplices_per_cell(D)),
        }
    }

    /// Nodes of element `e` (first `D+1` used).
    #[inline]
    pub fn element_nodes(&self, e: usize) -> [usize; MAX_NODES] {
        let ns = simplices_per_cell(D);
        let (c, s) = (e / ns, e % ns);
        let base = self.cell_base_node(c);
        let off = &self.offsets[s];
        let mut out = [0; MAX_NODES];
        for k in 0..=D {
            out[k] = base + off[k] as usize;
        }
        out
    }

    /// [`GridMesh::element_nodes`] and the kind of the element's cell, without
    /// bounds checks, for the point passes.
    ///
    /// # Safety
    /// `e < self.element_slots()`.
    #[inline(always)]
    pub(crate) unsafe fn element_unchecked(&self, e: usize) -> ([usize; MAX_NODES], CellKind) {
        // SAFETY: the caller's contract.
        unsafe { (self.element_nodes_unchecked(e), self.element_kind_unchecked(e)) }
    }

    /// The nodes of element `e` (first `D+1` used) without bounds checks:
    /// [`GridMesh::element_unchecked`] without reading the cell's kind, for a
    /// pass that needs the kind only now and then.
    ///
    /// # Safety
    /// `e < self.element_slots()`.
    #[inline(always)]
    pub(crate) unsafe fn element_nodes_unchecked(&self, e: usize) -> [usize; MAX_NODES] {
        let ns = simplices_per_cell(D);
        let (c, s) = (e / ns, e % ns);
        debug_assert!(c < self.base_nodes.len());
        // SAFETY: `c < cell_count` as `e < cell_count * ns`; the table has one entry per cell.
        let base = unsafe { *self.base_nodes.get_unchecked(c) as usize };
        let off = &self.offsets[s];
        let mut out = [0; MAX_NODES];
        for k in 0..=D {
            out[k] = base + off[k] as usize;
        }
        out
    }

    /// Kind of the cell of element `e`, without a bounds check.
    ///
    /// # Safety
    /// `e < self.element_slots()`.
    #[inline(always)]
    pub(crate) unsafe fn element_kind_unchecked(&self, e: usize) -> CellKind {
        let c = e / simplices_per_cell(D);
        debug_assert!(c < self.kinds.len());
        // SAFETY: `c < cell_count` as `e < cell_count * D!`.
        unsafe { *self.kinds.get_unchecked(c) }
    }

    /// [`GridMesh::locate`] for the common case of the position pass: the
    /// location of `x` if it lies in a domain or inflow cell, `None` if it is
    /// outside the grid or in an absent or outflow cell.
    #[inline(always)]
    pub(crate) fn locate_in_domain(&self, x: &Vector<D>) -> Option<Location> {
        let loc = self.locate(x)?;
        debug_assert!(loc.cell < self.kinds.len());
        // SAFETY: `locate` returns only cells with every index `i_d <
        // cells_f[d]`, so `cell = Σ i_d · cell_stride[d] < Π cells[d]`, the
        // length of `kinds` (all three fixed at construction and private).
        let kind = unsafe { *self.kinds.get_unchecked(loc.cell) };
        matches!(kind, CellKind::Domain | CellKind::Inflow(_)).then_some(loc)
    }

    /// The lowest and highest node of the elements `first..=last`: the lower
    /// corner of `first`'s cell and the upper corner of `last`'s (node ids
    /// grow with cell ids, so every node of the elements in between lies in
    /// this range).
    #[inline]
    pub fn node_range_of_elements(&self, first: usize, last: usize) -> (usize, usize) {
        let ns = simplices_per_cell(D);
        let top: usize = self.node_stride.iter().sum();
        (self.cell_base_node(first / ns), self.cell_base_node(last / ns) + top)
    }

    /// Local (unit-cell) vertex coordinates of simplex type `s`.
    pub fn local_vertices(&self, s: usize) -> [Vector<D>; MAX_NODES] {
        let perm = self.types[s].perm;
        let mut v = [Vector::<D>::zeros(); MAX_NODES];
        for k in 1..=D {
            v[k] = v[k - 1];
            v[k][perm[k - 1]] = 1.0;
        }
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Lexicographic rank of a permutation of `0..D` (the order of `permutations`).
    #[inline]
    fn perm_rank<const D: usize>(p: &[usize; D]) -> usize {
        let mut rank = 0;
        let mut fact = 1;
        for i in (0..D).rev() {
            let smaller = (i + 1..D).filter(|&j| p[j] < p[i]).count();
            rank += smaller * fact;
            fact *= D - i;
        }
        rank
    }

    fn full<const D: usize>(n: usize) -> GridMesh<D> {
        let mut m = GridMesh::<D>::new(0.1, [0; D], [n; D]);
        for c in 0..m.cell_count() {
            m.set_kind(c, CellKind::Domain);
        }
        m
    }

    fn check_partition<const D: usize>() {
        let m = full::<D>(3);
        // Weights are a partition of unity, non-negative, and reproduce x linearly.
        let mut seed = 12345u64;
        for _ in 0..2000 {
            let x = Vector::<D>::from_fn(|_, _| {
                seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                (seed >> 11) as f64 / (1u64 << 53) as f64 * 0.3
            });
            let loc = m.locate(&x).unwrap();
            let s: f64 = loc.weights[..=D].iter().sum();
            assert!((s - 1.0).abs() < 1e-12);
            assert!(loc.weights[..=D].iter().all(|&w| w >= -1e-12));
            let mut xr = Vector::<D>::zeros();
            let mut grad_sum = Vector::<D>::zeros();
            for k in 0..=D {
                xr += m.node_position(loc.nodes[k]) * loc.weights[k];
                grad_sum += m.grads(loc.stype)[k];
            }
            assert!((xr - x).norm() < 1e-12, "{xr:?} vs {x:?}");
            assert!(grad_sum.norm() < 1e-9);
            // Gradients reproduce the identity: Σ x_k ⊗ ∇N_k = I.
            let mut id = nalgebra::SMatrix::<f64, D, D>::zeros();
            for k in 0..=D {
                id += m.node_position(loc.nodes[k]) * m.grads(loc.stype)[k].transpose();
            }
            assert!((id - nalgebra::SMatrix::<f64, D, D>::identity()).norm() < 1e-9);
            assert_eq!(m.element_nodes(loc.elem), loc.nodes);
        }
    }

    #[test]
    fn triangles_locate_and_interpolate() {
        check_partition::<2>();
        let m = full::<2>(2);
        assert!((m.min_altitude() - 0.1 / 2f64.sqrt()).abs() < 1e-12);
        assert!((m.element_volume() - 0.005).abs() < 1e-15);
    }

    #[test]
    fn tetrahedra_locate_and_interpolate() {
        check_partition::<3>();
        let m = full::<3>(2);
        assert!((m.min_altitude() - 0.1 / 2f64.sqrt()).abs() < 1e-12);
    }

    /// The simplex a stable insertion sort by decreasing local coordinate names
    /// (the original rule), to check the comparison table against.
    fn sorted_type<const D: usize>(xi: &[f64; D]) -> usize {
        let mut perm = [0usize; D];
        for (d, p) in perm.iter_mut().enumerate() {
            *p = d;
        }
        for i in 1..D {
            let mut j = i;
            while j > 0 && xi[perm[j - 1]] < xi[perm[j]] {
                perm.swap(j - 1, j);
                j -= 1;
            }
        }
        perm_rank(&perm)
    }

    fn check_order_table<const D: usize>() {
        let m = full::<D>(1);
        // Coordinates from a coarse set, so that ties are common.
        let levels = [0.0, 0.25, 0.5, 0.75];
        for code in 0..levels.len().pow(D as u32) {
            let xi: [f64; D] = std::array::from_fn(|d| levels[(code / levels.len().pow(d as u32)) % levels.len()]);
            let x = Vector::<D>::from_fn(|d, _| xi[d] * m.h);
            assert_eq!(m.locate(&x).unwrap().stype, sorted_type(&xi), "{xi:?}");
        }
    }

    #[test]
    fn comparison_table_matches_sorting_with_ties() {
        check_order_table::<2>();
        check_order_table::<3>();
    }

    fn check_simplex_perms<const D: usize>() {
        let m = full::<D>(1);
        for s in 0..simplices_per_cell(D) {
            let perm = m.with_simplex_perm(s, |p| p);
            assert_eq!(perm, m.types[s].perm, "type {s}");
            // The gradients the structured element passes rely on.
            let g = m.grads(s);
            let mut want = [Vector::<D>::zeros(); MAX_NODES];
            want[0][perm[0]] = -1.0 / m.h;
            for k in 1..D {
                want[k][perm[k - 1]] = 1.0 / m.h;
                want[k][perm[k]] = -1.0 / m.h;
            }
            want[D][perm[D - 1]] = 1.0 / m.h;
            assert_eq!(&want[..=D], &g[..=D], "type {s}");
            assert_eq!(m.element_grads(s), g);
        }
    }

    #[test]
    fn simplex_perms_match_the_types() {
        check_simplex_perms::<2>();
        check_simplex_perms::<3>();
    }

    #[test]
    fn outside_is_none() {
        let m = full::<2>(2);
        assert!(m.locate(&Vector::<2>::new(-0.01, 0.1)).is_none());
        assert!(m.locate(&Vector::<2>::new(0.1, 0.2000001)).is_none());
    }
}
