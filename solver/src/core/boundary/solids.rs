//! The walls of solids of any shape ([`crate::core::solids`]) on the fixed
//! grid: the separable slip / no-slip condition of
//! [`crate::core::boundary::walls`] along the surface's own normal.
//!
//! A cell wholly inside a solid has left the mesh; a cell the surface cuts
//! stays and holds water on its open part (its elements count in the nodes'
//! full volume with their open share, and its filled elements are
//! integrated with their open volume `φ V_e`,
//! [`crate::core::force::cut_element_correction`]).
//! Every node of a present cell on or inside a solid's surface, and every
//! node of a cut cell whose signed distance to a solid is at most `reach`
//! (in cells; nodes inside the solid have negative distances), is a
//! **solid node**: it takes the wall condition with the normal of the
//! nearest surface point, [`crate::core::boundary::walls::apply_wall_normal`]
//! (a node inside the solid, with the direction in which the water of its
//! cells presses it, [`open_support`]).
//! A node on a corner where a polygon solid is convex (the brink of an
//! overfall, the crest edge of a dyke), or on a convex edge of a triangle
//! surface, takes the condition of both faces that meet there,
//! [`apply_corner`]: it may move along either face or away from both, but
//! not into the solid's wedge (held on both faces when still and driven
//! into it, sliding along the nearer face when moving). So does a node of
//! a cut cell whose cells hold such corners between grid lines
//! ([`Shape::support_faces`]): the water presses it through both faces.
//! A node on a convex vertex of a triangle surface takes all the faces
//! that meet there ([`apply_vertex`]), and a node whose cells hold convex
//! edges of a triangle surface between grid lines takes the faces there
//! that press it ([`Shape::support_cone`], [`apply_spread`]).
//! Left free (as it still is with a bilateral contact), a corner node let
//! the water next to a dyke's upstream crest edge be driven into the slope
//! below it; put back on the surface
//! there, a clump of points gathered at one spot and the head over the
//! crest rose from +12 % to +17 % (docs/VALIDATION.md).
//!
//! All of it is computed once when the run is set up. During a step the solid
//! nodes are a list processed after the regular pass over the nodes (which
//! has applied the axis walls and the inflows), and the points that end a
//! step in a cut cell within a quarter cell of the surface (the signed
//! distance interpolated from the nodes) are tested against the solids and
//! put back on the surface if they entered one ([`SolidWalls::keep_out`]). A
//! scene without solids has empty lists and pays one test per step and
//! block of points.

use crate::core::boundary::walls::{apply_wall_normal, still_before, Contact, NodeConditions, WallKind};
use crate::core::geometry::Geometry;
use crate::core::mesh::{simplices_per_cell, Vector, MAX_NODES};
use crate::core::solids::{Projection, Shape};

/// A node that takes a solid's wall condition.
#[derive(Debug, Clone, Copy)]
pub struct SolidNode<const D: usize> {
    /// Node id.
    pub node: u32,
    /// Unit normal of the nearest surface point, into the solid.
    pub normal: Vector<D>,
    /// On a convex vertex of a polygon: the normal into the solid of the
    /// second face that meets there (`normal` is the first's). See
    /// [`apply_corner`].
    pub corner: Option<Vector<D>>,
    /// On a convex vertex of a triangle surface where three faces or more
    /// meet: where their normals are in [`SolidWalls::vertex_faces`]
    /// (first, count); `normal` is their mean. See [`apply_vertex`].
    pub vertex: Option<[u32; 2]>,
    /// The faces of `vertex` lie in the node's support, around edges
    /// between grid lines, not at the node: the node takes
    /// [`apply_spread`] instead of [`apply_vertex`].
    pub spread: bool,
    /// Signed distance to the surface (m), negative inside.
    pub distance: f64,
    /// The nearest surface point.
    pub surface: Vector<D>,
    /// Index of the solid.
    pub solid: u32,
    /// Held still, whatever its velocity: inside the solid with less than
    /// [`LIGHT_SUPPORT`] of a full node's open volume around it.
    pub fixed: bool,
}

/// The solids' walls of a run.
#[derive(Debug, Clone)]
pub struct SolidWalls<const D: usize> {
    shapes: Vec<Shape>,
    /// Along the wall, per solid.
    walls: Vec<WallKind>,
    contact: Contact,
    /// The solid nodes, by node id.
    pub nodes: Vec<SolidNode<D>>,
    /// The faces' normals of the nodes on vertices ([`SolidNode::vertex`]).
    pub vertex_faces: Vec<Vector<D>>,
    /// Per cell: cut by a surface (empty without solids).
    cut: Vec<bool>,
    /// Per node: signed distance to the nearest solid, for the nodes of cut
    /// cells (infinite elsewhere; empty without solids).
    distance: Vec<f64>,
    /// Elements of the cut cells and their open share of the element volume.
    pub cut_elements: Vec<(u32, f64)>,
    /// Per element slot, its open share for the per-element loops (1 where
    /// no solid cuts it; empty when no element is cut).
    pub open_share: Vec<f64>,
    /// Cell edge (m).
    h: f64,
}

/// The open volume around a node, as a share of a full node's (`h^D`),
/// under which a node inside a solid is held still ([`SolidNode::fixed`]).
///
/// Why: such a node's mass and force come from slivers of water a few
/// thousandths of an element in size. At rest they balance to round-off
/// only when every open part around the node holds water; where a sliver
/// next to it was closed (or holds its water a little off), what is left
/// is a force that does not point along the wall's normal, on a mass a
/// millionth of a full node's, and the node ran along the slope at
/// thousands of m/s² and dragged the sliver's points with it. On the
/// trapezoid at rest in 3D holding them took the pressure error on two
/// cuts from 24 % and 1.9 % to 0.25 % and 0.27 %, and a third, which broke
/// down, to 0.01 %. Ten times the share held the pressure closer (0.05 %
/// and 0.04 %) but held enough water along a 3D slope to slow the slope
/// slide by 0.9 %; at this share the slide reads within 0.02 % of before
/// and the dyke and the ramp-crest weir to the digit (docs/VALIDATION.md,
/// "Trapezoid at rest, ninth round").
pub const LIGHT_SUPPORT: f64 = 0.001;

/// Per node, from the present elements around it (one pass): its open
/// volume, each element's open share of its volume split equally among
/// its nodes; and `Σ_e φ_e V_e ∇N`, the direction of the force a uniform
/// pressure in the water around the node puts on it (zero where water
/// surrounds it, into the solid next to one).
fn open_support<const D: usize>(geo: &Geometry<D>) -> (Vec<f64>, Vec<Vector<D>>) {
    let mesh = &geo.mesh;
    let ns = simplices_per_cell(D);
    let share: std::collections::HashMap<u32, f64> = geo.carving.fractions.iter().copied().collect();
    let ve = mesh.element_volume();
    let mut support = vec![0.0; mesh.node_count()];
    let mut pressed = vec![Vector::<D>::zeros(); mesh.node_count()];
    for c in (0..mesh.cell_count()).filter(|&c| mesh.kind(c).present()) {
        for e in c * ns..(c + 1) * ns {
            let open = share.get(&(e as u32)).copied().unwrap_or(1.0) * ve;
            let (nodes, grads) = (mesh.element_nodes(e), mesh.element_grads(e));
            for j in 0..=D {
                support[nodes[j]] += open / (D as f64 + 1.0);
                pressed[nodes[j]] += grads[j] * open;
            }
        }
    }
    (support, pressed)
}

/// Appends a node's faces (normals into the solid) to `all`, the faces of
/// every vertex and spread node: their mean normal, which stands for the
/// node's normal, and the node's range in `all` (first, count).
fn keep_faces<const D: usize>(all: &mut Vec<Vector<D>>, faces: Vec<Vector<D>>) -> (Vector<D>, Option<[u32; 2]>) {
    let normal = faces.iter().sum::<Vector<D>>().normalize();
    let range = [all.len() as u32, faces.len() as u32];
    all.extend(faces);
    (normal, Some(range))
}

/// The nearest of several solids to `x` (the one it is deepest in, if any):
/// the solid's index and the projection.
pub fn nearest<const D: usize>(shapes: &[Shape], x: &Vector<D>) -> Option<(usize, Projection<D>)> {
    shapes
        .iter()
        .enumerate()
        .map(|(i, s)| (i, s.project(x)))
        .min_by(|a, b| a.1.distance.partial_cmp(&b.1.distance).unwrap_or(std::cmp::Ordering::Equal))
}

/// Holds the axes `mask` of `v`, which a solid's slip wall with normal `n`
/// has already taken the normal part off if `touching`: then `v` keeps only
/// what is free of both, its projection on the directions normal to `n` and
/// to every held axis. Zeroing the axes after the normal part was taken off
/// would give the normal part back (at the toe of a slope on the box floor,
/// `(v_x, 0)` with `v_x` into the slope: the corner node slid into the bank).
#[inline]
fn hold_both<const D: usize>(touching: bool, n: &Vector<D>, mask: u8, v: &mut Vector<D>) {
    NodeConditions::hold(mask, v);
    if !touching || mask == 0 {
        return;
    }
    // The normal without its held axes, orthogonal to them: what is left of
    // the wall's constraint once they are held.
    let mut m = *n;
    NodeConditions::hold(mask, &mut m);
    let len = m.norm();
    if len > 1e-9 {
        let m = m / len;
        *v -= m * v.dot(&m);
    }
}

/// The wall condition at a convex corner of a solid, faces with normals
/// `n` and `m` into the solid, on a velocity `v`: in contact when `v` points
/// into the solid's wedge there (`v·n ≥ 0` and `v·m ≥ 0`), and then a slip
/// wall takes off the smaller of the two normal parts (the nearest velocity
/// along one face, which leaves the wedge) and a no-slip wall all of it.
/// Returns whether in contact and the normal of the face that took it.
///
/// Water at rest around a submerged corner is not held by this rule: the
/// water on three sides pushes the node into the wedge, and it slides along
/// a face (still water over a step given as a polygon ran at 5.9 m/s within
/// 1 s). Holding both faces there instead stalled the water turning onto a
/// dyke's crest (docs/VALIDATION.md, "Corners under water").
#[inline]
pub fn apply_corner<const D: usize>(
    v: &mut Vector<D>,
    n: &Vector<D>,
    m: &Vector<D>,
    walls: WallKind,
    pushed: bool,
) -> (bool, Vector<D>) {
    let (a, b) = (v.dot(n), v.dot(m));
    let face = if a <= b { *n } else { *m };
    let touching = a >= 0.0 && b >= 0.0;
    if touching {
        match walls {
            WallKind::Slip if pushed => hold_faces(v, n, m),
            WallKind::Slip => *v -= face * a.min(b),
            WallKind::NoSlip => *v = Vector::<D>::zeros(),
        }
    }
    (touching, face)
}

/// Takes off `v` its parts along both `n` and `m`: what a corner holding
/// both faces leaves, the velocity along the edge where they meet (none in 2D).
#[inline]
fn hold_faces<const D: usize>(v: &mut Vector<D>, n: &Vector<D>, m: &Vector<D>) {
    // Off along n, then along the part of m orthogonal to n.
    *v -= n * v.dot(n);
    let m = m - n * n.dot(m);
    let l2 = m.norm_squared();
    if l2 > 1e-18 {
        *v -= m * (v.dot(&m) / l2);
    }
}

/// The wall condition at a convex vertex of a solid where faces with
/// normals `faces` (into the solid) meet, on a velocity `v`, as
/// [`apply_corner`] at an edge: in contact when `v` points into the solid
/// there (`v·n ≥ 0` for every face), and then a slip wall holds the node
/// still if it was still and is pressed in (`pushed`: the faces together
/// push back, as the axis walls hold all three axes at a block's corner),
/// and otherwise takes off the smallest of the normal parts (the node runs
/// along the nearest face); a no-slip wall takes off all of it. Returns
/// whether in contact and the normal of the face that took it.
///
/// Left free, a node on the pole of a ball given as an STL surface (a grid
/// node at cell 0.01 m) let the still water above it run into the ball at
/// 0.03 m/s within 0.02 s and at 0.9 m/s by 0.1 s (docs/VALIDATION.md,
/// "A ball at rest").
#[inline]
pub fn apply_vertex<const D: usize>(
    v: &mut Vector<D>,
    faces: &[Vector<D>],
    walls: WallKind,
    pushed: bool,
) -> (bool, Vector<D>) {
    let (mut lo, mut face) = (f64::INFINITY, faces[0]);
    for n in faces {
        let a = v.dot(n);
        if a < 0.0 {
            return (false, face);
        }
        if a < lo {
            (lo, face) = (a, *n);
        }
    }
    match walls {
        WallKind::Slip if !pushed => *v -= face * lo,
        _ => *v = Vector::<D>::zeros(),
    }
    (true, face)
}

/// The wall condition of a node whose support holds faces with normals
/// `faces` (into the solid) that meet at edges between grid lines, on a
/// velocity `v`: in contact when `v` points into any of them, and then a
/// slip wall holds the node still if it was still and is pressed in
/// (`pushed`), and otherwise takes off the part into each face in turn
/// (four rounds: what is left moves along or away from every face to
/// round-off on a convex vertex); a no-slip wall takes off all of it.
/// Returns whether in contact and the normal of the face it pressed most.
///
/// Unlike [`apply_vertex`], a node here stands beside the faces, not where
/// they meet: moving away from one face does not take it out of the way
/// of another. With the vertex's rule (contact only when pressing into
/// every face), still water under the overhang of a ball standing on the
/// bed ran into the ball at 1.5 m/s within 0.3 s in a trial build
/// (docs/VALIDATION.md, "A ball at rest").
#[inline]
pub fn apply_spread<const D: usize>(
    v: &mut Vector<D>,
    faces: &[Vector<D>],
    walls: WallKind,
    pushed: bool,
) -> (bool, Vector<D>) {
    let (mut hi, mut face) = (0.0, faces[0]);
    for n in faces {
        let a = v.dot(n);
        if a > hi {
            (hi, face) = (a, *n);
        }
    }
    if hi <= 0.0 {
        return (false, face);
    }
    match walls {
        WallKind::Slip if !pushed => {
            for _ in 0..4 {
                for n in faces {
                    let a = v.dot(n);
                    if a > 0.0 {
                        *v -= n * a;
                    }
                }
            }
        }
        _ => *v = Vector::<D>::zeros(),
    }
    (true, face)
}

impl<const D: usize> SolidWalls<D> {
    /// No solids.
    pub fn none() -> Self {
        SolidWalls {
            shapes: Vec::new(),
            walls: Vec::new(),
            contact: Contact::Separable,
            nodes: Vec::new(),
            vertex_faces: Vec::new(),
            cut: Vec::new(),
            distance: Vec::new(),
            cut_elements: Vec::new(),
            open_share: Vec::new(),
            h: 1.0,
        }
    }

    /// The solid nodes of `geo`'s solids (each with its wall kind in
    /// `walls`), for nodes up to `reach` cells outside a surface.
    pub fn new(geo: &Geometry<D>, walls: &[WallKind], contact: Contact, reach: f64) -> Self {
        let mesh = &geo.mesh;
        let carving = &geo.carving;
        if geo.solids.is_empty() || !carving.carved.iter().chain(&carving.cut).any(|&b| b) {
            // No solids, or a staircase: the axis walls do it all.
            return SolidWalls::none();
        }
        let (h, ns, nn) = (mesh.h, simplices_per_cell(D), mesh.node_count());
        let shapes = geo.solids.clone();
        // Nodes of present cells near a solid: those of cut cells and those
        // next to carved cells.
        let mut near = vec![false; nn];
        let mut of_cut = vec![false; nn];
        let cut_elements = geo.carving.fractions.clone();
        for c in 0..mesh.cell_count() {
            if !mesh.kind(c).present() {
                continue;
            }
            let ijk = mesh.cell_coords(c);
            let mut touches = geo.carving.cut[c];
            let lo = ijk.map(|i| i - 1);
            let hi = ijk.map(|i| i + 2);
            crate::core::geometry::for_each_cell(&lo, &hi, |n| {
                touches |= mesh.cell_index(n).is_some_and(|k| geo.carving.is_carved(k));
            });
            if !touches {
                continue;
            }
            for s in 0..ns {
                for &n in &mesh.element_nodes(c * ns + s)[..=D] {
                    near[n] = true;
                    of_cut[n] |= geo.carving.cut[c];
                }
            }
        }
        let (support, pressed) = open_support(geo);
        let mut distance = vec![f64::INFINITY; nn];
        let mut nodes = Vec::new();
        let mut vertex_faces = Vec::new();
        for n in (0..nn).filter(|&n| near[n]) {
            let x = mesh.node_position(n);
            let Some((solid, p)) = nearest(&shapes, &x) else { continue };
            if of_cut[n] {
                distance[n] = p.distance;
            }
            // On or inside the surface (round-off: a node on it may be a
            // hair outside), or within `reach` of it in a cut cell: where
            // the solid runs along grid lines it is the axis walls exactly.
            let reach = if of_cut[n] { reach } else { 0.0 };
            if p.distance > (reach + 1e-6) * h {
                continue;
            }
            let mut normal = p.normal;
            let mut vertex = None;
            let mut spread = false;
            let corner = if p.corner {
                if contact == Contact::Bilateral {
                    continue;
                }
                let Some(faces) = shapes[solid].convex_faces(&x) else { continue };
                if let [a, b] = faces[..] {
                    normal = a;
                    Some(b)
                } else {
                    // Three faces or more: a vertex.
                    (normal, vertex) = keep_faces(&mut vertex_faces, faces);
                    None
                }
            } else if contact == Contact::Separable && of_cut[n] {
                // Corners between grid lines: the water presses the node
                // through both faces, so it is held as on a corner.
                let faces = shapes[solid].support_faces(&x, h);
                if let Some([a, _]) = faces {
                    normal = a;
                } else if let Some(faces) = shapes[solid].support_cone(&x, h) {
                    // A triangle surface's edges: the planes that press it.
                    (normal, vertex) = keep_faces(&mut vertex_faces, faces);
                    spread = true;
                }
                faces.map(|[_, b]| b)
            } else {
                None
            };
            // A node inside the solid: the water presses it where the
            // surface crosses its cells, which need not be its nearest point.
            let g = pressed[n];
            if corner.is_none() && vertex.is_none() && p.distance < 0.0 && g.norm() > 1e-9 * h.powi(D as i32 - 1) {
                normal = g.normalize();
            }
            nodes.push(SolidNode {
                node: n as u32,
                normal,
                corner,
                vertex,
                spread,
                distance: p.distance,
                surface: p.point,
                solid: solid as u32,
                fixed: p.distance < 0.0 && support[n] < LIGHT_SUPPORT * h.powi(D as i32),
            });
        }
        let mut open_share = if cut_elements.is_empty() { Vec::new() } else { vec![1.0; mesh.element_slots()] };
        for &(e, phi) in &cut_elements {
            open_share[e as usize] = phi;
        }
        SolidWalls {
            open_share,
            shapes,
            walls: walls.to_vec(),
            contact,
            nodes,
            vertex_faces,
            cut: geo.carving.cut.clone(),
            distance,
            cut_elements,
            h,
        }
    }

    /// True without solids.
    pub fn is_empty(&self) -> bool {
        self.shapes.is_empty()
    }

    /// The shapes.
    pub fn shapes(&self) -> &[Shape] {
        &self.shapes
    }

    /// The node's wall condition on `v`: along its normal, at a corner
    /// [`apply_corner`], at a vertex [`apply_vertex`]; whether in contact
    /// and the normal that held it.
    #[inline]
    fn wall(&self, s: &SolidNode<D>, v: &mut Vector<D>, walls: WallKind, pushed: bool) -> (bool, Vector<D>) {
        match (&s.corner, s.vertex) {
            (Some(m), _) => apply_corner(v, &s.normal, m, walls, pushed),
            (None, Some([first, count])) => {
                let faces = &self.vertex_faces[first as usize..(first + count) as usize];
                if s.spread {
                    apply_spread(v, faces, walls, pushed)
                } else {
                    apply_vertex(v, faces, walls, pushed)
                }
            }
            (None, None) => (apply_wall_normal(v, &s.normal, walls, self.contact), s.normal),
        }
    }

    /// Wall kind of solid `i`.
    pub fn walls(&self, i: usize) -> WallKind {
        self.walls[i]
    }

    /// The solid wall condition on a velocity `v` of solid node `s`,
    /// deciding contact from `v` itself, then the axis walls again where
    /// the node is also on a box wall (a corner of two walls); returns
    /// whether the node touches the solid.
    #[inline]
    pub fn apply(&self, nc: &NodeConditions, s: &SolidNode<D>, v: &mut Vector<D>) -> bool {
        if s.fixed {
            *v = Vector::<D>::zeros();
            return true;
        }
        let (touching, normal) = self.wall(s, v, self.walls[s.solid as usize], false);
        let mask = nc.contact_mask(s.node as usize, v);
        hold_both(touching, &normal, mask, v);
        touching
    }

    /// The solid walls on the nodal velocities of the mapping (contact
    /// decided from the velocity, as the axis walls there): nodes with
    /// mass, not on an inflow.
    pub fn apply_to_velocities(&self, nc: &NodeConditions, mass: &[f64], velocity: &mut [Vector<D>]) {
        for s in &self.nodes {
            let n = s.node as usize;
            if mass[n] > 0.0 && nc.inflow[n] == crate::core::boundary::NO_INFLOW {
                self.apply(nc, s, &mut velocity[n]);
            }
        }
    }

    /// The solid walls on the nodal accelerations, as
    /// [`NodeConditions::apply_walls_to_acceleration`] does for the axis
    /// walls (which have been applied, holding the axes `held`): contact is
    /// decided once per step, on the velocity `p/m + a Δt` the node would
    /// reach from its mapped momentum `p`, and written to `touching` (one
    /// flag per solid node); in contact, `a` takes off what the wall takes
    /// off that velocity (its normal part on a slip wall, all of it on a
    /// no-slip wall), and the axes the box walls hold stay held. A
    /// bilateral wall takes the normal part off `a`.
    ///
    /// The node moves with `(F + m g) / m`, its own mass `m = Σ m_p N`, as
    /// every other node, unless it is [`SolidNode::fixed`] (then it stays
    /// still). A larger inertia for nodes deep in a solid (an
    /// earlier rule against an oscillation at the acoustic step, which the
    /// shipped banks no longer show without it) fed a mode that grew along
    /// a 3D bank at rest, likely because the next step forms the nodal
    /// velocity from the points' momentum with the node's own mass
    /// (docs/VALIDATION.md, "Trapezoid at rest, sixth round").
    #[allow(clippy::too_many_arguments)]
    pub fn apply_to_accelerations(
        &self,
        nc: &NodeConditions,
        mass: &[f64],
        momentum: &[Vector<D>],
        held: &[u8],
        accel: &mut [Vector<D>],
        dt: f64,
        touching: &mut [bool],
        pinned: &mut [bool],
    ) {
        for ((s, t), pin) in self.nodes.iter().zip(touching.iter_mut()).zip(pinned.iter_mut()) {
            let n = s.node as usize;
            (*t, *pin) = (false, false);
            if mass[n] <= 0.0 || nc.inflow[n] != crate::core::boundary::NO_INFLOW {
                continue;
            }
            if s.fixed {
                // Whatever it would reach, it stays still.
                *t = true;
                accel[n] = -momentum[n] / mass[n] / dt;
                continue;
            }
            let walls = self.walls[s.solid as usize];
            if self.contact == Contact::Bilateral {
                *t = apply_wall_normal(&mut accel[n], &s.normal, walls, self.contact);
                hold_both(*t, &s.normal, held[n], &mut accel[n]);
                continue;
            }
            let trial = momentum[n] / mass[n] + accel[n] * dt;
            let mut reached = trial;
            let normal;
            let pushed = still_before(&(momentum[n] / mass[n]), &accel[n], dt);
            (*t, normal) = self.wall(s, &mut reached, walls, pushed);
            *pin = *t && pushed && (s.corner.is_some() || s.vertex.is_some());
            hold_both(*t, &normal, held[n], &mut reached);
            // What the walls take off (components they leave are kept exactly).
            accel[n] += (reached - trial) / dt;
        }
    }

    /// The solid walls on the remapped nodal velocities: the nodes the
    /// step's accelerations found touching (`touching`) stay held, whatever
    /// the sign of what is left of their normal velocity, the corners they
    /// pinned (`pinned`) on both faces, and the axes the box walls held
    /// (`held`) too.
    pub fn hold_velocities(
        &self,
        nc: &NodeConditions,
        mass: &[f64],
        held: &[u8],
        touching: &[bool],
        pinned: &[bool],
        velocity: &mut [Vector<D>],
    ) {
        for ((s, &t), &pin) in self.nodes.iter().zip(touching).zip(pinned) {
            let n = s.node as usize;
            if !t || mass[n] <= 0.0 || nc.inflow[n] != crate::core::boundary::NO_INFLOW {
                continue;
            }
            let v = &mut velocity[n];
            if s.fixed {
                *v = Vector::<D>::zeros();
                continue;
            }
            let walls = self.walls[s.solid as usize];
            let normal = match &s.corner {
                // A vertex the step pinned stays still; otherwise it holds
                // the face its velocity presses on, if any.
                None if s.vertex.is_some() && pin => {
                    *v = Vector::<D>::zeros();
                    s.normal
                }
                None if s.vertex.is_some() => {
                    let (touching, normal) = self.wall(s, v, walls, false);
                    if !touching {
                        continue;
                    }
                    normal
                }
                // A corner the step pinned holds both faces, as the axes
                // of a box corner stay held.
                Some(m) if pin => {
                    match walls {
                        WallKind::Slip => hold_faces(v, &s.normal, m),
                        WallKind::NoSlip => *v = Vector::<D>::zeros(),
                    }
                    s.normal
                }
                // Otherwise it holds the face its velocity presses on, if any.
                Some(m) => {
                    let (touching, normal) = apply_corner(v, &s.normal, m, walls, false);
                    if !touching {
                        continue;
                    }
                    normal
                }
                None => {
                    match walls {
                        WallKind::Slip => *v -= s.normal * v.dot(&s.normal),
                        WallKind::NoSlip => *v = Vector::<D>::zeros(),
                    }
                    s.normal
                }
            };
            hold_both(true, &normal, held[n], v);
        }
    }

    /// Puts a point that entered a solid back on its surface (a millionth
    /// of a cell outside). `elem` and `w` are the point's element and
    /// weights at `x`; only a point in a cut cell within a quarter cell of a
    /// surface (by the nodal distances) is tested. Returns true if it moved.
    #[inline]
    pub fn keep_out(&self, elem: usize, nodes: &[usize; MAX_NODES], w: &[f64; MAX_NODES], x: &mut Vector<D>) -> bool {
        if !self.cut[elem / simplices_per_cell(D)] {
            return false;
        }
        let mut d = 0.0;
        for j in 0..=D {
            d += w[j] * self.distance[nodes[j]];
        }
        if d > 0.25 * self.h {
            return false;
        }
        match nearest(&self.shapes, x) {
            Some((_, p)) if p.inside => {
                *x = p.point - p.normal * (1e-6 * self.h);
                true
            }
            _ => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// At a dyke's upstream crest edge (faces: the 1:2 slope and the crest)
    /// and an overfall's brink (the bed and the drop's face), a slip corner
    /// keeps a velocity that leaves the solid's wedge and moves one that
    /// enters it to the nearest velocity outside (along one face).
    #[test]
    fn a_corner_stops_what_enters_its_wedge_only() {
        let slope = Vector::<2>::new(1.0, -2.0) / 5f64.sqrt();
        let crest = Vector::<2>::new(0.0, -1.0);
        let drop = Vector::<2>::new(-1.0, 0.0);
        for (n, m) in [(slope, crest), (crest, drop)] {
            for (vx, vy) in [(0.9, 0.2), (1.7, -3.5), (-0.5, -1.2), (1.0, -0.3), (0.3, 0.3), (-1.0, 0.5), (0.0, -1.0)] {
                let v = Vector::<2>::new(vx, vy);
                let mut w = v;
                let (touching, face) = apply_corner(&mut w, &n, &m, WallKind::Slip, false);
                let (a, b) = (v.dot(&n), v.dot(&m));
                let reference = match () {
                    _ if !touching => v,
                    _ if a <= b => v - n * a,
                    _ => v - m * b,
                };
                assert!((w - reference).norm() < 1e-12, "{v:?} at {n:?}/{m:?}: {w:?}, reference {reference:?}");
                assert_eq!(touching, v.dot(&n) >= 0.0 && v.dot(&m) >= 0.0, "{v:?}");
                assert!(face == n || face == m);
                let mut z = v;
                apply_corner(&mut z, &n, &m, WallKind::NoSlip, false);
                assert_eq!(z == Vector::<2>::zeros(), touching, "no-slip: {v:?}");
            }
        }
        // The brink: water leaving over the edge is free.
        let mut v = Vector::<2>::new(1.2, -0.8);
        assert!(!apply_corner(&mut v, &crest, &drop, WallKind::Slip, false).0);
    }

    /// At a block's top corner (faces: the top, two sides; normals into
    /// the solid), a node on the vertex is in contact only when it presses
    /// into all three faces, and then slides along the nearest face; a node
    /// beside faces that meet between grid lines is in contact when it
    /// presses into any, and what the slip wall leaves presses into none.
    /// Pressed while still, both hold it still.
    #[test]
    fn a_vertex_and_spread_faces_stop_what_enters() {
        let v3 = |x: f64, y: f64, z: f64| Vector::<3>::new(x, y, z);
        let faces = [v3(0.0, -1.0, 0.0), v3(-1.0, 0.0, 0.0), v3(0.0, 0.0, -1.0)];
        for v in [v3(0.3, -1.0, 0.2), v3(1.0, -1.0, -0.5), v3(-0.2, 0.1, -0.4), v3(0.5, 0.5, 0.5), v3(-1.0, -2.0, -0.1)]
        {
            let into: Vec<f64> = faces.iter().map(|n| v.dot(n)).collect();
            let (mut w, mut u) = (v, v);
            let (at_vertex, face) = apply_vertex(&mut w, &faces, WallKind::Slip, false);
            assert_eq!(at_vertex, into.iter().all(|&a| a >= 0.0), "{v:?}");
            if at_vertex {
                let k = (0..3).min_by(|&i, &j| into[i].total_cmp(&into[j])).unwrap();
                assert_eq!(face, faces[k]);
                assert!((w - (v - faces[k] * into[k])).norm() < 1e-12, "{v:?}: {w:?}");
            } else {
                assert_eq!(w, v);
            }
            let (beside, _) = apply_spread(&mut u, &faces, WallKind::Slip, false);
            assert_eq!(beside, into.iter().any(|&a| a > 0.0), "{v:?}");
            assert!(faces.iter().all(|n| u.dot(n) <= 1e-12), "{v:?} left {u:?}");
            if !beside {
                assert_eq!(u, v);
            }
            for rule in [apply_vertex::<3>, apply_spread::<3>] {
                let mut z = v;
                if rule(&mut z, &faces, WallKind::Slip, true).0 {
                    assert_eq!(z, Vector::<3>::zeros(), "pressed while still: {v:?}");
                }
            }
        }
    }
}
