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
//! Only the layer's nodes up to the stream's top `bed + y` take the
//! prescribed velocity; above it the opening is the channel's end wall
//! ([`Inflow::open`]), so that the water next to it can rise and fall with
//! the level it follows.

use crate::core::boundary::walls::{NodeConditions, NO_INFLOW};
use crate::core::geometry::{Layer, LayerCell};
use crate::core::mesh::{simplices_per_cell, GridMesh, Vector};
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
    /// The nodes of the layer's cells ([`Inflow::attach`]).
    ends: Vec<OpeningNode>,
    /// The inflow's id in the node conditions and the wall bit of its face
    /// (`wall_below` for an opening on a low face, `wall_above` on a high one).
    id: u16,
    face_bit: u8,
    low_face: bool,
    stress: InitialStress,
    water: Water,
    g: f64,
    ppe: usize,
}

/// The least height of a discharge inflow's top row of points, as a share
/// of the cell ([`Discharge::seed`]).
const THIN_ROW: f64 = 0.25;

/// A node of a discharge inflow's layer: its height and whether the grid
/// already puts a wall of the opening's face on it (the layer's outer nodes).
#[derive(Debug, Clone, Copy)]
struct OpeningNode {
    node: usize,
    y: f64,
    walled: bool,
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
    /// constant `follow_time`; it starts at `min_depth` (or the depth of
    /// the water next to it, [`Inflow::meet_water`]).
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
            ends: Vec::new(),
            id: NO_INFLOW,
            face_bit: 1 << layer.face.axis(),
            low_face: layer.face.sign() < 0.0,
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

    /// Starts a discharge inflow at the depth of the water the scene puts
    /// next to it (up to the opening's height) when that water is a pool
    /// the discharge enters subcritically (deeper than the critical depth
    /// and the least depth), not at its least depth: a stream starting
    /// shallower than the pool it feeds ran in as a jet and launched a surge
    /// down the channel. A supercritical stream is set at its opening, so
    /// it keeps starting at its least depth.
    pub fn meet_water(&mut self, particles: &Particles<D>, mesh: &GridMesh<D>) {
        let Some(d) = &mut self.discharge else { return };
        let ns = simplices_per_cell(D);
        let mut inner = d.inner.clone();
        inner.sort_unstable();
        let volume: f64 = (0..particles.len())
            .filter(|&i| mesh.locate(&particles.x[i]).is_some_and(|l| inner.binary_search(&(l.elem / ns)).is_ok()))
            .map(|i| particles.volume(i))
            .sum();
        let measured = volume / (mesh.h * d.width);
        let critical = (d.q * d.q / d.g).cbrt();
        if measured > d.min_depth.max(critical) {
            d.depth = measured.min(d.max_depth);
            self.template.clear();
            d.seed(mesh, &mut self.template);
        }
    }

    /// Lets a discharge inflow, inflow `id` of `nc`, move the nodes of its
    /// layer's cells between the opening and the end wall ([`Inflow::open`]);
    /// nothing for a velocity inflow, whose whole opening is prescribed.
    pub fn attach(&mut self, id: u16, mesh: &GridMesh<D>, nc: &NodeConditions) {
        let Some(d) = &mut self.discharge else { return };
        let ns = simplices_per_cell(D);
        let elements = |lc: &LayerCell<D>| lc.cell * ns..(lc.cell + 1) * ns;
        let mut nodes: Vec<usize> =
            d.cells.iter().flat_map(elements).flat_map(|e| mesh.element_nodes(e).into_iter().take(D + 1)).collect();
        nodes.sort_unstable();
        nodes.dedup();
        let walls = if d.low_face { &nc.wall_below } else { &nc.wall_above };
        d.ends = nodes
            .into_iter()
            .map(|n| OpeningNode { node: n, y: mesh.node_position(n)[1], walled: walls[n] & d.face_bit != 0 })
            .collect();
        d.id = id;
    }

    /// Where a discharge inflow's stream is: every node of the layer's cells
    /// the stream fills, even in part (the nodes below `bed + depth + cell`),
    /// takes its velocity; those above are the channel's end wall (the
    /// face's wall, with the scene's contact rule), so the water there is
    /// held from leaving through the opening but free to rise and fall
    /// along it. A prescribed velocity over the whole opening held the water
    /// next to it at the stream's depth: with the depth following that
    /// water, a pool deeper than the stream's start was fed by a jet under a
    /// standing eddy that sent velocity noise of 0.05–0.08 m/s down a
    /// subcritical channel (docs/VALIDATION.md). A wall from the first node
    /// above the stream's top put the top nodes of the cell that holds the
    /// stream's surface under the wall, beside prescribed nodes below, and
    /// left noise of 0.006–0.012 m/s at the opening; from a row higher the
    /// opening is as quiet as a velocity inflow, and the depth crossing a
    /// row switches nodes that carry next to no water.
    pub fn open(&self, nc: &mut NodeConditions) {
        let Some(d) = &self.discharge else { return };
        let top = d.bed + d.depth + self.spacing * (1.0 - 1e-9);
        let walls = if d.low_face { &mut nc.wall_below } else { &mut nc.wall_above };
        for o in &d.ends {
            let stream = o.y < top;
            nc.inflow[o.node] = if stream { d.id } else { NO_INFLOW };
            walls[o.node] = if stream && !o.walled { walls[o.node] & !d.face_bit } else { walls[o.node] | d.face_bit };
        }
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
    ///
    /// A top row thinner than [`THIN_ROW`] of a cell is seeded with the row
    /// below it (that row's points then cover up to `bed + y`): a depth a
    /// hair above a grid line, as a pool level measured to round-off gives,
    /// seeded a row of points of next to no volume in every batch.
    fn seed(&self, mesh: &GridMesh<D>, template: &mut Vec<(Vector<D>, f64, f64)>) {
        let top = self.bed + self.depth;
        let thin = THIN_ROW * mesh.h;
        for lc in &self.cells {
            let mut hi = lc.hi;
            hi[1] = hi[1].min(top);
            if hi[1] <= lc.lo[1] || (hi[1] - lc.lo[1] < thin && lc.lo[1] > self.bed + thin) {
                continue;
            }
            if top > lc.hi[1] && top - lc.hi[1] < thin {
                hi[1] = top;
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
