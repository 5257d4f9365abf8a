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
//! compact set of nodes. Nothing here allocates once the buffers exist.

use rayon::prelude::*;

use crate::constitutive::Water;
use crate::mesh::{CellKind, GridMesh, Location, Vector};
use crate::particles::Particles;

/// One thread's scatter targets.
#[derive(Debug, Clone, Default)]
pub struct Accum<const D: usize> {
    mass: Vec<f64>,
    momentum: Vec<Vector<D>>,
    volume: Vec<f64>,
    e_volume: Vec<f64>,
    e_mass: Vec<f64>,
    e_pv: Vec<f64>,
}

impl<const D: usize> Accum<D> {
    /// Buffers sized for `nodes` nodes and `elements` element slots.
    pub fn new(nodes: usize, elements: usize) -> Self {
        Accum {
            mass: vec![0.0; nodes],
            momentum: vec![Vector::<D>::zeros(); nodes],
            volume: vec![0.0; nodes],
            e_volume: vec![0.0; elements],
            e_mass: vec![0.0; elements],
            e_pv: vec![0.0; elements],
        }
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
    /// Internal plus boundary traction forces.
    pub force: Vec<Vector<D>>,
    /// Velocity with the kinematic conditions applied.
    pub velocity: Vec<Vector<D>>,
    /// Acceleration with the kinematic conditions applied.
    pub accel: Vec<Vector<D>>,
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
}

impl Elements {
    /// Zeroed sums for `n` element slots.
    pub fn new(n: usize) -> Self {
        Elements {
            volume: vec![0.0; n],
            mass: vec![0.0; n],
            pv: vec![0.0; n],
            strain: vec![0.0; n],
            filled: vec![false; n],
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

/// Sums buffers `1..` into `out`, element by element, in parallel.
fn reduce_into<T: Copy + Send + Sync + std::ops::Add<Output = T>>(out: &mut [T], first: &[T], rest: &[&[T]]) {
    out.par_iter_mut().enumerate().with_min_len(4096).for_each(|(i, o)| {
        let mut s = first[i];
        for r in rest {
            s = s + r[i];
        }
        *o = s;
    });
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
        a.mass.fill(0.0);
        a.momentum.fill(Vector::<D>::zeros());
        a.volume.fill(0.0);
        a.e_volume.fill(0.0);
        a.e_mass.fill(0.0);
        a.e_pv.fill(0.0);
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
            a.e_volume[loc.elem] += vol;
            a.e_mass[loc.elem] += m;
            a.e_pv[loc.elem] += vol * water.pressure(rho);
        }
    });
    let (first, rest) = acc.split_first().expect("at least one buffer");
    macro_rules! reduce {
        ($out:expr, $f:ident) => {{
            let others: Vec<&[_]> = rest.iter().map(|a| a.$f.as_slice()).collect();
            reduce_into(&mut $out, &first.$f, &others);
        }};
    }
    if rest.is_empty() {
        grid.mass.copy_from_slice(&first.mass);
        grid.momentum.copy_from_slice(&first.momentum);
        grid.volume.copy_from_slice(&first.volume);
        elems.volume.copy_from_slice(&first.e_volume);
        elems.mass.copy_from_slice(&first.e_mass);
        elems.pv.copy_from_slice(&first.e_pv);
    } else {
        reduce!(grid.mass, mass);
        reduce!(grid.momentum, momentum);
        reduce!(grid.volume, volume);
        reduce!(elems.volume, e_volume);
        reduce!(elems.mass, e_mass);
        reduce!(elems.pv, e_pv);
    }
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
    parts.v.par_chunks_mut(size).zip(parts.density.par_chunks_mut(size)).zip(acc.par_iter_mut()).enumerate().for_each(
        |(t, ((v, rho), a))| {
            a.momentum.fill(Vector::<D>::zeros());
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
            }
        },
    );
    // Only the buffers that received a chunk hold this pass's momentum.
    let used = n.div_ceil(size).min(k);
    match used {
        0 => momentum.fill(Vector::<D>::zeros()),
        1 => momentum.copy_from_slice(&acc[0].momentum),
        _ => {
            let (first, rest) = acc[..used].split_first().expect("at least one buffer");
            let others: Vec<&[Vector<D>]> = rest.iter().map(|a| a.momentum.as_slice()).collect();
            reduce_into(momentum, &first.momentum, &others);
        }
    }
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
            let mut fill = 0.0;
            for j in 0..=D {
                let nd = loc.nodes[j];
                let w = loc.weights[j];
                vn += inp.velocity[nd] * w;
                let full = inp.full_volume[nd];
                fill += w * if full > 0.0 { inp.node_volume[nd] / full } else { 1.0 };
            }
            let old = *x;
            *x += vn * inp.dt;
            let e = loc.elem;
            let mut r = inp.water.compress(*rho, inp.elems.strain[e]);
            let in_domain = matches!(mesh.kind(loc.cell), CellKind::Domain);
            if in_domain && !inp.elems.filled[e] && fill < inp.free_surface_fill {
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
