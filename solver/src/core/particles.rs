//! Material points as flat arrays (struct of arrays).
//!
//! A point carries a fixed mass, its position, velocity and density; its
//! volume is `m / ρ` and its pressure follows from the density through the
//! equation of state (see [`crate::core::water`]), so nothing else needs
//! storing. The deviatoric (viscous) stress of a Newtonian fluid depends only
//! on the current strain rate and is evaluated per element each step.

use crate::core::mesh::{GridMesh, Vector};

/// All material points of a run.
#[derive(Debug, Clone, Default)]
pub struct Particles<const D: usize> {
    /// Positions (m).
    pub x: Vec<Vector<D>>,
    /// Velocities (m/s).
    pub v: Vec<Vector<D>>,
    /// Masses (kg; per unit thickness in 2D), fixed for the life of a point.
    pub mass: Vec<f64>,
    /// Densities (kg/m³).
    pub density: Vec<f64>,
}

impl<const D: usize> Particles<D> {
    /// An empty set with room for `capacity` points.
    pub fn with_capacity(capacity: usize) -> Self {
        Particles {
            x: Vec::with_capacity(capacity),
            v: Vec::with_capacity(capacity),
            mass: Vec::with_capacity(capacity),
            density: Vec::with_capacity(capacity),
        }
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.x.len()
    }

    /// True when there are no points.
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    /// Appends one point.
    pub fn push(&mut self, x: Vector<D>, v: Vector<D>, mass: f64, density: f64) {
        self.x.push(x);
        self.v.push(v);
        self.mass.push(mass);
        self.density.push(density);
    }

    /// Volume of point `i` (m³).
    #[inline]
    pub fn volume(&self, i: usize) -> f64 {
        self.mass[i] / self.density[i]
    }

    /// Total mass.
    pub fn total_mass(&self) -> f64 {
        self.mass.iter().sum()
    }

    /// Removes the points at `indices` (ascending, distinct) by moving the last
    /// points into their places: O(removed), where keeping the order would
    /// rewrite every point after the first one removed. Returns the mass removed.
    pub fn swap_remove_sorted(&mut self, indices: &[u32]) -> f64 {
        let mut removed = 0.0;
        // From the back, so that the point moved in is never one still to remove.
        for &i in indices.iter().rev() {
            let i = i as usize;
            removed += self.mass[i];
            self.x.swap_remove(i);
            self.v.swap_remove(i);
            self.mass.swap_remove(i);
            self.density.swap_remove(i);
        }
        removed
    }

    /// Reorders the points by grid cell (a counting sort), so that points that
    /// share nodes sit next to each other in memory. Pure locality: the physics
    /// does not depend on the order.
    pub fn sort_by_cell(&mut self, mesh: &GridMesh<D>, scratch: &mut SortScratch<D>) {
        let n = self.len();
        let cells = mesh.cell_count();
        scratch.keys.clear();
        scratch.keys.extend(self.x.iter().map(|x| mesh.cell_of(x).unwrap_or(0) as u32));
        scratch.counts.clear();
        scratch.counts.resize(cells + 1, 0);
        for &k in &scratch.keys {
            scratch.counts[k as usize + 1] += 1;
        }
        for c in 0..cells {
            scratch.counts[c + 1] += scratch.counts[c];
        }
        scratch.order.clear();
        scratch.order.resize(n, 0);
        for (i, &k) in scratch.keys.iter().enumerate() {
            let slot = &mut scratch.counts[k as usize];
            scratch.order[*slot as usize] = i as u32;
            *slot += 1;
        }
        // `scratch.order` stays readable ([`SortScratch::order`]) for data kept beside the points.
        permute(&mut self.x, &scratch.order, &mut scratch.vec);
        permute(&mut self.v, &scratch.order, &mut scratch.vec);
        permute(&mut self.mass, &scratch.order, &mut scratch.scalar);
        permute(&mut self.density, &scratch.order, &mut scratch.scalar);
    }
}

/// Reorders `data` so that entry `k` is the old entry `order[k]`, through `tmp`.
pub(crate) fn permute<T: Copy>(data: &mut Vec<T>, order: &[u32], tmp: &mut Vec<T>) {
    tmp.clear();
    tmp.extend(order.iter().map(|&i| data[i as usize]));
    std::mem::swap(data, tmp);
}

/// Reusable buffers for [`Particles::sort_by_cell`], so sorting allocates nothing
/// once the buffers have grown.
#[derive(Debug, Default)]
pub struct SortScratch<const D: usize> {
    keys: Vec<u32>,
    counts: Vec<u32>,
    order: Vec<u32>,
    vec: Vec<Vector<D>>,
    scalar: Vec<f64>,
}

impl<const D: usize> SortScratch<D> {
    /// The order of the last sort: new index `k` holds the point that was at `order()[k]`.
    pub fn order(&self) -> &[u32] {
        &self.order
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::mesh::CellKind;

    #[test]
    fn sort_keeps_every_point_and_orders_cells() {
        let mut mesh = GridMesh::<2>::new(0.1, [0, 0], [4, 4]);
        for c in 0..mesh.cell_count() {
            mesh.set_kind(c, CellKind::Domain);
        }
        let mut p = Particles::<2>::with_capacity(16);
        for i in 0..16 {
            let x = Vector::<2>::new(0.39 - 0.025 * i as f64, 0.05 + 0.02 * (i % 3) as f64);
            p.push(x, Vector::<2>::new(i as f64, 0.0), 1.0 + i as f64, 1000.0);
        }
        let before = p.total_mass();
        p.sort_by_cell(&mesh, &mut SortScratch::default());
        assert_eq!(p.len(), 16);
        assert!((p.total_mass() - before).abs() < 1e-12);
        let cells: Vec<usize> = p.x.iter().map(|x| mesh.cell_of(x).unwrap()).collect();
        assert!(cells.windows(2).all(|w| w[0] <= w[1]));
        // Fields travel together.
        for i in 0..16 {
            assert_eq!(p.mass[i], 1.0 + p.v[i][0]);
        }
    }

    #[test]
    fn swap_remove_drops_exactly_the_listed_points() {
        let mut p = Particles::<2>::with_capacity(6);
        for i in 0..6 {
            p.push(Vector::<2>::new(i as f64, 0.0), Vector::<2>::zeros(), i as f64 + 1.0, 1000.0);
        }
        // The last point is removed too: it must not be moved into a hole.
        let removed = p.swap_remove_sorted(&[1, 3, 5]);
        assert_eq!(removed, 2.0 + 4.0 + 6.0);
        let mut left: Vec<f64> = p.x.iter().map(|x| x[0]).collect();
        left.sort_by(f64::total_cmp);
        assert_eq!(left, vec![0.0, 2.0, 4.0]);
        assert!(p.x.iter().zip(&p.mass).all(|(x, &m)| m == x[0] + 1.0), "fields travel together");
    }
}
