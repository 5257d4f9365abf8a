//! Outflow openings (pressure controlled, points removed), as in the paper's
//! §3: a point in an outflow cell is removed and its mass counted; the
//! nodes of the outflow face get the prescribed pressure as a traction, on
//! the faces whose domain cell holds water.

use serde::{Deserialize, Serialize};

use crate::core::geometry::Layer;
use crate::core::mesh::{CellKind, GridMesh, Vector};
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
    /// Outward unit normal of the domain at the opening.
    normal: Vector<D>,
    /// Boundary faces: (domain cell, face nodes, node count, level probe cell).
    faces: Vec<(usize, [usize; 1 << 3], usize, usize)>,
    /// Face area (m², or m in 2D).
    face_area: f64,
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
        }
    }

    /// Puts back a state from [`Outflow::state`].
    pub fn restore(&mut self, s: &OutflowState) {
        (self.level, self.measured, self.latched) = (s.level, s.measured, s.latched);
        (self.mass_out, self.removed, self.active) = (s.mass_out, s.removed, s.active);
    }
}

impl<const D: usize> Outflow<D> {
    /// Collects the opening's boundary faces.
    pub fn new(spec: &OutflowInput, layer: &Layer<D>, mesh: &GridMesh<D>) -> Self {
        let face = layer.face;
        let a = face.axis();
        let mut normal = Vector::<D>::zeros();
        normal[a] = face.sign();
        let mut faces = Vec::new();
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
        }
        let face_area = mesh.h.powi(D as i32 - 1);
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
            normal,
            faces,
            face_area,
            bed: layer.lo[1],
            column_section,
            mass_out: 0.0,
            removed: 0,
            active: false,
        }
    }

    /// Adds the outflow traction to the nodal forces. `cell_volume(c)` is the
    /// point volume in domain cell `c` this step.
    pub fn apply_traction(
        &mut self,
        mesh: &GridMesh<D>,
        water: &Water,
        g: f64,
        dt: f64,
        cell_volume: impl Fn(usize) -> f64,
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
        let share = self.face_area / (1usize << (D - 1)) as f64;
        for face in &self.faces {
            if cell_volume(face.0) <= 0.0 {
                continue;
            }
            for &n in &face.1[..face.2] {
                let y = mesh.node_position(n)[1];
                let p = water.rho0 * g * (self.level - y).max(0.0);
                force[n] -= self.normal * (p * share);
            }
        }
    }
}
