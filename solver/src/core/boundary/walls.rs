//! Walls: which velocity components a node holds at zero.
//!
//! A node is on a wall normal to axis `d` when all the mesh cells around it
//! lie on one side along `d`; the solid is on the other side. A node at a
//! re-entrant corner of the domain (the brink of a free overfall, the edge
//! of a submerged step) has cells on both sides along the axes across it.
//! It holds only water that the step drives into the missing wedge: all
//! those axes if the node was still (at rest the water on its open sides
//! pushes it there), the axis of the smallest part if it was moving. Water
//! leaving the corner, as over a brink, is free, without the vertical
//! fixity the paper blames for its high bed pressure; a point that would
//! cut the corner into the solid is put back on the wall by the point pass
//! ([`crate::core::point_pass`]).
//!
//! **Separable contact** (the default): water presses on a wall but does not
//! pull on it. With `n` the normal pointing into the solid, a nodal velocity
//! in contact (`v·n ≥ 0`) loses its normal component on a frictionless wall
//! and all of it on a no-slip wall; a velocity leaving the wall (`v·n < 0`)
//! is free. An acceleration is constrained through the velocity it leads to:
//! the mapped velocity plus `a Δt` is put through the same rule and `a` set
//! to what makes it so, so a node at rest on a wall is held up by it, a node
//! moving away is let go, and points striking the wall lose their normal
//! velocity. At a corner each wall acts on its own axis. **Bilateral** contact
//! (the earlier condition, `boundary.contact = "bilateral"`) holds the normal
//! component at zero both ways: water touching a wall or a ceiling stays on it.
//!
//! [`NodeConditions::apply_walls`] and
//! [`NodeConditions::apply_walls_to_acceleration`] are the one place the
//! wall condition is applied to nodes; [`destination`] is the one place it is
//! applied to a moved point.

use serde::{Deserialize, Serialize};

use crate::core::geometry::{for_each_cell, Carving};
use crate::core::mesh::{simplices_per_cell, CellKind, GridMesh, Vector};

/// Wall behaviour along the wall.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WallKind {
    /// Frictionless: the normal velocity is zero, the tangential one free.
    Slip,
    /// Both components zero.
    NoSlip,
}

/// Wall behaviour across the wall.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Contact {
    /// Water presses on the wall and may leave it.
    Separable,
    /// The normal velocity is zero both ways: water touching the wall stays on it.
    Bilateral,
}

/// No inflow at this node.
pub const NO_INFLOW: u16 = u16::MAX;

/// Kinematic conditions of every node, fixed for the run.
#[derive(Debug, Clone)]
pub struct NodeConditions {
    /// Bit `d` set: a wall normal to axis `d` with the solid on the `−d` side.
    /// Bit `4 + d` set: a re-entrant corner across axis `d` (see
    /// [`NodeConditions::corner`]; kept here so that a node with neither
    /// costs one test).
    pub wall_below: Vec<u8>,
    /// Bit `d` set: a wall normal to axis `d` with the solid on the `+d` side.
    /// Bit `4 + d` set: the corner's missing cells are on the `+d` side.
    pub wall_above: Vec<u8>,
    /// Along the walls.
    pub walls: WallKind,
    /// Across the walls.
    pub contact: Contact,
    /// Inflow id whose velocity the node takes, or [`NO_INFLOW`].
    pub inflow: Vec<u16>,
    /// Volume share of the node in the domain and inflow elements around it
    /// (Σ V_e / (D+1)): a node whose mapped point volume falls well short of
    /// it is at a free surface.
    pub full_volume: Vec<f64>,
}

impl NodeConditions {
    /// Derives wall and inflow conditions from the cell kinds.
    pub fn new<const D: usize>(mesh: &GridMesh<D>, walls: WallKind, contact: Contact) -> Self {
        Self::with_carving(mesh, &Carving::default(), walls, contact)
    }

    /// [`NodeConditions::new`] for a mesh the solids of `carving` cut into:
    /// a cell a solid took out counts as present for the axis walls (the
    /// solid's own wall is [`crate::core::boundary::solids`]'s business), and
    /// a cut element counts in a node's full volume with its open share only.
    pub fn with_carving<const D: usize>(
        mesh: &GridMesh<D>,
        carving: &Carving,
        walls: WallKind,
        contact: Contact,
    ) -> Self {
        let nn = mesh.node_count();
        let (mut wall_below, mut wall_above) = (vec![0u8; nn], vec![0u8; nn]);
        let mut inflow = vec![NO_INFLOW; nn];
        let mut full_volume = vec![0.0; nn];
        let ve = mesh.element_volume();
        let ns = simplices_per_cell(D);
        for c in 0..mesh.cell_count() {
            match mesh.kind(c) {
                CellKind::Domain | CellKind::Inflow(_) => {
                    for s in 0..ns {
                        for &n in &mesh.element_nodes(c * ns + s)[..=D] {
                            full_volume[n] += ve / (D as f64 + 1.0);
                        }
                    }
                }
                _ => {}
            }
            if let CellKind::Inflow(i) = mesh.kind(c) {
                for s in 0..ns {
                    for &n in &mesh.element_nodes(c * ns + s)[..=D] {
                        inflow[n] = i;
                    }
                }
            }
        }
        // A cut element gives each node its share of the open part,
        // `∫_open N dV`: what a full seeding of that part maps to it.
        for (&(e, open), w) in carving.fractions.iter().zip(&carving.open_weights) {
            for (j, &n) in mesh.element_nodes(e as usize)[..=D].iter().enumerate() {
                full_volume[n] += (open * w[j] - 1.0 / (D as f64 + 1.0)) * ve;
            }
        }
        let present =
            |ijk: [i64; D]| mesh.kind_at(ijk).present() || mesh.cell_index(ijk).is_some_and(|c| carving.is_carved(c));
        for n in 0..nn {
            let ijk = mesh.node_coords(n);
            let lo = ijk.map(|i| i - 1);
            let hi = ijk.map(|i| i + 1);
            let mut below = [false; 3];
            let mut above = [false; 3];
            let mut any = false;
            for_each_cell(&lo, &hi, |cell| {
                if present(cell) {
                    any = true;
                    for d in 0..D {
                        if cell[d] < ijk[d] {
                            below[d] = true;
                        } else {
                            above[d] = true;
                        }
                    }
                }
            });
            if !any {
                continue;
            }
            for d in 0..D {
                // Cells on one side only: the solid is on the other.
                if below[d] && !above[d] {
                    wall_above[n] |= 1 << d;
                } else if above[d] && !below[d] {
                    wall_below[n] |= 1 << d;
                }
            }
            let corner = reentrant_corner::<D>(wall_below[n] | wall_above[n], wall_above[n], |o| {
                present(std::array::from_fn(|d| ijk[d] - 1 + ((o >> d) & 1) as i64))
            });
            wall_below[n] |= (corner & 0x0f) << 4;
            wall_above[n] |= corner & 0xf0;
        }
        NodeConditions { wall_below, wall_above, walls, contact, inflow, full_volume }
    }

    /// True if node `n` is on a wall.
    #[inline]
    pub fn on_wall(&self, n: usize) -> bool {
        (self.wall_below[n] | self.wall_above[n]) != 0
    }

    /// The re-entrant corner of the domain at node `n` (a convex edge or
    /// corner of what is missing), or 0: bits 0..D the axes across it,
    /// bits 4..4+D set where its missing cells are on the `+d` side.
    #[inline]
    pub fn corner(&self, n: usize) -> u8 {
        (self.wall_below[n] >> 4) | (self.wall_above[n] & 0xf0)
    }

    /// The axes of node `n` on which a wall holds the velocity `v`, as bits:
    /// a wall is in contact unless `v` leaves it (separable) or always
    /// (bilateral); a no-slip wall in contact holds every axis.
    #[inline]
    pub fn contact_mask<const D: usize>(&self, n: usize, v: &Vector<D>) -> u8 {
        self.contact_mask_pushed(n, v, false)
    }

    /// [`NodeConditions::contact_mask`], with `pushed` telling a re-entrant
    /// corner that the node was still and is driven into it this step.
    #[inline]
    fn contact_mask_pushed<const D: usize>(&self, n: usize, v: &Vector<D>, pushed: bool) -> u8 {
        let (below, above) = (self.wall_below[n], self.wall_above[n]);
        if (below | above) == 0 {
            return 0;
        }
        let mask = if self.contact == Contact::Bilateral {
            (below | above) & 0x0f
        } else {
            let mut m = 0;
            for d in 0..D {
                let bit = 1 << d;
                if (below & bit != 0 && v[d] <= 0.0) || (above & bit != 0 && v[d] >= 0.0) {
                    m |= bit;
                }
            }
            if below >= 0x10 {
                m |= corner_mask::<D>(self.corner(n), v, pushed);
            }
            m
        };
        if mask != 0 && self.walls == WallKind::NoSlip {
            (1 << D) - 1
        } else {
            mask
        }
    }

    /// Zeroes the components of `v` on the axes of `mask`.
    #[inline]
    pub fn hold<const D: usize>(mask: u8, v: &mut Vector<D>) {
        if mask != 0 {
            for d in 0..D {
                if mask & (1 << d) != 0 {
                    v[d] = 0.0;
                }
            }
        }
    }

    /// The wall condition on a nodal velocity, deciding contact from the
    /// velocity itself (see the module doc).
    #[inline]
    pub fn apply_walls<const D: usize>(&self, n: usize, v: &mut Vector<D>) {
        Self::hold(self.contact_mask(n, v), v);
    }

    /// The wall condition of a step on the acceleration `a` of node `n`
    /// whose mapped velocity (momentum over mass, no condition applied) is
    /// `v`; returns the axes held, which the velocity remapped at the end of
    /// the step keeps held ([`NodeConditions::hold`]), so that contact is
    /// decided once per step.
    ///
    /// Separable contact is decided on the velocity `v + a Δt` the node would
    /// reach; on the held axes `a` becomes what brings the mapped velocity to
    /// zero. The mapped velocity carries the points' own velocities, so a
    /// point moving into the wall loses its normal velocity through the
    /// update `v_p += Δt Σ N a` (an inelastic impact) instead of keeping it
    /// while the wall holds its node. Bilateral contact zeroes the normal
    /// components of `a`, as before.
    #[inline]
    pub fn apply_walls_to_acceleration<const D: usize>(
        &self,
        n: usize,
        v: &Vector<D>,
        a: &mut Vector<D>,
        dt: f64,
    ) -> u8 {
        if !self.on_wall(n) {
            return 0;
        }
        if self.contact == Contact::Bilateral {
            let mask = self.contact_mask(n, a);
            Self::hold(mask, a);
            return mask;
        }
        let pushed = still_before(v, a, dt);
        let mask = self.contact_mask_pushed(n, &(v + *a * dt), pushed);
        for d in 0..D {
            if mask & (1 << d) != 0 {
                a[d] = -v[d] / dt;
            }
        }
        mask
    }
}

/// Whether a node of velocity `v` was still before a step that gives it the
/// acceleration `a` over `dt`: what the step adds outweighs what it had. A
/// corner holds such a node on all its faces when the step drives it into
/// the solid's wedge (the water around a submerged corner at rest), and
/// lets a moving one slide along the nearer face (docs/METHOD.md, "Walls
/// and corners").
#[inline]
pub fn still_before<const D: usize>(v: &Vector<D>, a: &Vector<D>, dt: f64) -> bool {
    v.norm_squared() <= (a * dt).norm_squared()
}

/// The re-entrant corner at a node, as [`NodeConditions::corner`] codes it,
/// from the cells around it (`present(o)`: bit `d` of `o` set for the cell
/// on the `+d` side) and the node's walls (`walled` the axes, `above` those
/// with the solid on the `+d` side): among the cells on the water side of
/// its walls, the missing ones must be exactly those on one side of two
/// axes or more (a quarter around an edge, an eighth at a vertex); 0 for
/// any other pattern, which takes no corner condition.
fn reentrant_corner<const D: usize>(walled: u8, above: u8, present: impl Fn(usize) -> bool) -> u8 {
    let cells = (0..1usize << D).filter(|&o| {
        // On the water side of every wall: below a wall whose solid is above.
        (0..D).all(|d| walled & (1 << d) == 0 || (((o >> d) & 1) == 0) == (above & (1 << d) != 0))
    });
    let missing: Vec<usize> = cells.clone().filter(|&o| !present(o)).collect();
    let Some(&first) = missing.first() else { return 0 };
    let free = !walled & ((1u8 << D) - 1);
    // The axes across the corner: free axes along which every missing cell
    // sits on the side `first` does.
    let axes = (0..D).filter(|&d| free & (1 << d) != 0).fold(0u8, |a, d| {
        if missing.iter().all(|&o| (o >> d) & 1 == (first >> d) & 1) {
            a | 1 << d
        } else {
            a
        }
    });
    let pattern = |o: usize| (0..D).all(|d| axes & (1 << d) == 0 || (o >> d) & 1 == (first >> d) & 1);
    if axes.count_ones() < 2 || cells.clone().filter(|&o| pattern(o)).count() != missing.len() {
        return 0;
    }
    let sides = (0..D).filter(|&d| axes & (1 << d) != 0 && (first >> d) & 1 == 1).fold(0u8, |s, d| s | 1 << (4 + d));
    axes | sides
}

/// The axes a re-entrant corner coded `corner` holds of the velocity `v`:
/// none unless `v` points into the missing wedge along every axis across
/// it; then all of them if the node is `pushed` (it was still, and this
/// step's acceleration drives it into the wedge: the water on its open
/// sides presses it there and the two faces push back), else the axis of
/// the smallest part alone (moving water runs along the nearer face, as at
/// the convex corners of solids, [`crate::core::boundary::solids::apply_corner`]).
///
/// Out of line and cold: few nodes are corners.
#[cold]
#[inline(never)]
fn corner_mask<const D: usize>(corner: u8, v: &Vector<D>, pushed: bool) -> u8 {
    let (mut lo, mut lo_axis) = (f64::INFINITY, 0);
    for d in 0..D {
        if corner & (1 << d) == 0 {
            continue;
        }
        let into = if corner & (1 << (4 + d)) != 0 { v[d] } else { -v[d] };
        if into < 0.0 {
            return 0;
        }
        if into < lo {
            (lo, lo_axis) = (into, d);
        }
    }
    if pushed {
        corner & 0x0f
    } else {
        1 << lo_axis
    }
}

/// The wall condition of a wall with unit normal `n` (pointing into the
/// solid) on a nodal velocity `v`: the same rule as
/// [`NodeConditions::apply_walls`], along the solid's own normal instead of
/// a grid axis. In contact (`v·n ≥ 0`, or always for a bilateral wall) a
/// slip wall removes the normal component and a no-slip wall all of it;
/// returns whether the node is in contact.
#[inline]
pub fn apply_wall_normal<const D: usize>(v: &mut Vector<D>, n: &Vector<D>, walls: WallKind, contact: Contact) -> bool {
    let vn = v.dot(n);
    let touching = contact == Contact::Bilateral || vn >= 0.0;
    if touching {
        match walls {
            WallKind::Slip => *v -= n * vn,
            WallKind::NoSlip => *v = Vector::<D>::zeros(),
        }
    }
    touching
}

/// Where a moved point ends up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Destination {
    /// In a domain or inflow cell.
    Stay,
    /// Put back on the face of the cell it came from, after cutting a re-entrant corner.
    Projected,
    /// In outflow layer `i`.
    Outflow(u16),
    /// Outside the mesh, where no outflow is.
    Escaped,
}

/// Where a point that moved from `old` to `x` ends up; a point that cut a
/// re-entrant corner into an absent cell is moved back along the axes that
/// took it out, onto the face of the cell it came from (along every axis
/// when it cut the corner diagonally).
pub(crate) fn destination<const D: usize>(mesh: &GridMesh<D>, old: &Vector<D>, x: &mut Vector<D>) -> Destination {
    let kind = |p: &Vector<D>| mesh.cell_of(p).map_or(CellKind::Absent, |c| mesh.kind(c));
    match kind(x) {
        CellKind::Domain | CellKind::Inflow(_) => return Destination::Stay,
        CellKind::Outflow(i) => return Destination::Outflow(i),
        CellKind::Absent => {}
    }
    // Axis `d` of `p` back inside the cell `old` is in.
    let back_in = |p: &mut Vector<D>, d: usize| {
        let h = mesh.h;
        let lo = mesh.origin[d] + ((old[d] - mesh.origin[d]) / h).floor() * h;
        let eps = 1e-9 * h;
        p[d] = p[d].clamp(lo + eps, lo + h - eps);
    };
    let mut fixed = *x;
    for d in 0..D {
        let mut probe = *old;
        probe[d] = x[d];
        if !kind(&probe).present() {
            back_in(&mut fixed, d);
        }
    }
    if !kind(&fixed).present() {
        // It cut the corner diagonally: each axis alone leads to a present
        // cell, both together to an absent one (at a solid's vertex on a
        // grid node, or where two walls meet at a node). Back into the cell
        // it came from, which is present.
        for d in 0..D {
            back_in(&mut fixed, d);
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

    /// An L-shaped 2D domain: cells (0..4, 1..3) ∪ (2..4, 0..1), grid 5 × 4.
    fn l_shape() -> GridMesh<2> {
        let mut m = GridMesh::<2>::new(1.0, [0, 0], [5, 4]);
        for c in 0..m.cell_count() {
            let [i, j] = m.cell_coords(c);
            if (i < 4 && (1..3).contains(&j)) || ((2..4).contains(&i) && j == 0) {
                m.set_kind(c, CellKind::Domain);
            }
        }
        m
    }

    /// At the re-entrant corner of the L (node (2, 1), cell (1, 0) absent):
    /// a point that crosses one face is put back across it; one that cuts
    /// the corner diagonally (each axis alone stays in the domain) goes back
    /// into its own cell. Before, the diagonal one was counted as having
    /// left the mesh, and stopped the run (the weir with a chamfered crest).
    #[test]
    fn a_point_that_cuts_a_corner_is_put_back() {
        let m = l_shape();
        let v = |x: f64, y: f64| Vector::<2>::new(x, y);
        let mut x = v(1.5, 0.8);
        assert_eq!(destination(&m, &v(1.5, 1.2), &mut x), Destination::Projected);
        assert!((x - v(1.5, 1.0)).norm() < 1e-8, "{x:?}");
        let mut x = v(1.95, 0.95);
        assert_eq!(destination(&m, &v(2.05, 1.05), &mut x), Destination::Projected);
        assert!((x - v(2.0, 1.0)).norm() < 1e-8 && x[0] > 2.0 && x[1] > 1.0, "{x:?}");
        let mut x = v(2.5, 1.5);
        assert_eq!(destination(&m, &v(2.4, 1.4), &mut x), Destination::Stay);
    }

    #[test]
    fn walls_and_reentrant_corner() {
        let m = l_shape();
        let nc = NodeConditions::new(&m, WallKind::Slip, Contact::Separable);
        let at = |i, j| (nc.wall_below[m.node_index([i, j])], nc.wall_above[m.node_index([i, j])]);
        assert_eq!(at(1, 1), (0b10, 0), "bed of the upper channel: solid below");
        assert_eq!(at(1, 3), (0, 0b10), "ceiling of the upper channel: solid above");
        assert_eq!(at(0, 2), (0b01, 0), "left wall: solid to the left");
        assert_eq!(at(0, 1), (0b11, 0), "box corner: both");
        assert_eq!((at(2, 1).0 & 0x0f, at(2, 1).1 & 0x0f), (0, 0), "re-entrant corner (the brink): no wall");
        assert_eq!(nc.corner(m.node_index([2, 1])), 0b11, "the brink: a corner, missing cell below-left");
        for (i, j) in [(1, 1), (0, 1), (2, 0), (3, 1), (4, 2)] {
            assert_eq!(nc.corner(m.node_index([i, j])), 0, "({i}, {j}) is no corner");
        }
        assert_eq!(at(2, 0), (0b11, 0), "foot of the drop face");
        assert_eq!(at(4, 2), (0, 0b01), "right wall: solid to the right");
        assert_eq!(at(3, 1), (0, 0), "interior");
        // Full volume: an interior node of a Kuhn mesh touches 6 triangles.
        assert!((nc.full_volume[m.node_index([3, 1])] - 6.0 * 0.5 / 3.0).abs() < 1e-12);
    }

    /// A re-entrant corner holds water that presses into its missing wedge
    /// on both axes and lets water leave along either: at the brink of the
    /// L, and along the vertical edge of a square hole in 3D (a pier),
    /// also where that edge meets the floor.
    #[test]
    fn a_reentrant_corner_holds_what_presses_into_its_wedge() {
        let m = l_shape();
        let nc = NodeConditions::new(&m, WallKind::Slip, Contact::Separable);
        let brink = m.node_index([2, 1]);
        let v = |x, y| Vector::<2>::new(x, y);
        assert_eq!(nc.contact_mask(brink, &v(-0.5, -1.0)), 0b01, "moving into the wedge: along the nearer face");
        assert_eq!(nc.contact_mask(brink, &v(1.0, -1.0)), 0, "over the brink: free");
        assert_eq!(nc.contact_mask(brink, &v(-1.0, 0.5)), 0, "up off the bed: free");
        assert_eq!(nc.contact_mask(brink, &v(-1.0, -0.1)), 0b10, "back along the bed: the bed holds");
        let mut a = v(-5.0, -6.0);
        nc.apply_walls_to_acceleration(brink, &v(0.0, 0.0), &mut a, 1e-3);
        assert_eq!(a, v(0.0, 0.0), "pushed into the wedge from rest: stays");
        let mut a = v(-1.0, -9.81);
        nc.apply_walls_to_acceleration(brink, &v(-0.2, -1.0), &mut a, 1e-3);
        assert_eq!(a, v(0.2 / 1e-3, -9.81), "moving down into it: along the drop's face");
        let bilateral = NodeConditions::new(&m, WallKind::Slip, Contact::Bilateral);
        assert_eq!(bilateral.contact_mask(brink, &v(-0.5, -1.0)), 0, "bilateral: free, as before");

        let mut pier = GridMesh::<3>::new(1.0, [0, 0, 0], [4, 2, 4]);
        for c in 0..pier.cell_count() {
            let [i, _, k] = pier.cell_coords(c);
            if !(i >= 2 && k >= 2) {
                pier.set_kind(c, CellKind::Domain);
            }
        }
        let nc = NodeConditions::new(&pier, WallKind::Slip, Contact::Separable);
        let code = 0b101 | 1 << 4 | 1 << 6;
        for j in [0, 1] {
            let n = pier.node_index([2, j, 2]);
            assert_eq!(nc.corner(n), code, "edge node at height {j}");
            let (w, mut a) = (Vector::<3>::zeros(), Vector::<3>::new(3.0, -9.81, 2.0));
            nc.apply_walls_to_acceleration(n, &w, &mut a, 1e-3);
            assert_eq!((a[0], a[2]), (0.0, 0.0), "pushed into the pier at height {j}");
            assert_eq!(nc.contact_mask(n, &Vector::<3>::new(-0.3, 0.2, 0.1)), 0, "away from it at height {j}");
        }
        assert_eq!(nc.corner(pier.node_index([3, 1, 2])), 0, "on the pier's face: a wall, no corner");
    }

    #[test]
    fn separable_walls_hold_water_that_presses_and_let_go_of_water_that_leaves() {
        let m = l_shape();
        let bed = m.node_index([1, 1]);
        let corner = m.node_index([0, 1]);
        let v = |x, y| Vector::<2>::new(x, y);
        let apply = |nc: &NodeConditions, n, mut u: Vector<2>| {
            nc.apply_walls(n, &mut u);
            u
        };
        let slip = NodeConditions::new(&m, WallKind::Slip, Contact::Separable);
        assert_eq!(apply(&slip, bed, v(1.0, -2.0)), v(1.0, 0.0), "into the bed: normal part removed");
        assert_eq!(apply(&slip, bed, v(1.0, 2.0)), v(1.0, 2.0), "leaving the bed: free");
        assert_eq!(apply(&slip, corner, v(-1.0, 2.0)), v(0.0, 2.0), "corner: each wall on its own axis");
        let grip = NodeConditions::new(&m, WallKind::NoSlip, Contact::Separable);
        assert_eq!(apply(&grip, bed, v(1.0, 0.0)), v(0.0, 0.0), "touching a no-slip wall: held");
        assert_eq!(apply(&grip, bed, v(1.0, 0.5)), v(1.0, 0.5), "leaving a no-slip wall: free");
        let glue = NodeConditions::new(&m, WallKind::Slip, Contact::Bilateral);
        assert_eq!(apply(&glue, bed, v(1.0, 2.0)), v(1.0, 0.0), "bilateral: held both ways");
        // Accelerations through the velocity they lead to: at rest on the bed
        // under gravity the bed holds; moving away, gravity may slow it;
        // striking it, the normal velocity is taken out.
        let dt = 0.01;
        let mut a = v(0.5, -9.81);
        slip.apply_walls_to_acceleration(bed, &v(0.0, 0.0), &mut a, dt);
        assert_eq!(a, v(0.5, 0.0));
        let mut a = v(0.5, -9.81);
        slip.apply_walls_to_acceleration(bed, &v(0.0, 1.0), &mut a, dt);
        assert_eq!(a, v(0.5, -9.81), "still leaving after the step");
        let mut a = v(0.0, -9.81);
        slip.apply_walls_to_acceleration(bed, &v(0.0, 0.05), &mut a, dt);
        assert!((0.05 + a[1] * dt).abs() < 1e-15, "would reach the bed: stopped on it, a = {a:?}");
        let mut a = v(0.0, -9.81);
        assert_eq!(slip.apply_walls_to_acceleration(bed, &v(1.0, -2.0), &mut a, dt), 0b10);
        assert_eq!(a, v(0.0, 2.0 / dt), "striking the bed: the normal velocity is removed");
        // The remapped velocity keeps the axes held at the acceleration,
        // whatever its sign: a node pressed onto a wall does not leave it on
        // the momentum it has left over.
        let mut u = v(0.3, 1e-9);
        NodeConditions::hold(0b10, &mut u);
        assert_eq!(u, v(0.3, 0.0));
        let mut a = v(0.0, -9.81);
        glue.apply_walls_to_acceleration(bed, &v(1.0, -2.0), &mut a, dt);
        assert_eq!(a, v(0.0, 0.0), "bilateral: the acceleration is held, as before");
    }
}
