//! Inflow openings (velocity controlled, points added), as in the paper's
//! §3: every node of an inflow layer cell moves with the prescribed
//! velocity; new points are seeded in the layer whenever the previous batch
//! has travelled one cell, by tracked distance (which stays right when Δt or
//! the velocity changes).
//!
//! **By discharge** ([`Discharge`]): the opening's discharge `q` is held and
//! its depth is free. Every step the depth `y` of the water just inside the
//! opening (the point volume of the domain cells next to the layer over
//! their width) is followed by a first-order filter and kept between a least
//! depth and the opening's height; the prescribed velocity is `q / y`. The
//! volume owed, `∫ q dt`, is counted, and whenever it reaches a batch of the
//! current depth (`y × cell`, per unit width) a batch seeded over the
//! layer's cells up to `bed + y` is created and its volume taken off the
//! count, at the distance the stream has travelled since (owed / y). The
//! mass created is then `ρ q t` to within one batch, whatever the depth did.

use crate::core::geometry::{Layer, LayerCell};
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

/// The state of an inflow given by its discharge (see the module doc).
#[derive(Debug, Clone)]
pub struct Discharge<const D: usize> {
    /// Discharge per unit width (m²/s): the scene's discharge over the
    /// opening's z extent in 3D.
    pub q: f64,
    /// Least depth (m).
    pub min_depth: f64,
    /// Greatest depth: the opening's height (m).
    pub max_depth: f64,
    /// Depth now (m).
    pub depth: f64,
    /// Time constant of the depth filter (s).
    pub follow_time: f64,
    /// Volume per unit width owed since the last batch (m²).
    owed: f64,
    /// The layer's cells and the domain cells next to them.
    cells: Vec<LayerCell<D>>,
    inner: Vec<usize>,
    /// Lowest y of the opening.
    bed: f64,
    /// z extent of the opening (1 in 2D).
    width: f64,
    stress: InitialStress,
    water: Water,
    g: f64,
    ppe: usize,
}

/// A velocity- or discharge-controlled opening that creates points.
#[derive(Debug, Clone)]
pub struct Inflow<const D: usize> {
    /// Unit vector into the domain.
    pub direction: Vector<D>,
    /// Velocity history (unused by a discharge inflow).
    pub hydrograph: Hydrograph,
    /// The discharge, for an inflow given by one.
    pub discharge: Option<Discharge<D>>,
    /// One batch of points at zero offset: position, mass, density.
    template: Vec<(Vector<D>, f64, f64)>,
    /// Distance the last batch has travelled (m).
    travelled: f64,
    /// Cell length along the flow (m).
    spacing: f64,
    /// Total mass created so far.
    pub mass_in: f64,
    /// Mass of the batch that filled the layer at the start.
    pub start_mass: f64,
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
        Inflow {
            direction,
            hydrograph,
            discharge: None,
            template,
            travelled: 0.0,
            spacing: mesh.h,
            mass_in: 0.0,
            start_mass: 0.0,
            batches: 0,
        }
    }

    /// An inflow that holds discharge `q` (m²/s in 2D, m³/s in 3D) over the
    /// layer's opening, its depth following the water between `min_depth`
    /// and the opening's height (see the module doc), filtered with time
    /// constant `follow_time`; it starts at `min_depth`.
    #[allow(clippy::too_many_arguments)]
    pub fn with_discharge(
        layer: &Layer<D>,
        q: f64,
        min_depth: f64,
        follow_time: f64,
        stress: InitialStress,
        mesh: &GridMesh<D>,
        water: &Water,
        g: f64,
        ppe: usize,
    ) -> Self {
        let mut inflow = Inflow::new(layer, Hydrograph::constant(0.0), stress, mesh, water, g, ppe);
        let width = if D == 3 { layer.hi[2] - layer.lo[2] } else { 1.0 };
        let max_depth = layer.hi[1] - layer.lo[1];
        let d = Discharge {
            q: q / width,
            min_depth,
            max_depth,
            depth: min_depth.min(max_depth),
            follow_time,
            owed: 0.0,
            cells: layer.cells.clone(),
            inner: layer.inner.clone(),
            bed: layer.lo[1],
            width,
            stress,
            water: *water,
            g,
            ppe,
        };
        inflow.template.clear();
        d.seed(mesh, &mut inflow.template);
        inflow.discharge = Some(d);
        inflow
    }

    /// Speed prescribed at time `t` (m/s, into the domain).
    pub fn speed(&self, t: f64) -> f64 {
        match &self.discharge {
            Some(d) => d.q / d.depth,
            None => self.hydrograph.at(t),
        }
    }

    /// Mass rate the opening supplies at time `t` (kg/s; per metre in 2D)
    /// at density `rho`: `ρ q`, or `ρ v h` over the opening.
    pub fn mass_rate(&self, t: f64, rho: f64) -> f64 {
        match &self.discharge {
            Some(d) => rho * d.q * d.width,
            None => rho * self.hydrograph.at(t) * self.template.iter().map(|p| p.1 / p.2).sum::<f64>() / self.spacing,
        }
    }

    /// Velocity vector prescribed at time `t`.
    pub fn velocity(&self, t: f64) -> Vector<D> {
        self.direction * self.speed(t)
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
        self.start_mass = self.mass_in;
    }

    /// Advances the tracked distance by one step and seeds the batches it
    /// calls for; a discharge inflow first follows the depth of the water
    /// next to it, from `cell_volume(c)`, the point volume of domain cell `c`
    /// this step.
    pub fn advance(
        &mut self,
        particles: &mut Particles<D>,
        t_new: f64,
        dt: f64,
        mesh: &GridMesh<D>,
        cell_volume: impl Fn(usize) -> f64,
    ) {
        if let Some(d) = &mut self.discharge {
            let column: f64 = d.inner.iter().map(|&c| cell_volume(c)).sum();
            let measured = column / (mesh.h * d.width);
            let k = (dt / d.follow_time).min(1.0);
            d.depth = (d.depth + k * (measured - d.depth)).clamp(d.min_depth, d.max_depth);
            d.owed += d.q * dt;
            while d.owed >= d.depth * self.spacing * (1.0 - 1e-12) {
                d.owed -= d.depth * self.spacing;
                let offset = (d.owed / d.depth).max(0.0);
                self.template.clear();
                d.seed(mesh, &mut self.template);
                let v = self.direction * (d.q / d.depth);
                for &(x, m, rho) in &self.template {
                    particles.push(x + self.direction * offset, v, m, rho);
                    self.mass_in += m;
                }
                self.batches += 1;
            }
            return;
        }
        let speed = self.hydrograph.at(t_new);
        self.travelled += speed * dt;
        while self.travelled >= self.spacing * (1.0 - 1e-12) {
            self.travelled -= self.spacing;
            let offset = self.travelled.max(0.0);
            self.emit(particles, offset, self.direction * speed);
        }
    }
}

/// What an inflow changes as a run goes on: the distance the last batch
/// travelled, the batch it seeds (a discharge inflow re-seeds it as its
/// depth changes), the counters and, for a discharge inflow, its filtered
/// depth and owed volume. Saved in a checkpoint ([`crate::core::state`]);
/// the rest is rebuilt from the scene.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct InflowState {
    travelled: f64,
    /// The batch template, `D + 2` numbers a point: position, mass, density.
    template: Vec<f64>,
    mass_in: f64,
    start_mass: f64,
    batches: u64,
    /// Depth and owed volume of a discharge inflow.
    discharge: Option<(f64, f64)>,
}

impl<const D: usize> Inflow<D> {
    /// The state a checkpoint keeps.
    pub fn state(&self) -> InflowState {
        let mut template = Vec::with_capacity(self.template.len() * (D + 2));
        for (x, m, rho) in &self.template {
            template.extend(x.iter());
            template.extend([*m, *rho]);
        }
        InflowState {
            travelled: self.travelled,
            template,
            mass_in: self.mass_in,
            start_mass: self.start_mass,
            batches: self.batches,
            discharge: self.discharge.as_ref().map(|d| (d.depth, d.owed)),
        }
    }

    /// Puts back a state from [`Inflow::state`] of the same inflow; refuses
    /// one of another shape (a discharge state for a velocity inflow, a
    /// template that is not whole points).
    pub fn restore(&mut self, s: &InflowState) -> Result<(), String> {
        if s.discharge.is_some() != self.discharge.is_some() {
            return Err("inflow kind differs".into());
        }
        if !s.template.len().is_multiple_of(D + 2) || s.template.iter().any(|v| !v.is_finite()) {
            return Err("inflow batch template is malformed".into());
        }
        self.template =
            s.template.chunks_exact(D + 2).map(|c| (Vector::<D>::from_column_slice(&c[..D]), c[D], c[D + 1])).collect();
        (self.travelled, self.mass_in, self.start_mass, self.batches) =
            (s.travelled, s.mass_in, s.start_mass, s.batches);
        if let (Some(d), Some((depth, owed))) = (&mut self.discharge, s.discharge) {
            (d.depth, d.owed) = (depth, owed);
        }
        Ok(())
    }
}

impl<const D: usize> Discharge<D> {
    /// Volume per unit width owed to the domain since the last batch (m²):
    /// the mass created plus `ρ × owed × width` is `ρ q t` exactly.
    pub fn owed(&self) -> f64 {
        self.owed
    }

    /// One batch at the current depth: the layer's cells up to `bed + depth`.
    fn seed(&self, mesh: &GridMesh<D>, template: &mut Vec<(Vector<D>, f64, f64)>) {
        let top = self.bed + self.depth;
        for lc in &self.cells {
            let mut hi = lc.hi;
            hi[1] = hi[1].min(top);
            if hi[1] <= lc.lo[1] {
                continue;
            }
            seed_cell(mesh, &lc.lo, &hi, self.ppe, |x, vol| {
                let rho = self.stress.density(&self.water, self.g, top, x[1]);
                template.push((x, rho * vol, rho));
            });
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
