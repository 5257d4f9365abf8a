//! The point pass: the one pass over the points of a step.
//!
//! For every point, in order: velocity `v += Δt Σ N a` (the nodal side of
//! this update is the momentum remap), position `x += Δt Σ N v`, density
//! (the element's smoothed density in a filled element under pressure
//! smoothing, else compressed by the element's strain increment; clamped at
//! cavitation; reset on the free surface), where the point ends up (a point
//! that cut a re-entrant corner is put back on the wall; one in an outflow
//! cell is flagged for removal, one that left the mesh is flagged for the
//! monitor), and finally the mapping of the moved point for the next step
//! at its new location. Fusing the mapping into the pass saves a pass over
//! the points and a location.
//!
//! Each thread takes a contiguous chunk of points and its own scatter buffer.
//! A chunk is moved and mapped in blocks small enough to stay in the
//! first-level cache, by two loops that each keep their values in registers.
//! The rare cases (a point that did not land in a domain or inflow cell, a
//! non-finite value) are settled after a block's loop, out of line.

use rayon::prelude::*;

use crate::core::boundary::walls::{destination, Destination};
use crate::core::boundary::SolidWalls;
use crate::core::fields::{Accum, ElemSum, Elements, NodeSum, Span};
use crate::core::locations::{locate, Locations};
use crate::core::mapping::scatter_point;
use crate::core::mesh::{CellKind, GridMesh, Vector, MAX_NODES};
use crate::core::particles::Particles;
use crate::core::unchecked::{at, at_mut, covers};
use crate::core::water::{at_free_surface, Water};

/// What the point pass saw, for the stability monitor and the report.
/// Only the extremes are kept: the monitor looks for the offending point
/// itself, in the rare step that fails.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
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
    /// Nothing seen yet.
    pub fn empty() -> Self {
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

/// Inputs of the point pass that do not change during it.
pub struct PointPassInputs<'a, const D: usize> {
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
    /// The solids' walls, if there are solids: points that entered one are put back on it.
    pub solids: Option<&'a SolidWalls<D>>,
    /// Point shifting, if on: the shift of the points of each element
    /// ([`crate::core::shifting::element_shifts`]).
    pub shifting: Option<&'a [Vector<D>]>,
    /// Time step.
    pub dt: f64,
}

/// The point pass: updates the points' velocities, moves them, updates their
/// density (pressure smoothing, compression, cavitation and free-surface
/// rules), flags points that entered an outflow (flag = outflow id + 1) or
/// left the mesh ([`FLAG_ESCAPED`]), and maps every point that stays into
/// the scatter buffers at its new location, which it keeps in `locs`.
/// Flagged points are not mapped: they are removed before the next step.
pub fn point_pass<const D: usize>(
    inp: &PointPassInputs<'_, D>,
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
    covers(&elems.detached, ne, "detached elements");
    covers(&elems.compression, ne, "element compression");
    covers(&elems.smoothed_density, ne, "smoothed densities");
    if let Some(shifts) = inp.shifting {
        covers(shifts, ne, "element shifts");
    }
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
                // SAFETY: the elements in `elem` are elements of `mesh`
                // (`locs.check` above; the pass keeps only ids `locate`
                // returned), and the node and element fields of `inp` cover
                // the mesh (the `covers` checks above).
                let any_flagged = unsafe { move_block(inp, block, &mut st) };
                if let Some(solids) = inp.solids {
                    let b = b.clone();
                    keep_out_of_solids(
                        mesh,
                        solids,
                        &mut x[b.clone()],
                        &mut elem[b.clone()],
                        &mut weights[b.clone()],
                        &flags[b],
                        &mut st,
                    );
                }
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

/// Points per block of [`point_pass`]: about 40 kB of point data.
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

/// The point pass for one block: updates the points' velocities, moves the
/// points, updates their density, and leaves the new location of every point
/// that stays in `elem`/`weights`; points that leave are flagged instead.
/// Returns whether any point of the block is flagged.
///
/// The loop runs by index over the block's fields (one length check for
/// all of them) and keeps its sums and extremes in locals. A point that does
/// not land in a domain or inflow cell is only marked ([`PENDING`], its old
/// position and location kept) and settled after the loop ([`settle_block`]),
/// so that the common case makes no call and keeps its values in registers.
///
/// # Safety
/// Every entry of `b.elem` is an element of `inp.mesh`, and `inp.velocity`,
/// `inp.accel`, `inp.node_volume`, `inp.full_volume`, the element fields
/// of `inp.elems` and `inp.shifting` cover the mesh's nodes and element slots.
#[inline(always)]
unsafe fn move_block<const D: usize>(inp: &PointPassInputs<'_, D>, b: Block<'_, D>, st: &mut PassStats) -> bool {
    let (mesh, water, elems) = (inp.mesh, inp.water, inp.elems);
    let (velocity, accel, filled, compression, smoothed) =
        (inp.velocity, inp.accel, &elems.filled[..], &elems.compression[..], &elems.smoothed_density[..]);
    let detached = &elems.detached[..];
    let (dt, smooth_pressure, free_surface_fill) = (inp.dt, inp.smooth_pressure, inp.free_surface_fill);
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
        // SAFETY: `e` is an element of `mesh` and its nodes are nodes of
        // `mesh`, which the node and element fields cover (the contract).
        let (nd, vn, an, filled) = unsafe {
            let nd = mesh.element_nodes_unchecked(e);
            (nd, gather(velocity, &nd, lw), gather(accel, &nd, lw), *at(filled, e))
        };
        // A detached point (spray) takes the nodal velocity (for a point
        // alone around its nodes, its own plus gravity and wall contact);
        // the others are updated from the nodal accelerations (the nodal side
        // of this update is the momentum remap). Then the move.
        // SAFETY: `e` is an element of `mesh`, see above.
        let spray = !filled && unsafe { *at(detached, e) };
        if spray {
            *v = vn;
        } else {
            *v += an * dt;
        }
        let mut to = *x + vn * dt;
        if let Some(shifts) = inp.shifting {
            // SAFETY: `e` is an element of `mesh`, which the shifts cover (the contract).
            to += unsafe { *at(shifts, e) };
        }

        let mut r = if smooth_pressure && filled {
            // SAFETY: `e` is an element of `mesh`, see above.
            unsafe { *at(smoothed, e) }
        } else {
            // SAFETY: `e` is an element of `mesh`, see above.
            water.compress(*rho, unsafe { *at(compression, e) })
        };
        if spray {
            r = water.detached();
        } else if !filled
            // The fill ratio (three divisions) is only needed in partly filled elements.
            // SAFETY: `e` is an element of `mesh`, see above.
            && matches!(unsafe { mesh.element_kind_unchecked(e) }, CellKind::Domain)
            && at_free_surface(fill_ratio(inp, &nd, lw), free_surface_fill)
        {
            r = water.free_surface(r);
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
    inp: &PointPassInputs<'_, D>,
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
        // The step `move_block` made, again (the same operations, so the same
        // value). The element is looked up with a check: this path is rare.
        let e = *le as usize;
        let nodes = mesh.element_nodes(e);
        // SAFETY: the nodes of an element of `mesh`, which the velocities cover (asserted above).
        let vn = unsafe { gather(inp.velocity, &nodes, lw) };
        let mut to = *x + vn * inp.dt;
        if let Some(shifts) = inp.shifting {
            to += shifts[e];
        }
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

/// After [`move_block`] (scenes with solids only): every point of the block
/// that stays and entered a solid is put back on its surface
/// ([`SolidWalls::keep_out`]) and located again; counted with the projected
/// points.
#[cold]
#[inline(never)]
fn keep_out_of_solids<const D: usize>(
    mesh: &GridMesh<D>,
    solids: &SolidWalls<D>,
    x: &mut [Vector<D>],
    elem: &mut [u32],
    weights: &mut [[f64; MAX_NODES]],
    flags: &[u8],
    st: &mut PassStats,
) {
    let points = x.iter_mut().zip(elem.iter_mut().zip(weights.iter_mut()));
    for ((x, (le, lw)), &flag) in points.zip(flags) {
        if flag != 0 {
            continue;
        }
        let e = *le as usize;
        let nodes = mesh.element_nodes(e);
        let before = *x;
        if solids.keep_out(e, &nodes, lw, x) {
            match mesh.locate_in_domain(x) {
                Some(loc) => {
                    *le = loc.elem as u32;
                    lw[..=D].copy_from_slice(&loc.weights[..=D]);
                    st.projected += 1;
                }
                // The surface point is not in the domain: the point stays.
                None => *x = before,
            }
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

/// The mapping for one block of moved points: maps every unflagged point at its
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
fn fill_ratio<const D: usize>(inp: &PointPassInputs<'_, D>, nodes: &[usize; MAX_NODES], w: &[f64; MAX_NODES]) -> f64 {
    let mut fill = 0.0;
    for j in 0..=D {
        let nd = nodes[j];
        let full = inp.full_volume[nd];
        fill += w[j] * if full > 0.0 { inp.node_volume[nd] / full } else { 1.0 };
    }
    fill
}
