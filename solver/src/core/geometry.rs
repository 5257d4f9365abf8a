//! From domain boxes and openings to a mesh: the grid, the domain cells and
//! the inflow and outflow layers attached outside the domain.
//!
//! The grid is anchored at the coordinate origin: grid lines sit at `k · cell`.
//! Box bounds are snapped to the nearest grid line (a bound that moves is
//! listed in [`Geometry::snapped`], so the report can say so). Openings may
//! end anywhere: a layer cell only partly covered by the opening is seeded
//! over the covered part only, so the inflow discharge is exact.
//!
//! The inputs are in run coordinates ([`GeometryInput`]); naming the scene
//! fields of an error is the caller's business ([`GeometryError`] says which
//! box or opening).

use serde::{Deserialize, Serialize};

use crate::core::mesh::{simplices_per_cell, CellKind, GridMesh, Vector, MAX_NODES};
use crate::core::solids::Shape;

/// A face of the domain's bounding directions: x−, x+, y−, y+, z−, z+.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Face {
    /// x− face.
    Left,
    /// x+ face.
    Right,
    /// y− face.
    Bottom,
    /// y+ face.
    Top,
    /// z− face (3D only).
    Back,
    /// z+ face (3D only).
    Front,
}

impl Face {
    /// Axis normal to the face.
    pub fn axis(self) -> usize {
        match self {
            Face::Left | Face::Right => 0,
            Face::Bottom | Face::Top => 1,
            Face::Back | Face::Front => 2,
        }
    }
    /// +1 if the outward normal points along +axis, −1 otherwise.
    pub fn sign(self) -> f64 {
        match self {
            Face::Right | Face::Top | Face::Front => 1.0,
            _ => -1.0,
        }
    }
}

/// A box of the domain, in run coordinates.
#[derive(Debug, Clone)]
pub struct DomainBox<const D: usize> {
    /// Lower corner (m).
    pub lo: Vector<D>,
    /// Upper corner (m).
    pub hi: Vector<D>,
    /// Axes the scene stated (a 2D box run in 3D states two): only their
    /// bounds are listed as snapped.
    pub stated_axes: usize,
}

/// An inflow or outflow opening on a boundary face, in run coordinates.
#[derive(Debug, Clone)]
pub struct Opening<const D: usize> {
    /// Face the opening lies on.
    pub face: Face,
    /// Lower corner (m); its normal component locates the face.
    pub lo: Vector<D>,
    /// Upper corner (m).
    pub hi: Vector<D>,
}

/// Everything the mesh is built from.
#[derive(Debug, Clone)]
pub struct GeometryInput<const D: usize> {
    /// Cell edge (m).
    pub cell: f64,
    /// The domain: the union of these boxes.
    pub boxes: Vec<DomainBox<D>>,
    /// Inflow openings, in scene order.
    pub inflows: Vec<Opening<D>>,
    /// Outflow openings, in scene order.
    pub outflows: Vec<Opening<D>>,
    /// Solids taken out of the domain, in scene order.
    pub solids: Vec<Shape>,
    /// How the solids' walls are represented on the grid.
    pub solid_method: SolidMethod,
}

/// How a solid's walls are represented on the grid.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SolidMethod {
    /// Cells wholly inside a solid leave the mesh; cells the surface cuts
    /// stay, hold water on their open part only, and the nodes near the
    /// surface take the wall condition with the surface's own normal
    /// ([`crate::core::boundary::solids`]).
    Normal,
    /// Cells whose centre is inside a solid leave the mesh, the others stay
    /// whole: the surface becomes a staircase of grid faces with the
    /// ordinary axis walls (for comparison only).
    Staircase,
}

/// What the solids did to the grid.
#[derive(Debug, Clone, Default)]
pub struct Carving {
    /// Per cell: taken out by a solid whose wall is its own (empty without
    /// solids, false for [`SolidMethod::Staircase`], whose cells simply
    /// leave the mesh).
    pub carved: Vec<bool>,
    /// Per cell: cut by a solid's surface (empty without solids).
    pub cut: Vec<bool>,
    /// Cut elements and the share of their volume outside every solid.
    pub fractions: Vec<(u32, f64)>,
    /// Per cut element (as `fractions`), the shape function values at the
    /// centroid of its open part, in the element's node order (first D + 1
    /// used): `φ V_e N_j(centroid)` is `∫_open N_j dV`, the share of the open
    /// volume that belongs to node `j`.
    pub open_weights: Vec<[f64; MAX_NODES]>,
}

impl Carving {
    /// Whether cell `c` was taken out by a solid.
    pub fn is_carved(&self, c: usize) -> bool {
        self.carved.get(c).copied().unwrap_or(false)
    }
}

/// Which kind of opening an error is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OpeningKind {
    /// An inflow.
    Inflow,
    /// An outflow.
    Outflow,
}

/// A geometry that cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GeometryError {
    /// A box is thinner than one cell along `axis` once snapped to the grid.
    #[error("box {index}: max[{axis}] = {value} is less than one cell ({cell} m) above min[{axis}] after snapping")]
    ThinBox {
        /// Box index.
        index: usize,
        /// Axis.
        axis: usize,
        /// The upper bound as given (m).
        value: f64,
        /// Cell edge (m).
        cell: f64,
    },
    /// An opening overlaps another inflow or outflow.
    #[error("{kind:?} {index} overlaps another opening")]
    Overlap {
        /// Inflow or outflow.
        kind: OpeningKind,
        /// Opening index.
        index: usize,
        /// Its lower corner.
        lo: Vec<f64>,
    },
    /// An opening does not lie on a boundary face of the domain.
    #[error("{kind:?} {index} is not on a {face:?} boundary face (the face coordinate snaps to {snapped} m)")]
    OffBoundary {
        /// Inflow or outflow.
        kind: OpeningKind,
        /// Opening index.
        index: usize,
        /// Its lower corner.
        lo: Vec<f64>,
        /// The face it names.
        face: Face,
        /// Where the face coordinate snaps to (m).
        snapped: f64,
    },
}

/// A box bound moved onto the grid.
#[derive(Debug, Clone, PartialEq)]
pub struct Snap {
    /// Box index.
    pub index: usize,
    /// True for the upper bound, false for the lower.
    pub upper: bool,
    /// Axis.
    pub axis: usize,
    /// The bound as given (m).
    pub given: f64,
    /// The grid line used (m).
    pub used: f64,
}

/// A layer cell and the part of it the opening covers.
#[derive(Debug, Clone)]
pub struct LayerCell<const D: usize> {
    /// Cell index.
    pub cell: usize,
    /// Lower corner of the covered part.
    pub lo: Vector<D>,
    /// Upper corner of the covered part.
    pub hi: Vector<D>,
}

/// One opening's layer of cells outside the domain.
#[derive(Debug, Clone)]
pub struct Layer<const D: usize> {
    /// Face the layer is attached to.
    pub face: Face,
    /// Cells of the layer, each with its covered part.
    pub cells: Vec<LayerCell<D>>,
    /// Domain cells on the other side of the layer's face, one per layer cell.
    pub inner: Vec<usize>,
    /// Opening box in run coordinates.
    pub lo: Vector<D>,
    /// Opening box in run coordinates.
    pub hi: Vector<D>,
}

/// The mesh with its domain and layers marked.
#[derive(Debug, Clone)]
pub struct Geometry<const D: usize> {
    /// The grid with cell kinds set.
    pub mesh: GridMesh<D>,
    /// Layers of the scene's inflows, in order.
    pub inflows: Vec<Layer<D>>,
    /// Layers of the scene's outflows, in order.
    pub outflows: Vec<Layer<D>>,
    /// Box bounds that were moved to the grid.
    pub snapped: Vec<Snap>,
    /// The solids of the input.
    pub solids: Vec<Shape>,
    /// What they did to the grid.
    pub carving: Carving,
}

impl<const D: usize> Geometry<D> {
    /// Builds the grid and marks the domain and the layers.
    pub fn build(input: &GeometryInput<D>) -> Result<Self, GeometryError> {
        let h = input.cell;
        let mut snapped = Vec::new();
        let snap = |x: f64| (x / h).round() as i64;
        let mut boxes: Vec<([i64; D], [i64; D])> = Vec::new();
        for (i, b) in input.boxes.iter().enumerate() {
            let (lo, hi) = (b.lo, b.hi);
            let mut il = [0; D];
            let mut ih = [0; D];
            for d in 0..D {
                il[d] = snap(lo[d]);
                ih[d] = snap(hi[d]);
                for (upper, given, idx) in [(false, lo[d], il[d]), (true, hi[d], ih[d])] {
                    let used = idx as f64 * h;
                    if (used - given).abs() > 1e-9 * h.max(given.abs()) && d < b.stated_axes {
                        snapped.push(Snap { index: i, upper, axis: d, given, used });
                    }
                }
                if ih[d] <= il[d] {
                    return Err(GeometryError::ThinBox { index: i, axis: d, value: hi[d], cell: h });
                }
            }
            boxes.push((il, ih));
        }
        let mut gmin = [i64::MAX; D];
        let mut gmax = [i64::MIN; D];
        for (il, ih) in &boxes {
            for d in 0..D {
                gmin[d] = gmin[d].min(il[d] - 1);
                gmax[d] = gmax[d].max(ih[d] + 1);
            }
        }
        let mut cells = [0usize; D];
        for d in 0..D {
            cells[d] = (gmax[d] - gmin[d]) as usize;
        }
        let mut mesh = GridMesh::<D>::new(h, gmin, cells);
        for (il, ih) in &boxes {
            for_each_cell(il, ih, |ijk| {
                let rel = rel(ijk, &gmin);
                if let Some(c) = mesh.cell_index(rel) {
                    mesh.set_kind(c, CellKind::Domain);
                }
            });
        }
        let carving = carve(&mut mesh, &input.solids, input.solid_method);
        let mut inflows = Vec::new();
        for (i, o) in input.inflows.iter().enumerate() {
            inflows.push(mark_layer(&mut mesh, (OpeningKind::Inflow, i), o, CellKind::Inflow(i as u16))?);
        }
        let mut outflows = Vec::new();
        for (i, o) in input.outflows.iter().enumerate() {
            outflows.push(mark_layer(&mut mesh, (OpeningKind::Outflow, i), o, CellKind::Outflow(i as u16))?);
        }
        fill_outflow_corners(&mut mesh);
        Ok(Geometry { mesh, inflows, outflows, snapped, solids: input.solids.clone(), carving })
    }
}

/// Samples per axis of the unit cube that [`simplex_samples`] folds onto
/// each element of a cell the surface may cut (2D, 3D): 1024 per triangle,
/// 1728 per tetrahedron.
const SAMPLES: [usize; 2] = [32, 12];

/// Calls `f` with points spread uniformly over element `e`: the midpoints of
/// a regular grid of `k`^D points of its cell, each folded onto the element
/// by sorting its coordinates in the element's axis order (a Kuhn simplex is
/// the part of the cell where the coordinates run in that order, and the
/// sort maps the cube onto it with uniform density). Every element has its
/// own `k`^D samples, none shared with a neighbour, so the share of them
/// outside a solid is its open share φ to a few tenths of a percent (a
/// grid of the cell itself puts a row of samples on each diagonal face and
/// gave errors of 5 % of the element volume on a 1:1.5 slope).
pub fn simplex_samples<const D: usize>(mesh: &GridMesh<D>, e: usize, k: usize, mut f: impl FnMut(Vector<D>)) {
    let ns = simplices_per_cell(D);
    let (c, s) = (e / ns, e % ns);
    let v = mesh.local_vertices(s);
    let perm: [usize; D] = std::array::from_fn(|i| (0..D).find(|&d| v[i + 1][d] > v[i][d]).unwrap_or(i));
    let (origin, h) = (mesh.cell_min(c), mesh.h);
    let mut u = [0.0; D];
    for i in 0..k.pow(D as u32) {
        for (d, ud) in u.iter_mut().enumerate() {
            *ud = ((i / k.pow(d as u32)) % k) as f64 + 0.5;
        }
        u.sort_by(|a, b| b.partial_cmp(a).unwrap_or(std::cmp::Ordering::Equal));
        let mut x = origin;
        for (j, &axis) in perm.iter().enumerate() {
            x[axis] += u[j] / k as f64 * h;
        }
        f(x);
    }
}

/// Samples per axis of [`simplex_samples`] in `D` dimensions.
pub fn simplex_sample_count<const D: usize>() -> usize {
    SAMPLES[if D == 3 { 1 } else { 0 }]
}

/// The least exact open share an element keeps; below it the element is
/// closed (share 0, no water seeded in it). With the light nodes deep in a
/// solid free (before [`crate::core::boundary::solids::LIGHT_SUPPORT`]),
/// slivers under a thousandth of an element, kept open, held points that
/// moved at 2–90 mm/s in 2D water at rest, so those were closed; in 3D that
/// closing left the nodes beside them out of balance (4.4 % on one cut,
/// with the light nodes held; 0.25 % closing only under 1e-4). Closing
/// nothing let one point of that cut run at 0.16 m/s; closing up to a
/// hundredth undid the balance in 2D (docs/VALIDATION.md, "Trapezoid at
/// rest, eighth round" and "ninth round").
const MIN_OPEN_SHARE: f64 = 1e-4;

/// The open share and the centroid of the open part of element `e`,
/// exact, for an element that at most one polygon solid overlaps (a
/// triangle, [`Shape::triangle_overlap`]; a tetrahedron and a polygon
/// extruded along z or over a range, [`Shape::tetrahedron_overlap`]);
/// `None` otherwise (several solids in one element, an STL surface, or no exact
/// answer), and also where the exact share is further than two rows of
/// samples from the `sampled` one, a guard against an intersection gone
/// wrong (a closer guard, 0.03, turned away a third of the exact 3D shares
/// of a 1:1 slope that runs along the sample rows). An overlap below a
/// round-off of the element (a solid that only touches it along a face)
/// does not count. The samples alone give a
/// sliver's share and centroid to about a thousandth of the element, which
/// is its whole size: its points then lump their weight and take their
/// pressure where no water is, and the light nodes of the sliver, deep in
/// the solid, are pushed along its surface (docs/VALIDATION.md, "Trapezoid
/// at rest, eighth round").
fn exact_open_part<const D: usize>(
    mesh: &GridMesh<D>,
    solids: &[Shape],
    e: usize,
    sampled: f64,
) -> Option<(f64, Option<Vector<D>>)> {
    let nodes = mesh.element_nodes(e);
    let v: Vec<Vector<D>> = (0..=D).map(|j| mesh.node_position(nodes[j])).collect();
    let whole = mesh.element_volume();
    let overlap = |s: &Shape| -> Option<(f64, [f64; 3])> {
        if D == 2 {
            let (a, c) = s.triangle_overlap(std::array::from_fn(|j| [v[j][0], v[j][1]]))?;
            Some((a, [c[0], c[1], 0.0]))
        } else {
            s.tetrahedron_overlap(std::array::from_fn(|j| [v[j][0], v[j][1], v[j][2]]))
        }
    };
    let mut overlaps = solids.iter().map(overlap).filter(|o| o.is_none_or(|(a, _)| a > 1e-12 * whole));
    let (inside, at) = match (overlaps.next(), overlaps.next()) {
        (None, _) => (0.0, [0.0; 3]),
        (Some(Some(o)), None) => o,
        _ => return None,
    };
    let phi = ((whole - inside) / whole).clamp(0.0, 1.0);
    // A plane through a row of samples flips the whole row (1/k of them).
    if (phi - sampled).abs() > 2.0 / simplex_sample_count::<D>() as f64 {
        return None;
    }
    if phi < MIN_OPEN_SHARE {
        return Some((0.0, None));
    }
    let centre = v.iter().sum::<Vector<D>>() / (D as f64 + 1.0);
    let at = Vector::<D>::from_fn(|d, _| at[d]);
    Some((phi, Some((centre * whole - at * inside) / (whole - inside))))
}

/// Takes the solids out of the domain cells: a cell wholly inside a solid
/// becomes absent; a cell the surface cuts stays, and the share of each of
/// its elements outside every solid, and the centroid of that open part,
/// are measured on samples of the element ([`simplex_samples`]) and then
/// made exact where they can be ([`exact_open_part`]: one polygon per
/// element); with [`SolidMethod::Staircase`] the cell's centre decides
/// instead. A cell whose centre lies farther from every surface than half
/// its diagonal is decided by its centre alone.
fn carve<const D: usize>(mesh: &mut GridMesh<D>, solids: &[Shape], method: SolidMethod) -> Carving {
    if solids.is_empty() {
        return Carving::default();
    }
    let (h, nc, ns) = (mesh.h, mesh.cell_count(), simplices_per_cell(D));
    let mut carving =
        Carving { carved: vec![false; nc], cut: vec![false; nc], fractions: Vec::new(), open_weights: Vec::new() };
    let mut sums = vec![Vector::<D>::zeros(); ns];
    let half_diagonal = 0.5 * h * (D as f64).sqrt() * (1.0 + 1e-9);
    let inside = |x: &Vector<D>| solids.iter().any(|s| s.contains(x));
    let k = simplex_sample_count::<D>();
    let per_element = k.pow(D as u32);
    let mut open = vec![0usize; ns];
    for c in 0..nc {
        if mesh.kind(c) != CellKind::Domain {
            continue;
        }
        let centre = mesh.cell_min(c).add_scalar(0.5 * h);
        let nearest = solids.iter().map(|s| s.project(&centre).distance).fold(f64::INFINITY, f64::min);
        if method == SolidMethod::Staircase || nearest.abs() > half_diagonal {
            if nearest < 0.0 {
                mesh.set_kind(c, CellKind::Absent);
                // A staircase keeps the axis walls of the grid faces.
                carving.carved[c] = method == SolidMethod::Normal;
            }
            continue;
        }
        for (s, (o, m)) in open.iter_mut().zip(sums.iter_mut()).enumerate() {
            (*o, *m) = (0, Vector::<D>::zeros());
            simplex_samples(mesh, c * ns + s, k, |x| {
                if !inside(&x) {
                    *o += 1;
                    *m += x;
                }
            });
        }
        let total: usize = open.iter().sum();
        if total == 0 {
            mesh.set_kind(c, CellKind::Absent);
            carving.carved[c] = true;
        } else if total < ns * per_element {
            carving.cut[c] = true;
            for (s, &o) in open.iter().enumerate() {
                let e = c * ns + s;
                let sampled = (o as f64 / per_element as f64, (o > 0).then(|| sums[s] / o as f64));
                let (phi, centroid) = exact_open_part(mesh, solids, e, sampled.0).unwrap_or(sampled);
                carving.fractions.push((e as u32, phi));
                // The open centroid's weights in the element (its centroid's if
                // nothing is open or the centroid falls outside it, a solid
                // not convex there).
                let mut w = [0.0; MAX_NODES];
                w[..=D].fill(1.0 / (D as f64 + 1.0));
                if let Some(l) = centroid.and_then(|x| mesh.locate(&x)) {
                    if l.elem == e {
                        w = l.weights;
                    }
                }
                carving.open_weights.push(w);
            }
        }
    }
    carving
}

fn rel<const D: usize>(ijk: [i64; D], gmin: &[i64; D]) -> [i64; D] {
    let mut r = [0; D];
    for d in 0..D {
        r[d] = ijk[d] - gmin[d];
    }
    r
}

/// Calls `f` for every integer cell coordinate in `[lo, hi)`.
pub fn for_each_cell<const D: usize>(lo: &[i64; D], hi: &[i64; D], mut f: impl FnMut([i64; D])) {
    if (0..D).any(|d| hi[d] <= lo[d]) {
        return;
    }
    let mut cur = *lo;
    loop {
        f(cur);
        let mut d = 0;
        loop {
            cur[d] += 1;
            if cur[d] < hi[d] {
                break;
            }
            cur[d] = lo[d];
            d += 1;
            if d == D {
                return;
            }
        }
    }
}

fn mark_layer<const D: usize>(
    mesh: &mut GridMesh<D>,
    (kind_of, index): (OpeningKind, usize),
    opening: &Opening<D>,
    kind: CellKind,
) -> Result<Layer<D>, GeometryError> {
    let (face, lo, hi) = (opening.face, opening.lo, opening.hi);
    let h = mesh.h;
    let a = face.axis();
    let gmin = mesh.origin_index;
    let i_face = (lo[a] / h).round() as i64;
    let mut clo = [0i64; D];
    let mut chi = [0i64; D];
    for d in 0..D {
        if d == a {
            let outside = if face.sign() > 0.0 { i_face } else { i_face - 1 };
            clo[d] = outside;
            chi[d] = outside + 1;
        } else {
            clo[d] = (lo[d] / h + 1e-9).floor() as i64;
            chi[d] = (hi[d] / h - 1e-9).ceil() as i64;
        }
    }
    let mut layer = Layer { face, cells: Vec::new(), inner: Vec::new(), lo, hi };
    let mut clash = None;
    for_each_cell(&clo, &chi, |ijk| {
        let r = rel(ijk, &gmin);
        let mut inner = r;
        inner[a] -= face.sign() as i64;
        let (Some(c), Some(ci)) = (mesh.cell_index(r), mesh.cell_index(inner)) else { return };
        if mesh.kind(ci) != CellKind::Domain {
            return;
        }
        match mesh.kind(c) {
            CellKind::Absent => {}
            CellKind::Domain => return,
            _ => {
                clash = Some(c);
                return;
            }
        }
        mesh.set_kind(c, kind);
        let cmin = mesh.cell_min(c);
        let mut sub_lo = cmin;
        let mut sub_hi = cmin.add_scalar(h);
        for d in 0..D {
            if d != a {
                sub_lo[d] = sub_lo[d].max(lo[d]);
                sub_hi[d] = sub_hi[d].min(hi[d]);
            }
        }
        layer.cells.push(LayerCell { cell: c, lo: sub_lo, hi: sub_hi });
        layer.inner.push(ci);
    });
    if clash.is_some() {
        return Err(GeometryError::Overlap { kind: kind_of, index, lo: lo.as_slice().to_vec() });
    }
    if layer.cells.is_empty() {
        return Err(GeometryError::OffBoundary {
            kind: kind_of,
            index,
            lo: lo.as_slice().to_vec(),
            face,
            snapped: i_face as f64 * h,
        });
    }
    Ok(layer)
}

/// Absent cells where two outflow faces meet (the corner cell sharing a face
/// with at least two outflow cells) join the outflow, so a point crossing that
/// corner diagonally is removed rather than lost. Where an outflow face meets a
/// wall nothing is added: the wall's corner node keeps its fixity.
fn fill_outflow_corners<const D: usize>(mesh: &mut GridMesh<D>) {
    let mut add = Vec::new();
    for c in 0..mesh.cell_count() {
        if mesh.kind(c) != CellKind::Absent {
            continue;
        }
        let ijk = mesh.cell_coords(c);
        let mut outflow = None;
        let mut count = 0;
        for d in 0..D {
            for step in [-1i64, 1] {
                let mut n = ijk;
                n[d] += step;
                if let CellKind::Outflow(i) = mesh.kind_at(n) {
                    outflow = Some(i);
                    count += 1;
                }
            }
        }
        if let (Some(i), true) = (outflow, count >= 2) {
            add.push((c, i));
        }
    }
    for (c, i) in add {
        mesh.set_kind(c, CellKind::Outflow(i));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The paper's free overfall: a channel and a drop block, inflow on the
    /// left, outflows on the right and bottom of the block.
    fn overfall<const D: usize>(cell: f64) -> GeometryInput<D> {
        let v = |x: f64, y: f64, z: f64| Vector::<D>::from_fn(|d, _| [x, y, z][d]);
        let t = cell;
        let b = |lo: Vector<D>, hi: Vector<D>| DomainBox { lo, hi, stated_axes: 2 };
        let o = |face, lo, hi| Opening { face, lo, hi };
        GeometryInput {
            cell,
            boxes: vec![b(v(0.0, 0.0, 0.0), v(0.6, 0.21, t)), b(v(0.6, -0.07, 0.0), v(0.75, 0.21, t))],
            inflows: vec![o(Face::Left, v(0.0, 0.0, 0.0), v(0.0, 0.15, t))],
            outflows: vec![
                o(Face::Right, v(0.75, -0.07, 0.0), v(0.75, 0.21, t)),
                o(Face::Bottom, v(0.6, -0.07, 0.0), v(0.75, -0.07, t)),
            ],
            solids: Vec::new(),
            solid_method: SolidMethod::Normal,
        }
    }

    #[test]
    fn overfall_layers_and_snapping() {
        let g = Geometry::<2>::build(&overfall(0.01)).unwrap();
        assert!(g.snapped.is_empty(), "{:?}", g.snapped);
        assert_eq!(g.inflows[0].cells.len(), 15);
        assert_eq!(g.outflows[0].cells.len(), 28);
        assert_eq!(g.outflows[1].cells.len(), 15);
        let domain = (0..g.mesh.cell_count()).filter(|&c| g.mesh.kind(c) == CellKind::Domain).count();
        assert_eq!(domain, 60 * 21 + 15 * 28);
        // The block's lower right corner joins the outflow; the foot of the drop
        // face (outflow meets wall) does not.
        let corner = g.mesh.cell_of(&Vector::<2>::new(0.755, -0.075)).unwrap();
        assert!(matches!(g.mesh.kind(corner), CellKind::Outflow(_)));
        let foot = g.mesh.cell_of(&Vector::<2>::new(0.595, -0.075)).unwrap();
        assert_eq!(g.mesh.kind(foot), CellKind::Absent);
        // Cell 0.02 does not fit 0.75 and −0.07: those bounds snap and are listed.
        let g = Geometry::<2>::build(&overfall(0.02)).unwrap();
        assert!(g.snapped.iter().any(|s| s.index == 1 && s.upper && s.axis == 0));
        // The inflow opening ends mid-cell: the top layer cell is covered to 0.15 only.
        let top = g.inflows[0].cells.iter().map(|c| c.hi[1]).fold(0.0, f64::max);
        assert!((top - 0.15).abs() < 1e-12);
        assert_eq!(g.inflows[0].cells.len(), 8);
    }

    #[test]
    fn overfall_extrudes_in_3d() {
        let g = Geometry::<3>::build(&overfall(0.01)).unwrap();
        assert_eq!(g.mesh.cells[2], 3);
        assert_eq!(g.inflows[0].cells.len(), 15);
    }

    #[test]
    fn opening_off_the_boundary_is_refused() {
        let mut input = overfall::<2>(0.01);
        input.inflows[0].lo[0] = 0.3;
        input.inflows[0].hi[0] = 0.3;
        let e = Geometry::<2>::build(&input).unwrap_err();
        assert!(matches!(e, GeometryError::OffBoundary { kind: OpeningKind::Inflow, index: 0, .. }), "{e:?}");
    }
}
