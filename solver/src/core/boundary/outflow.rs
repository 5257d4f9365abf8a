//! Outflow openings (pressure controlled, points removed), as in the paper's
//! §3: a point in an outflow cell is removed and its mass counted; the
//! nodes of the outflow face get the prescribed pressure as a traction, on
//! the faces whose domain cell holds water.

use serde::{Deserialize, Serialize};

use crate::core::geometry::Layer;
use crate::core::mesh::{simplices_per_cell, CellKind, GridMesh, Vector};
use crate::core::water::Water;

/// Pressure prescribed at an outflow opening.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutflowPressure {
    /// Zero traction: a free outfall.
    Zero,
    /// p = ρ0 |g| (level − y) with a fixed level.
    Hydrostatic,
    /// Hydrostatic with the level following the water depth one cell upstream of
    /// the outlet (first-order filter with time constant `follow_time`) until
    /// that depth is within 10 % of `level`, then `level`: while the channel
    /// fills, the outlet pushes only as hard as the water that is there (no
    /// spurious bed pressure, paper §4); afterwards it acts as `hydrostatic`.
    HydrostaticFollowing,
    /// Hydrostatic with a level that lets long surface waves leave instead of
    /// reflecting them: the level moves with the depth-mean velocity u through
    /// the opening so that the shallow-water invariant entering the domain,
    /// u − 2√(g h), keeps its mean-state value ū − 2√(g h0), where h0 is
    /// `level` above the opening's bottom and ū the running mean of u (time
    /// constant `absorb_time`, or `mean_velocity` when the scene gives it). In
    /// steady flow u = ū and the level is `level`; a wave arriving at the
    /// outlet raises u and the level with it, as the wave would if the
    /// channel went on.
    HydrostaticAbsorbing,
}

impl OutflowPressure {
    /// True for the kinds whose level changes as the run goes on.
    pub fn level_moves(self) -> bool {
        matches!(self, OutflowPressure::HydrostaticFollowing | OutflowPressure::HydrostaticAbsorbing)
    }
}

/// What an outflow opening prescribes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutflowInput {
    /// The pressure kind.
    pub pressure: OutflowPressure,
    /// Water level for the hydrostatic kinds (m).
    pub level: Option<f64>,
    /// Time constant of the level filter of `hydrostatic_following` (s).
    pub follow_time: f64,
    /// Time constant of the running mean velocity of `hydrostatic_absorbing` (s).
    pub absorb_time: f64,
    /// The mean-state outward velocity of `hydrostatic_absorbing` (m/s), held
    /// instead of the running mean when given.
    pub mean_velocity: Option<f64>,
}

/// One simplex next to an opening and one of its nodes on it: a pressure p
/// in the simplex pushes that node outwards with p × `weight`.
#[derive(Debug, Clone, Copy)]
struct Share {
    /// The domain cell holding the simplex (the traction acts while it is wet).
    cell: usize,
    /// Height of the simplex's centroid (m).
    centroid: f64,
    /// The node on the opening.
    node: usize,
    /// (∇N·n) V of the node in the simplex (m, or m² in 3D).
    weight: f64,
}

/// A pressure-controlled opening that removes points.
#[derive(Debug, Clone)]
pub struct Outflow<const D: usize> {
    /// Prescribed pressure kind.
    pub pressure: OutflowPressure,
    /// Current water level for the hydrostatic kinds (m).
    pub level: f64,
    /// The scene's level: fixed for `hydrostatic`, the cap for `hydrostatic_following`.
    target: f64,
    /// Filtered water depth next to the outlet (m), for `hydrostatic_following`.
    measured: f64,
    /// True once the followed level has reached the target and holds it.
    latched: bool,
    /// Time constant of the level filter (s).
    follow_time: f64,
    /// Running mean of the depth-mean outward velocity (m/s), for
    /// `hydrostatic_absorbing`; `None` until water first reaches the opening.
    mean_velocity: Option<f64>,
    /// Time constant of that running mean (s).
    absorb_time: f64,
    /// True when the scene gives the mean velocity (it is then held).
    mean_given: bool,
    /// The nodes of the opening's faces, each once (for the mean velocity).
    face_nodes: Vec<usize>,
    /// Outward unit normal of the domain at the opening.
    normal: Vector<D>,
    /// Boundary faces: (domain cell, face nodes, node count, level probe cell).
    faces: Vec<(usize, [usize; 1 << 3], usize, usize)>,
    /// What each simplex next to the opening contributes to the outward
    /// force on each of its nodes on the opening, per unit pressure.
    shares: Vec<Share>,
    /// Lowest y of the opening (the bed for the following level).
    bed: f64,
    /// Width of the water column next to the outlet times its z extent.
    column_section: f64,
    /// Total mass removed.
    pub mass_out: f64,
    /// Points removed.
    pub removed: u64,
    /// True once water has reached the opening (the traction is on).
    pub active: bool,
}

/// What an outflow changes as a run goes on: its level and the filter
/// behind it, and its counters. Saved in a checkpoint
/// ([`crate::core::state`]); the rest is rebuilt from the scene.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct OutflowState {
    level: f64,
    measured: f64,
    latched: bool,
    mass_out: f64,
    removed: u64,
    active: bool,
    /// Absent in checkpoints written before `hydrostatic_absorbing`.
    #[serde(default)]
    mean_velocity: Option<f64>,
}

impl<const D: usize> Outflow<D> {
    /// The state a checkpoint keeps.
    pub fn state(&self) -> OutflowState {
        OutflowState {
            level: self.level,
            measured: self.measured,
            latched: self.latched,
            mass_out: self.mass_out,
            removed: self.removed,
            active: self.active,
            mean_velocity: self.mean_velocity,
        }
    }

    /// Puts back a state from [`Outflow::state`].
    pub fn restore(&mut self, s: &OutflowState) {
        (self.level, self.measured, self.latched) = (s.level, s.measured, s.latched);
        (self.mass_out, self.removed, self.active) = (s.mass_out, s.removed, s.active);
        self.mean_velocity = s.mean_velocity;
    }
}

impl<const D: usize> Outflow<D> {
    /// Collects the opening's boundary faces.
    pub fn new(spec: &OutflowInput, layer: &Layer<D>, mesh: &GridMesh<D>) -> Self {
        let face = layer.face;
        let a = face.axis();
        let mut normal = Vector::<D>::zeros();
        normal[a] = face.sign();
        let (mut faces, mut shares) = (Vec::new(), Vec::new());
        for &inner in &layer.inner {
            // Nodes of the face shared by the layer cell and its domain cell.
            let ijk = mesh.cell_coords(inner);
            let mut base = ijk;
            if face.sign() > 0.0 {
                base[a] += 1;
            }
            let mut nodes = [0usize; 8];
            let mut count = 0;
            let tang: Vec<usize> = (0..D).filter(|&d| d != a).collect();
            for bits in 0..(1usize << (D - 1)) {
                let mut n = base;
                for (k, &d) in tang.iter().enumerate() {
                    if bits & (1 << k) != 0 {
                        n[d] += 1;
                    }
                }
                nodes[count] = mesh.node_index(n);
                count += 1;
            }
            // The level is read one cell upstream of the outlet column, where
            // points leaving through the opening do not thin the water out.
            let mut up = ijk;
            up[a] -= face.sign() as i64;
            let probe = mesh.cell_index(up).filter(|&c| mesh.kind(c) == CellKind::Domain).unwrap_or(inner);
            faces.push((inner, nodes, count, probe));
            // Every simplex of the domain cell with a node on the opening: the
            // outward share (∇N·n) V of each such node.
            let ns = simplices_per_cell(D);
            for e in inner * ns..(inner + 1) * ns {
                let (en, grads) = (mesh.element_nodes(e), mesh.element_grads(e));
                let centroid = en[..=D].iter().map(|&n| mesh.node_position(n)[1]).sum::<f64>() / (D + 1) as f64;
                for j in 0..=D {
                    let weight = grads[j].dot(&normal) * mesh.element_volume();
                    if nodes[..count].contains(&en[j]) && weight != 0.0 {
                        shares.push(Share { cell: inner, centroid, node: en[j], weight });
                    }
                }
            }
        }
        let mut face_nodes: Vec<usize> = faces.iter().flat_map(|f| f.1[..f.2].iter().copied()).collect();
        face_nodes.sort_unstable();
        face_nodes.dedup();
        let mut extent = 1.0;
        for d in 0..D {
            if d != 1 && d != a {
                extent *= layer.hi[d] - layer.lo[d];
            }
        }
        let column_section = if a == 1 { 1.0 } else { mesh.h * extent };
        Outflow {
            pressure: spec.pressure,
            level: if spec.pressure == OutflowPressure::HydrostaticFollowing {
                layer.lo[1]
            } else {
                spec.level.unwrap_or(layer.lo[1])
            },
            target: spec.level.unwrap_or(f64::INFINITY),
            measured: layer.lo[1],
            latched: false,
            follow_time: spec.follow_time,
            mean_velocity: spec.mean_velocity,
            absorb_time: spec.absorb_time,
            mean_given: spec.mean_velocity.is_some(),
            face_nodes,
            normal,
            faces,
            shares,
            bed: layer.lo[1],
            column_section,
            mass_out: 0.0,
            removed: 0,
            active: false,
        }
    }

    /// Adds the outflow traction to the nodal forces. `cell_volume(c)` is the
    /// point volume in domain cell `c` this step; `mass` and `momentum` are the
    /// mapped nodal fields (for the absorbing level).
    pub fn apply_traction(
        &mut self,
        water: &Water,
        g: f64,
        dt: f64,
        cell_volume: impl Fn(usize) -> f64,
        (mass, momentum): (&[f64], &[Vector<D>]),
        force: &mut [Vector<D>],
    ) {
        if self.pressure == OutflowPressure::Zero {
            return;
        }
        self.active = self.faces.iter().any(|f| cell_volume(f.0) > 0.0);
        if !self.active {
            return;
        }
        if self.pressure == OutflowPressure::HydrostaticFollowing {
            let vol: f64 = self.faces.iter().map(|f| cell_volume(f.3)).sum();
            let depth = self.bed + vol / self.column_section;
            let k = (dt / self.follow_time).min(1.0);
            self.measured += k * (depth - self.measured);
            // Follow the water until it is within 10 % of the target, then hold
            // the target: the subcritical outlet depth is the boundary's to set.
            if self.measured >= self.bed + 0.9 * (self.target - self.bed) {
                self.latched = true;
            }
            self.level = if self.latched { self.target } else { self.measured.min(self.target) };
        }
        if self.pressure == OutflowPressure::HydrostaticAbsorbing {
            let (m, p) =
                self.face_nodes.iter().fold((0.0, 0.0), |(m, p), &n| (m + mass[n], p + momentum[n].dot(&self.normal)));
            if m > 0.0 {
                let u = p / m;
                let mean = self.mean_velocity.get_or_insert(u);
                if !self.mean_given {
                    *mean += (dt / self.absorb_time).min(1.0) * (u - *mean);
                }
                self.level = absorbing_level(self.bed, self.target, u, *mean, g);
            }
        }
        // The traction is the force that water at rest at the prescribed
        // level would exert across the opening, element by element as the
        // water inside pushes (one pressure per simplex, at its centroid), so
        // that at rest at that level the two cancel node by node.
        for s in &self.shares {
            if cell_volume(s.cell) > 0.0 {
                let p = water.rho0 * g * (self.level - s.centroid).max(0.0);
                force[s.node] -= self.normal * (p * s.weight);
            }
        }
    }
}

/// The level of `hydrostatic_absorbing`: the depth h at which the incoming
/// shallow-water invariant u − 2√(g h) of the outward velocity `u` equals
/// its mean-state value `mean` − 2√(g h0), with h0 = `target` − `bed`.
pub fn absorbing_level(bed: f64, target: f64, u: f64, mean: f64, g: f64) -> f64 {
    let c = ((g * (target - bed).max(0.0)).sqrt() + 0.5 * (u - mean)).max(0.0);
    bed + c * c / g
}

#[cfg(test)]
mod tests {
    use super::absorbing_level;

    /// A small long wave running out through the opening: its velocity and
    /// elevation are related by u' = η' √(g/h0); the absorbing level is the
    /// wave's own surface, so the boundary pushes back exactly as the water
    /// beyond it would, and sends nothing back.
    #[test]
    fn the_absorbing_level_rides_an_outgoing_wave() {
        let (g, h0, mean) = (9.81, 0.2, 0.5);
        assert!((absorbing_level(0.0, h0, mean, mean, g) - h0).abs() < 1e-15);
        for eta in [1e-4, -1e-4, 1e-3] {
            let u = mean + eta * (g / h0).sqrt();
            let level = absorbing_level(0.0, h0, u, mean, g);
            // Second order in the wave's steepness.
            assert!((level - (h0 + eta)).abs() < 2.0 * eta * eta / h0, "eta {eta}: level {level}");
        }
        // In a simple wave of the nonlinear shallow-water equations running
        // out of the domain, u − 2√(g h) is the same everywhere: the level is
        // the wave's depth exactly.
        let h = 0.26;
        let u = mean + 2.0 * ((g * h).sqrt() - (g * h0).sqrt());
        assert!((absorbing_level(0.0, h0, u, mean, g) - h).abs() < 1e-12);
        // The bed offsets the level; the depth never goes negative.
        assert!((absorbing_level(1.0, 1.0 + h0, mean, mean, g) - (1.0 + h0)).abs() < 1e-12);
        assert_eq!(absorbing_level(0.0, h0, mean - 10.0, mean, g), 0.0);
    }
}
