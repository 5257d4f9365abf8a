//! Boundary conditions: walls, inflow (points added, velocity prescribed) and
//! outflow (points removed, pressure prescribed).
//!
//! **Walls** come from the grid: a node is on a wall normal to axis `d` when
//! all the mesh cells around it lie on one side along `d`. Frictionless walls
//! zero that velocity component; no-slip walls zero all of them. A node at a
//! re-entrant corner of the domain (the brink of a free overfall) has cells on
//! both sides along every axis and is left free, so water leaves the corner
//! without the vertical fixity the paper blames for its high bed pressure; a
//! point that would cut the corner into the solid is put back on the wall by
//! the position update ([`crate::transfer`]).
//!
//! **Inflow** (SOLVER.md §4): every node of an inflow layer cell moves with
//! the prescribed velocity; new points are seeded in the layer whenever the
//! previous batch has travelled one cell, by tracked distance.
//!
//! **Outflow** (SOLVER.md §5): a point in an outflow cell is removed and its
//! mass counted; the nodes of the outflow face get the prescribed pressure as
//! a traction, on the faces whose domain cell holds water.

use crate::constitutive::Water;
use crate::geometry::{for_each_cell, Geometry, Layer};
use crate::mesh::{simplices_per_cell, CellKind, GridMesh, Vector, MAX_NODES};
use crate::particles::Particles;
use crate::scene::{InflowSpec, InitialStress, OutflowPressure, OutflowSpec, Scene, WallKind};
use crate::seeding;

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

/// A piecewise-linear velocity history, constant beyond its ends.
#[derive(Debug, Clone)]
pub struct Hydrograph {
    points: Vec<(f64, f64)>,
}

impl Hydrograph {
    /// From the scene: the table if given, else the constant velocity.
    pub fn new(spec: &InflowSpec) -> Self {
        let points = if spec.hydrograph.is_empty() {
            vec![(0.0, spec.velocity)]
        } else {
            spec.hydrograph.iter().map(|r| (r[0], r[1])).collect()
        };
        Hydrograph { points }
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
    /// Prepares the batch template from the layer cells.
    pub fn new(spec: &InflowSpec, layer: &Layer<D>, mesh: &GridMesh<D>, water: &Water, g: f64, ppe: usize) -> Self {
        let a = spec.face.axis();
        let mut direction = Vector::<D>::zeros();
        direction[a] = -spec.face.sign();
        let top = layer.hi[1];
        let mut template = Vec::new();
        for lc in &layer.cells {
            seed_cell(mesh, &lc.lo, &lc.hi, ppe, |x, vol| {
                let p = match spec.stress {
                    InitialStress::Hydrostatic => (water.rho0 * g * (top - x[1])).max(0.0),
                    InitialStress::Zero => 0.0,
                };
                let rho = water.density_for(p);
                template.push((x, rho * vol, rho));
            });
        }
        Inflow {
            direction,
            hydrograph: Hydrograph::new(spec),
            template,
            travelled: 0.0,
            spacing: mesh.h,
            mass_in: 0.0,
            batches: 0,
        }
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

impl<const D: usize> Outflow<D> {
    /// Collects the opening's boundary faces.
    pub fn new(spec: &OutflowSpec, layer: &Layer<D>, mesh: &GridMesh<D>) -> Self {
        let a = spec.face.axis();
        let mut normal = Vector::<D>::zeros();
        normal[a] = spec.face.sign();
        let mut faces = Vec::new();
        for &inner in &layer.inner {
            // Nodes of the face shared by the layer cell and its domain cell.
            let ijk = mesh.cell_coords(inner);
            let mut base = ijk;
            if spec.face.sign() > 0.0 {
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
            up[a] -= spec.face.sign() as i64;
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

/// Seeds one cell's points over the part `[lo, hi]` of it (lo and hi inside one cell): the element pattern
/// in each of the cell's simplices, mapped affinely from the cell onto the
/// part. Calls `f(position, volume)` per point.
pub fn seed_cell<const D: usize>(
    mesh: &GridMesh<D>,
    lo: &Vector<D>,
    hi: &Vector<D>,
    ppe: usize,
    mut f: impl FnMut(Vector<D>, f64),
) {
    let pattern = seeding::pattern(D, ppe);
    let ns = simplices_per_cell(D);
    let size = hi - lo;
    let vol = size.iter().product::<f64>() / (ns * ppe) as f64;
    if vol <= 0.0 {
        return;
    }
    for s in 0..ns {
        let verts: [Vector<D>; MAX_NODES] = mesh.local_vertices(s);
        for b in &pattern {
            let mut xi = Vector::<D>::zeros();
            for k in 0..=D {
                xi += verts[k] * b[k];
            }
            let x = lo + xi.component_mul(&size);
            f(x, vol);
        }
    }
}

/// All boundary machinery of a run.
#[derive(Debug, Clone)]
pub struct Boundaries<const D: usize> {
    /// Per-node walls and inflow membership.
    pub nodes: NodeConditions,
    /// Inflow openings, in scene order.
    pub inflows: Vec<Inflow<D>>,
    /// Outflow openings, in scene order.
    pub outflows: Vec<Outflow<D>>,
}

impl<const D: usize> Boundaries<D> {
    /// Builds conditions and openings for a scene on its geometry.
    pub fn new(scene: &Scene, geo: &Geometry<D>, water: &Water) -> Self {
        let g = scene.g();
        let ppe = scene.particles.per_element;
        let inflows =
            scene.inflow.iter().zip(&geo.inflows).map(|(s, l)| Inflow::new(s, l, &geo.mesh, water, g, ppe)).collect();
        let outflows = scene.outflow.iter().zip(&geo.outflows).map(|(s, l)| Outflow::new(s, l, &geo.mesh)).collect();
        Boundaries { nodes: NodeConditions::new(&geo.mesh, scene.boundary.walls), inflows, outflows }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::CellKind;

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

    #[test]
    fn hydrograph_interpolates() {
        let spec = InflowSpec {
            face: crate::scene::Face::Left,
            min: vec![0.0, 0.0],
            max: vec![0.0, 1.0],
            velocity: 9.0,
            hydrograph: vec![vec![0.0, 0.0], vec![1.0, 2.0], vec![3.0, 2.0]],
            stress: InitialStress::Zero,
        };
        let h = Hydrograph::new(&spec);
        assert_eq!(h.at(-1.0), 0.0);
        assert!((h.at(0.5) - 1.0).abs() < 1e-12);
        assert_eq!(h.at(10.0), 2.0);
    }

    #[test]
    fn seeded_cell_volume_is_exact() {
        let m = l_shape();
        let c = m.cell_index([1, 1]).unwrap();
        let lo = m.cell_min(c);
        let hi = lo + Vector::<2>::new(1.0, 0.4);
        let mut vol = 0.0;
        let mut n = 0;
        seed_cell(&m, &lo, &hi, 6, |x, v| {
            assert!(x[1] > lo[1] && x[1] < hi[1]);
            vol += v;
            n += 1;
        });
        assert_eq!(n, 12);
        assert!((vol - 0.4).abs() < 1e-12);
    }
}
