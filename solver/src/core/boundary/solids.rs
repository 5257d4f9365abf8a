//! The walls of solids of any shape ([`crate::core::solids`]) on the fixed
//! grid: the separable slip / no-slip condition of
//! [`crate::core::boundary::walls`] along the surface's own normal.
//!
//! A cell wholly inside a solid has left the mesh; a cell the surface cuts
//! stays and holds water on its open part (its elements count in the nodes'
//! full volume with their open share, and its filled elements are
//! integrated at their points, [`crate::core::force::cut_element_correction`]).
//! Every node of a present cell on or inside a solid's surface, and every
//! node of a cut cell whose signed distance to a solid is at most `reach`
//! (in cells; nodes inside the solid have negative distances), is a
//! **solid node**: it takes the wall condition with the normal of the
//! nearest surface point, [`crate::core::boundary::walls::apply_wall_normal`].
//! A node on a corner where the solid is convex (the brink of an overfall)
//! is left free, as the re-entrant corners of the boxes are.
//!
//! All of it is computed once when the run is set up. During a step the solid
//! nodes are a list processed after the regular pass over the nodes (which
//! has applied the axis walls and the inflows), and the points that end a
//! step in a cut cell within a quarter cell of the surface (the signed
//! distance interpolated from the nodes) are tested against the solids and
//! put back on the surface if they entered one ([`SolidWalls::keep_out`]). A
//! scene without solids has empty lists and pays one test per step and
//! block of points.

use crate::core::boundary::walls::{apply_wall_normal, Contact, NodeConditions, WallKind};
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
    /// Signed distance to the surface (m), negative inside.
    pub distance: f64,
    /// The nearest surface point.
    pub surface: Vector<D>,
    /// Index of the solid.
    pub solid: u32,
    /// The factor (at least 1) on the node's mass in its acceleration: its
    /// share of the open volume around it, `Σ φ V_e / (D + 1)`, over the
    /// share the water there gives it, `∫_open N dV` (see
    /// [`SolidWalls::apply_to_accelerations`]).
    pub inertia: f64,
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

impl<const D: usize> SolidWalls<D> {
    /// No solids.
    pub fn none() -> Self {
        SolidWalls {
            shapes: Vec::new(),
            walls: Vec::new(),
            contact: Contact::Separable,
            nodes: Vec::new(),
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
        // Per node, its share of the open part of its cut elements as
        // uncut elements would give it, `Σ φ V_e / (D + 1)`, and
        // `∫_open N dV`, the share the water filling that part maps to it: a
        // node deep in a solid has little of the second (the open part of its
        // elements lies at their far side).
        let (ve, share) = (mesh.element_volume(), 1.0 / (D as f64 + 1.0));
        let (mut uniform, mut mapped) = (vec![0.0; nn], vec![0.0; nn]);
        for (&(e, open), w) in cut_elements.iter().zip(&carving.open_weights) {
            for (j, &n) in mesh.element_nodes(e as usize)[..=D].iter().enumerate() {
                uniform[n] += open * ve * share;
                mapped[n] += open * ve * w[j];
            }
        }
        let mut distance = vec![f64::INFINITY; nn];
        let mut nodes = Vec::new();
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
            if p.distance <= (reach + 1e-6) * h && !p.corner {
                nodes.push(SolidNode {
                    node: n as u32,
                    normal: p.normal,
                    distance: p.distance,
                    surface: p.point,
                    solid: solid as u32,
                    inertia: if mapped[n] > 0.0 { (uniform[n] / mapped[n]).max(1.0) } else { 1.0 },
                });
            }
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
        let touching = apply_wall_normal(v, &s.normal, self.walls[s.solid as usize], self.contact);
        let mask = nc.contact_mask(s.node as usize, v);
        hold_both(touching, &s.normal, mask, v);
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
    /// A node of cut elements moves with `(F + m g) / (s m)`, `s` its
    /// [`SolidNode::inertia`]: its mass `m = Σ m_p N` is what gravity pulls
    /// on (the balance of water at rest is that of `F + m g`), but a node
    /// deep in a solid has little of it for the stiffness of the open volume
    /// around it, and at the acoustic step it oscillated and grew (water at
    /// rest on a 1:1.5 slope, from 2e-5 m/s at 0.03 s to 0.15 m/s at 0.15 s).
    /// The factor gives it the inertia an uncut node with that open volume
    /// has, so the time step's bound holds there too.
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
    ) {
        for (s, t) in self.nodes.iter().zip(touching.iter_mut()) {
            let n = s.node as usize;
            *t = false;
            if mass[n] <= 0.0 || nc.inflow[n] != crate::core::boundary::NO_INFLOW {
                continue;
            }
            let walls = self.walls[s.solid as usize];
            accel[n] /= s.inertia;
            if self.contact == Contact::Bilateral {
                *t = apply_wall_normal(&mut accel[n], &s.normal, walls, self.contact);
                hold_both(*t, &s.normal, held[n], &mut accel[n]);
                continue;
            }
            let trial = momentum[n] / mass[n] + accel[n] * dt;
            let mut reached = trial;
            *t = apply_wall_normal(&mut reached, &s.normal, walls, self.contact);
            hold_both(*t, &s.normal, held[n], &mut reached);
            // What the walls take off (components they leave are kept exactly).
            accel[n] += (reached - trial) / dt;
        }
    }

    /// The solid walls on the remapped nodal velocities: the nodes the
    /// step's accelerations found touching (`touching`) stay held, whatever
    /// the sign of what is left of their normal velocity, and the axes the
    /// box walls held (`held`) too.
    pub fn hold_velocities(
        &self,
        nc: &NodeConditions,
        mass: &[f64],
        held: &[u8],
        touching: &[bool],
        velocity: &mut [Vector<D>],
    ) {
        for (s, &t) in self.nodes.iter().zip(touching) {
            let n = s.node as usize;
            if !t || mass[n] <= 0.0 || nc.inflow[n] != crate::core::boundary::NO_INFLOW {
                continue;
            }
            let v = &mut velocity[n];
            match self.walls[s.solid as usize] {
                WallKind::Slip => *v -= s.normal * v.dot(&s.normal),
                WallKind::NoSlip => *v = Vector::<D>::zeros(),
            }
            hold_both(true, &s.normal, held[n], v);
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
