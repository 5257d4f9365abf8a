//! Walls: which velocity components a node holds at zero.
//!
//! A node is on a wall normal to axis `d` when all the mesh cells around it
//! lie on one side along `d`. Frictionless walls zero that velocity
//! component; no-slip walls zero all of them. A node at a re-entrant corner
//! of the domain (the brink of a free overfall) has cells on both sides along
//! every axis and is left free, so water leaves the corner without the
//! vertical fixity the paper blames for its high bed pressure; a point that
//! would cut the corner into the solid is put back on the wall by the point
//! pass ([`crate::core::point_pass`]).
//!
//! [`NodeConditions::apply_walls`] is the one place the wall condition is
//! applied to nodes, velocities and accelerations alike; [`destination`] is
//! the one place it is applied to a moved point.

use serde::{Deserialize, Serialize};

use crate::core::geometry::for_each_cell;
use crate::core::mesh::{simplices_per_cell, CellKind, GridMesh, Vector};

/// Wall behaviour.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WallKind {
    /// Frictionless: the normal velocity is zero, the tangential one free.
    Slip,
    /// Both components zero.
    NoSlip,
}

/// No inflow at this node.
pub const NO_INFLOW: u16 = u16::MAX;

/// Kinematic conditions of every node, fixed for the run.
#[derive(Debug, Clone)]
pub struct NodeConditions {
    /// Bit `d` set: the velocity component `d` is held at zero (a wall).
    pub fixed_axes: Vec<u8>,
    /// Inflow id whose velocity the node takes, or [`NO_INFLOW`].
    pub inflow: Vec<u16>,
    /// Volume share of the node in the domain and inflow elements around it
    /// (Σ V_e / (D+1)): a node whose mapped point volume falls well short of
    /// it is at a free surface.
    pub full_volume: Vec<f64>,
}

impl NodeConditions {
    /// Derives wall and inflow conditions from the cell kinds.
    pub fn new<const D: usize>(mesh: &GridMesh<D>, walls: WallKind) -> Self {
        let nn = mesh.node_count();
        let mut fixed_axes = vec![0u8; nn];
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
        for (n, fixed) in fixed_axes.iter_mut().enumerate() {
            let ijk = mesh.node_coords(n);
            let lo = ijk.map(|i| i - 1);
            let hi = ijk.map(|i| i + 1);
            let mut below = [false; 3];
            let mut above = [false; 3];
            let mut any = false;
            for_each_cell(&lo, &hi, |cell| {
                if mesh.kind_at(cell).present() {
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
            let mut bits = 0u8;
            for d in 0..D {
                if !(below[d] && above[d]) {
                    bits |= 1 << d;
                }
            }
            if walls == WallKind::NoSlip && bits != 0 {
                bits = (1 << D) - 1;
            }
            *fixed = bits;
        }
        NodeConditions { fixed_axes, inflow, full_volume }
    }

    /// Zeroes the wall-normal components of a nodal vector (velocity or acceleration).
    #[inline]
    pub fn apply_walls<const D: usize>(&self, n: usize, v: &mut Vector<D>) {
        let bits = self.fixed_axes[n];
        if bits != 0 {
            for d in 0..D {
                if bits & (1 << d) != 0 {
                    v[d] = 0.0;
                }
            }
        }
    }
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
/// took it out, onto the face of the cell it came from.
pub(crate) fn destination<const D: usize>(mesh: &GridMesh<D>, old: &Vector<D>, x: &mut Vector<D>) -> Destination {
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

    #[test]
    fn walls_and_reentrant_corner() {
        let m = l_shape();
        let nc = NodeConditions::new(&m, WallKind::Slip);
        let at = |i, j| nc.fixed_axes[m.node_index([i, j])];
        assert_eq!(at(1, 1), 0b10, "bed of the upper channel: v_y fixed");
        assert_eq!(at(0, 2), 0b01, "left wall: v_x fixed");
        assert_eq!(at(0, 1), 0b11, "box corner: both fixed");
        assert_eq!(at(2, 1), 0b00, "re-entrant corner (the brink): free");
        assert_eq!(at(2, 0), 0b11, "foot of the drop face");
        assert_eq!(at(3, 1), 0b00, "interior");
        let ns = NodeConditions::new(&m, WallKind::NoSlip);
        assert_eq!(ns.fixed_axes[m.node_index([1, 1])], 0b11);
        // Full volume: an interior node of a Kuhn mesh touches 6 triangles.
        assert!((nc.full_volume[m.node_index([3, 1])] - 6.0 * 0.5 / 3.0).abs() < 1e-12);
    }
}
