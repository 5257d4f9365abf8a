//! Where every point was last located: its element and shape function
//! values, kept between steps so that a point is located once per step.

use crate::core::mesh::{GridMesh, Location, Vector, MAX_NODES};
use crate::core::particles::permute;

/// Where every point was when it was last mapped: its element and its shape
/// function values there.
///
/// The point pass has to locate each point at its new position anyway (to
/// know where it went), so it keeps the result; the next step's point pass
/// reads it instead of locating again, and the mapping is done in the same
/// pass ([`crate::core::point_pass`]). Only the mapping and the point pass
/// write it, and only with what [`GridMesh::locate`] returned, so every
/// stored element id is an element of the mesh it was checked against.
#[derive(Debug, Clone, Default)]
pub struct Locations {
    pub(crate) elem: Vec<u32>,
    pub(crate) weights: Vec<[f64; MAX_NODES]>,
    /// Element slots of the mesh the points were located on: every id in
    /// `elem` is below it.
    slots: usize,
    tmp_elem: Vec<u32>,
    tmp_weights: Vec<[f64; MAX_NODES]>,
}

impl Locations {
    /// Room for `capacity` points.
    pub fn with_capacity(capacity: usize) -> Self {
        Locations {
            elem: Vec::with_capacity(capacity),
            weights: Vec::with_capacity(capacity),
            slots: 0,
            tmp_elem: Vec::new(),
            tmp_weights: Vec::new(),
        }
    }

    /// Number of points located.
    pub fn len(&self) -> usize {
        self.elem.len()
    }

    /// True when no point is located.
    pub fn is_empty(&self) -> bool {
        self.elem.is_empty()
    }

    /// Removes the locations at `indices` as [`Particles::swap_remove_sorted`]
    /// removes the points.
    pub fn swap_remove_sorted(&mut self, indices: &[u32]) {
        for &i in indices.iter().rev() {
            self.elem.swap_remove(i as usize);
            self.weights.swap_remove(i as usize);
        }
    }

    /// Reorders the locations as [`Particles::sort_by_cell`] reordered the
    /// points (`order` from [`crate::core::particles::SortScratch::order`]).
    pub fn permute(&mut self, order: &[u32]) {
        permute(&mut self.elem, order, &mut self.tmp_elem);
        permute(&mut self.weights, order, &mut self.tmp_weights);
    }

    /// `n` locations on a mesh with `slots` element slots (new ones at element 0).
    pub(crate) fn reset(&mut self, n: usize, slots: usize) {
        assert!(slots > 0 && slots <= u32::MAX as usize, "element slots must fit a u32");
        self.slots = slots;
        self.elem.resize(n, 0);
        self.weights.resize(n, [0.0; MAX_NODES]);
    }

    /// Panics unless these are the locations of `n` points on `mesh`: the
    /// precondition of the unchecked indexing in the passes.
    pub(crate) fn check<const D: usize>(&self, n: usize, mesh: &GridMesh<D>) {
        assert!(self.elem.len() == n && self.weights.len() == n, "locations out of date");
        assert!(self.slots == mesh.element_slots(), "locations from another mesh");
    }
}

/// Locates a point that is known to be inside the grid.
#[inline]
pub(crate) fn locate<const D: usize>(mesh: &GridMesh<D>, x: &Vector<D>) -> Location {
    // Every point was checked to be inside the mesh at the end of the previous step.
    mesh.locate(x).expect("material point outside the grid")
}
