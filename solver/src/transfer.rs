//! Point ↔ grid transfers: the three passes over the points of one step.
//!
//! * [`map_to_grid`] (step 1): point mass, momentum and volume to the nodes
//!   with the linear shape functions; point volume, mass and pressure·volume
//!   summed per element for the integration and smoothing that follow.
//! * [`update_velocities`] (steps 4–5): `v += Δt Σ N a`, then the updated
//!   momentum is mapped again so the nodal velocities that move the points
//!   come from it (modified update-stress-last).
//! * [`update_positions`] (steps 5–8): `x += Δt Σ N v`, density from the
//!   (smoothed) volumetric strain increment of the element, free-surface and
//!   cavitation rules, and where each point ends up.
//!
//! Each pass splits the points into as many contiguous chunks as there are
//! accumulation buffers (one per thread) and scatters into its own buffer;
//! the buffers are then summed. Points are kept sorted by cell
//! ([`crate::particles::Particles::sort_by_cell`]), so a chunk touches a
//! compact band of nodes; each buffer records that band ([`Span`]), and
//! clearing and summing cost the band, not the whole grid. The points are
//! located afresh in each pass: storing the location (element and weights)
//! was measured and cost as much as it saved. Nothing here allocates once
//! the buffers exist.

use rayon::prelude::*;

use crate::constitutive::Water;
use crate::mesh::{CellKind, GridMesh, Location, Vector};
use crate::particles::Particles;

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

/// One thread's scatter targets. Every buffer is zero outside the span
/// recorded for it, so clearing and summing cost the part of the grid the
/// thread's points touch, not the whole grid.
#[derive(Debug, Clone)]
pub struct Accum<const D: usize> {
    mass: Vec<f64>,
    momentum: Vec<Vector<D>>,
    volume: Vec<f64>,
    /// Nodes written in `mass`, `momentum`, `volume`.
    nodes: Span,
    e_volume: Vec<f64>,
    e_mass: Vec<f64>,
    e_pv: Vec<f64>,
    /// Element slots written in `e_volume`, `e_mass`, `e_pv`.
    elems: Span,
    /// Internal force scatter target ([`crate::integration::internal_force`]).
    pub(crate) force: Vec<Vector<D>>,
    /// Nodes written in `force`.
    pub(crate) force_nodes: Span,
}

impl<const D: usize> Accum<D> {
    /// Buffers sized for `nodes` nodes and `elements` element slots.
    pub fn new(nodes: usize, elements: usize) -> Self {
        Accum {
            mass: vec![0.0; nodes],
            momentum: vec![Vector::<D>::zeros(); nodes],
            volume: vec![0.0; nodes],
            nodes: Span::EMPTY,
            e_volume: vec![0.0; elements],
            e_mass: vec![0.0; elements],
            e_pv: vec![0.0; elements],
            elems: Span::EMPTY,
            force: vec![Vector::<D>::zeros(); nodes],
            force_nodes: Span::EMPTY,
        }
    }

    /// Zeroes the mapping buffers where they were written.
    fn clear_mapping(&mut self) {
        let (n, e) = (self.nodes.range(), self.elems.range());
        self.mass[n.clone()].fill(0.0);
        self.momentum[n.clone()].fill(Vector::<D>::zeros());
        self.volume[n].fill(0.0);
        self.e_volume[e.clone()].fill(0.0);
        self.e_mass[e.clone()].fill(0.0);
        self.e_pv[e].fill(0.0);
        self.nodes = Span::EMPTY;
        self.elems = Span::EMPTY;
    }
}

/// Writes `Σ_t field(acc[t])` into `out` over `span`, which covers every
/// buffer's written span (each buffer is zero outside its own), and zeroes
/// what `out` held from `before` outside `span`. The sum runs in buffer order,
/// as a plain loop over the buffers would.
fn reduce<T, const D: usize>(
    out: &mut [T],
    before: Span,
    span: Span,
    acc: &[Accum<D>],
    zero: T,
    field: impl Fn(&Accum<D>) -> &[T] + Sync,
) where
    T: Copy + Send + Sync + std::ops::Add<Output = T>,
{
    zero_outside(out, before, span, zero);
    let r = span.range();
    if r.is_empty() {
        return;
    }
    let (first, rest) = acc.split_first().expect("at least one buffer");
    if rest.is_empty() {
        out[r.clone()].copy_from_slice(&field(first)[r]);
        return;
    }
    let lo = r.start;
    out[r].par_iter_mut().enumerate().with_min_len(4096).for_each(|(i, o)| {
        let i = lo + i;
        let mut s = field(first)[i];
        for a in rest {
            s = s + field(a)[i];
        }
        *o = s;
    });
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

/// Like [`reduce`], but adds the sum to `out` over `span` and leaves the rest.
pub(crate) fn reduce_add<T, const D: usize>(
    out: &mut [T],
    span: Span,
    acc: &[Accum<D>],
    field: impl Fn(&Accum<D>) -> &[T] + Sync,
) where
    T: Copy + Send + Sync + std::ops::Add<Output = T>,
{
    let r = span.range();
    let lo = r.start;
    out[r].par_iter_mut().enumerate().with_min_len(4096).for_each(|(i, o)| {
        let i = lo + i;
        let mut s = *o;
        for a in acc {
            s = s + field(a)[i];
        }
        *o = s;
    });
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
    /// Internal plus boundary traction forces.
    pub force: Vec<Vector<D>>,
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
            force: z.clone(),
            velocity: z.clone(),
            accel: z,
            active: Span::full(nodes),
        }
    }
}

/// Per-element sums of one step.
#[derive(Debug, Clone)]
pub struct Elements {
    /// Σ V_p of the element's points.
    pub volume: Vec<f64>,
    /// Σ m_p.
    pub mass: Vec<f64>,
    /// Σ V_p p_p.
    pub pv: Vec<f64>,
    /// Volumetric strain increment of the step (smoothed where smoothing applies).
    pub strain: Vec<f64>,
    /// Whether the element counts as filled this step (see [`crate::integration::classify`]).
    pub filled: Vec<bool>,
    /// Element slots that can hold points this step (`volume`, `mass` and `pv`
    /// are zero outside).
    pub active: Span,
}

impl Elements {
    /// Zeroed sums for `n` element slots, all of them active.
    pub fn new(n: usize) -> Self {
        Elements {
            volume: vec![0.0; n],
            mass: vec![0.0; n],
            pv: vec![0.0; n],
            strain: vec![0.0; n],
            filled: vec![false; n],
            active: Span::full(n),
        }
    }
}

/// Contiguous chunk `t` of `k` over `n` items.
#[inline]
fn chunk(n: usize, k: usize, t: usize) -> std::ops::Range<usize> {
    let size = n.div_ceil(k.max(1));
    (t * size).min(n)..((t + 1) * size).min(n)
}

#[inline]
fn locate<const D: usize>(mesh: &GridMesh<D>, x: &Vector<D>) -> Location {
    // Every point was checked to be inside the mesh at the end of the previous step.
    mesh.locate(x).expect("material point outside the grid")
}

/// Step 1: maps points to nodes and sums them per element.
pub fn map_to_grid<const D: usize>(
    mesh: &GridMesh<D>,
    water: &Water,
    parts: &Particles<D>,
    acc: &mut [Accum<D>],
    grid: &mut Grid<D>,
    elems: &mut Elements,
) {
    let n = parts.len();
    let k = acc.len();
    acc.par_iter_mut().enumerate().for_each(|(t, a)| {
        a.clear_mapping();
        let (mut nodes, mut elements) = (Span::EMPTY, Span::EMPTY);
        for i in chunk(n, k, t) {
            let x = &parts.x[i];
            let m = parts.mass[i];
            let rho = parts.density[i];
            let vol = m / rho;
            let mv = parts.v[i] * m;
            let loc = locate(mesh, x);
            for j in 0..=D {
                let (nd, w) = (loc.nodes[j], loc.weights[j]);
                a.mass[nd] += w * m;
                a.momentum[nd] += mv * w;
                a.volume[nd] += w * vol;
            }
            // The first node of an element is its lowest index, the last its highest.
            nodes.cover(loc.nodes[0], loc.nodes[D]);
            elements.cover(loc.elem, loc.elem);
            a.e_volume[loc.elem] += vol;
            a.e_mass[loc.elem] += m;
            a.e_pv[loc.elem] += vol * water.pressure(rho);
        }
        a.nodes = nodes;
        a.elems = elements;
    });
    let nodes = acc.iter().fold(Span::EMPTY, |s, a| s.union(a.nodes));
    let elements = acc.iter().fold(Span::EMPTY, |s, a| s.union(a.elems));
    let zero = Vector::<D>::zeros();
    reduce(&mut grid.mass, grid.active, nodes, acc, 0.0, |a| &a.mass);
    reduce(&mut grid.momentum, grid.active, nodes, acc, zero, |a| &a.momentum);
    reduce(&mut grid.volume, grid.active, nodes, acc, 0.0, |a| &a.volume);
    reduce(&mut elems.volume, elems.active, elements, acc, 0.0, |a| &a.e_volume);
    reduce(&mut elems.mass, elems.active, elements, acc, 0.0, |a| &a.e_mass);
    reduce(&mut elems.pv, elems.active, elements, acc, 0.0, |a| &a.e_pv);
    grid.active = nodes;
    elems.active = elements;
}

/// Steps 4–5: updates point velocities from the nodal accelerations, applies
/// pressure smoothing (points of a filled element take its mean density), and
/// maps the updated momentum back to `grid.momentum`.
#[allow(clippy::too_many_arguments)]
pub fn update_velocities<const D: usize>(
    mesh: &GridMesh<D>,
    parts: &mut Particles<D>,
    accel: &[Vector<D>],
    elems: &Elements,
    smooth_pressure: bool,
    dt: f64,
    acc: &mut [Accum<D>],
    momentum: &mut [Vector<D>],
) {
    let n = parts.len();
    let k = acc.len();
    let size = n.div_ceil(k.max(1)).max(1);
    let x = &parts.x;
    let mass = &parts.mass;
    // Buffers that get no chunk (fewer points than buffers) must not keep
    // the mapping's momentum.
    let used = n.div_ceil(size).min(k);
    // `momentum` holds the mapping's sum over the buffers' spans.
    let before = acc.iter().fold(Span::EMPTY, |s, a| s.union(a.nodes));
    for a in &mut acc[used..] {
        a.momentum[a.nodes.range()].fill(Vector::<D>::zeros());
    }
    parts.v.par_chunks_mut(size).zip(parts.density.par_chunks_mut(size)).zip(acc.par_iter_mut()).enumerate().for_each(
        |(t, ((v, rho), a))| {
            a.momentum[a.nodes.range()].fill(Vector::<D>::zeros());
            let mut nodes = a.nodes;
            let start = t * size;
            for (i, (v, rho)) in v.iter_mut().zip(rho.iter_mut()).enumerate() {
                let p = start + i;
                let loc = locate(mesh, &x[p]);
                let mut dv = Vector::<D>::zeros();
                for j in 0..=D {
                    dv += accel[loc.nodes[j]] * loc.weights[j];
                }
                *v += dv * dt;
                if smooth_pressure && elems.filled[loc.elem] {
                    *rho = elems.mass[loc.elem] / elems.volume[loc.elem];
                }
                let mv = *v * mass[p];
                for j in 0..=D {
                    a.momentum[loc.nodes[j]] += mv * loc.weights[j];
                }
                nodes.cover(loc.nodes[0], loc.nodes[D]);
            }
            // The points have not moved since the mapping, so this is the
            // mapping's span; the union keeps the invariant if that changes.
            a.nodes = nodes;
        },
    );
    let span = acc.iter().fold(Span::EMPTY, |s, a| s.union(a.nodes));
    reduce(momentum, before, span, acc, Vector::<D>::zeros(), |a| &a.momentum);
}

/// What the position pass saw, for the stability monitor and the report.
#[derive(Debug, Clone, Copy)]
pub struct PassStats {
    /// Largest squared speed and its point.
    pub max_speed2: (f64, usize),
    /// Smallest density and its point.
    pub min_density: (f64, usize),
    /// Largest density and its point.
    pub max_density: (f64, usize),
    /// First point with a non-finite position, velocity or density.
    pub non_finite: Option<usize>,
    /// Number of points flagged (removed by an outflow or outside the mesh).
    pub flagged: usize,
    /// First point that left the mesh where no outflow is.
    pub escaped: Option<usize>,
    /// Points put back on a wall at a re-entrant corner.
    pub projected: usize,
}

impl PassStats {
    fn empty() -> Self {
        PassStats {
            max_speed2: (0.0, usize::MAX),
            min_density: (f64::INFINITY, usize::MAX),
            max_density: (f64::NEG_INFINITY, usize::MAX),
            non_finite: None,
            flagged: 0,
            escaped: None,
            projected: 0,
        }
    }
    fn merge(a: Self, b: Self) -> Self {
        let pick_max = |x: (f64, usize), y: (f64, usize)| if y.0 > x.0 { y } else { x };
        let pick_min = |x: (f64, usize), y: (f64, usize)| if y.0 < x.0 { y } else { x };
        PassStats {
            max_speed2: pick_max(a.max_speed2, b.max_speed2),
            min_density: pick_min(a.min_density, b.min_density),
            max_density: pick_max(a.max_density, b.max_density),
            non_finite: match (a.non_finite, b.non_finite) {
                (Some(x), Some(y)) => Some(x.min(y)),
                (x, y) => x.or(y),
            },
            flagged: a.flagged + b.flagged,
            escaped: match (a.escaped, b.escaped) {
                (Some(x), Some(y)) => Some(x.min(y)),
                (x, y) => x.or(y),
            },
            projected: a.projected + b.projected,
        }
    }
}

/// Flag of a point that left the mesh where there is no outflow.
pub const FLAG_ESCAPED: u8 = u8::MAX;

/// Inputs of the position pass that do not change during it.
pub struct PositionInputs<'a, const D: usize> {
    /// The mesh.
    pub mesh: &'a GridMesh<D>,
    /// Material constants.
    pub water: &'a Water,
    /// Nodal velocities with conditions applied.
    pub velocity: &'a [Vector<D>],
    /// Mapped nodal point volume.
    pub node_volume: &'a [f64],
    /// Full volume share of each node.
    pub full_volume: &'a [f64],
    /// Element sums of the step (volume and strain increment).
    pub elems: &'a Elements,
    /// Fill ratio under which a point of a partly filled element is on the free surface.
    pub free_surface_fill: f64,
    /// Time step.
    pub dt: f64,
}

/// Steps 5–8: moves the points, updates density, applies the free-surface and
/// cavitation rules, and flags points that entered an outflow (flag = outflow
/// id + 1) or left the mesh ([`FLAG_ESCAPED`]).
pub fn update_positions<const D: usize>(
    inp: &PositionInputs<'_, D>,
    parts: &mut Particles<D>,
    flags: &mut Vec<u8>,
) -> PassStats {
    let n = parts.len();
    flags.clear();
    flags.resize(n, 0);
    let mesh = inp.mesh;
    let v = &parts.v;
    parts
        .x
        .par_iter_mut()
        .zip(parts.density.par_iter_mut())
        .zip(flags.par_iter_mut())
        .enumerate()
        .with_min_len(2048)
        .fold(PassStats::empty, |mut st, (i, ((x, rho), flag))| {
            let loc = locate(mesh, x);
            let mut vn = Vector::<D>::zeros();
            for j in 0..=D {
                vn += inp.velocity[loc.nodes[j]] * loc.weights[j];
            }
            let old = *x;
            *x += vn * inp.dt;
            let e = loc.elem;
            let mut r = inp.water.compress(*rho, inp.elems.strain[e]);
            let in_domain = matches!(mesh.kind(loc.cell), CellKind::Domain);
            // The fill ratio (three divisions) is only needed in partly filled elements.
            if in_domain && !inp.elems.filled[e] && fill_ratio(inp, &loc) < inp.free_surface_fill {
                // Free surface: no pressure (keep an expansion, drop a compression).
                r = r.min(inp.water.rho0);
            }
            *rho = r;
            let s2 = v[i].norm_squared();
            if !(s2.is_finite() && r.is_finite() && x.iter().all(|c| c.is_finite())) {
                st.non_finite = Some(st.non_finite.map_or(i, |k: usize| k.min(i)));
                return st;
            }
            if s2 > st.max_speed2.0 {
                st.max_speed2 = (s2, i);
            }
            if r < st.min_density.0 {
                st.min_density = (r, i);
            }
            if r > st.max_density.0 {
                st.max_density = (r, i);
            }
            match destination(mesh, &old, x) {
                Destination::Stay => {}
                Destination::Projected => st.projected += 1,
                Destination::Outflow(id) => {
                    *flag = id as u8 + 1;
                    st.flagged += 1;
                }
                Destination::Escaped => {
                    *flag = FLAG_ESCAPED;
                    st.flagged += 1;
                    st.escaped = Some(st.escaped.map_or(i, |k: usize| k.min(i)));
                }
            }
            st
        })
        .reduce(PassStats::empty, PassStats::merge)
}

/// Nodal fill ratio (mapped point volume over the node's full share)
/// interpolated to a point; nodes without a full share count as full.
#[inline]
fn fill_ratio<const D: usize>(inp: &PositionInputs<'_, D>, loc: &Location) -> f64 {
    let mut fill = 0.0;
    for j in 0..=D {
        let nd = loc.nodes[j];
        let full = inp.full_volume[nd];
        fill += loc.weights[j] * if full > 0.0 { inp.node_volume[nd] / full } else { 1.0 };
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
