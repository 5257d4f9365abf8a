//! Inflow openings (velocity controlled, points added), as in the paper's
//! §3: every node of an inflow layer cell moves with the prescribed
//! velocity; new points are seeded in the layer whenever the previous batch
//! has travelled one cell, by tracked distance (which stays right when Δt or
//! the velocity changes).

use crate::core::geometry::Layer;
use crate::core::mesh::{GridMesh, Vector};
use crate::core::particles::Particles;
use crate::core::seeding::{seed_cell, InitialStress};
use crate::core::water::Water;

/// A piecewise-linear velocity history, constant beyond its ends.
#[derive(Debug, Clone)]
pub struct Hydrograph {
    points: Vec<(f64, f64)>,
}

impl Hydrograph {
    /// From a table of (time, velocity) rows with increasing times, at
    /// least one.
    pub fn new(points: Vec<(f64, f64)>) -> Self {
        assert!(!points.is_empty(), "a hydrograph needs at least one row");
        Hydrograph { points }
    }

    /// A constant velocity.
    pub fn constant(velocity: f64) -> Self {
        Hydrograph { points: vec![(0.0, velocity)] }
    }

    /// Velocity at time `t`.
    pub fn at(&self, t: f64) -> f64 {
        let p = &self.points;
        if t <= p[0].0 {
            return p[0].1;
        }
        for w in p.windows(2) {
            if t <= w[1].0 {
                let s = (t - w[0].0) / (w[1].0 - w[0].0);
                return w[0].1 + s * (w[1].1 - w[0].1);
            }
        }
        p[p.len() - 1].1
    }

    /// Largest velocity of the table.
    pub fn max(&self) -> f64 {
        self.points.iter().map(|p| p.1).fold(0.0, f64::max)
    }
}

/// A velocity-controlled opening that creates points.
#[derive(Debug, Clone)]
pub struct Inflow<const D: usize> {
    /// Unit vector into the domain.
    pub direction: Vector<D>,
    /// Velocity history.
    pub hydrograph: Hydrograph,
    /// One batch of points at zero offset: position, mass, density.
    template: Vec<(Vector<D>, f64, f64)>,
    /// Distance the last batch has travelled (m).
    travelled: f64,
    /// Cell length along the flow (m).
    spacing: f64,
    /// Total mass created so far.
    pub mass_in: f64,
    /// Number of batches created.
    pub batches: u64,
}

impl<const D: usize> Inflow<D> {
    /// Prepares the batch template from the layer cells: `ppe` points per
    /// element, stressed as `stress` says below the opening's top.
    pub fn new(
        layer: &Layer<D>,
        hydrograph: Hydrograph,
        stress: InitialStress,
        mesh: &GridMesh<D>,
        water: &Water,
        g: f64,
        ppe: usize,
    ) -> Self {
        let a = layer.face.axis();
        let mut direction = Vector::<D>::zeros();
        direction[a] = -layer.face.sign();
        let top = layer.hi[1];
        let mut template = Vec::new();
        for lc in &layer.cells {
            seed_cell(mesh, &lc.lo, &lc.hi, ppe, |x, vol| {
                let rho = stress.density(water, g, top, x[1]);
                template.push((x, rho * vol, rho));
            });
        }
        Inflow { direction, hydrograph, template, travelled: 0.0, spacing: mesh.h, mass_in: 0.0, batches: 0 }
    }

    /// Velocity vector prescribed at time `t`.
    pub fn velocity(&self, t: f64) -> Vector<D> {
        self.direction * self.hydrograph.at(t)
    }

    /// Points in one batch.
    pub fn batch_len(&self) -> usize {
        self.template.len()
    }

    /// Mass of one batch.
    pub fn batch_mass(&self) -> f64 {
        self.template.iter().map(|t| t.1).sum()
    }

    /// Seeds a batch `offset` metres downstream of the layer's own positions.
    fn emit(&mut self, particles: &mut Particles<D>, offset: f64, velocity: Vector<D>) {
        for &(x, m, rho) in &self.template {
            particles.push(x + self.direction * offset, velocity, m, rho);
            self.mass_in += m;
        }
        self.batches += 1;
    }

    /// Fills the layer at the start of the run.
    pub fn start(&mut self, particles: &mut Particles<D>, t: f64) {
        let v = self.velocity(t);
        self.emit(particles, 0.0, v);
    }

    /// Advances the tracked distance by one step and seeds the batches it calls for.
    pub fn advance(&mut self, particles: &mut Particles<D>, t_new: f64, dt: f64) {
        let speed = self.hydrograph.at(t_new);
        self.travelled += speed * dt;
        while self.travelled >= self.spacing * (1.0 - 1e-12) {
            self.travelled -= self.spacing;
            let offset = self.travelled.max(0.0);
            self.emit(particles, offset, self.direction * speed);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hydrograph_interpolates() {
        let h = Hydrograph::new(vec![(0.0, 0.0), (1.0, 2.0), (3.0, 2.0)]);
        assert_eq!(h.at(-1.0), 0.0);
        assert!((h.at(0.5) - 1.0).abs() < 1e-12);
        assert_eq!(h.at(10.0), 2.0);
        assert_eq!(Hydrograph::constant(1.5).at(7.0), 1.5);
    }
}
