//! Bed friction: a wall shear stress from open-channel practice, applied as
//! a tangential traction at the wall nodes.
//!
//! The stress is `τ = ρ c_f |u| u` with the tangential velocity `u` of the
//! node and, for **Manning's n**, `c_f = g n² / R^(1/3)`; for a **log-law
//! roughness height** `k_s` (Keulegan's rough-wall law for the mean
//! velocity, `U/u* = ln(12 R / k_s) / κ`), `c_f = (κ / ln(12 R / k_s))²`.
//! `R` is the hydraulic radius, taken as the local depth (a wide channel):
//! the water thickness along the inward normal from the wall, from the
//! nodal fill ratios at points half a cell apart ([`WallFriction`]).
//!
//! The traction is integrated over the node's share of the wall area (`A_i =
//! ∫ N_i dΓ`: half of each adjacent grid face for an axis wall, from points
//! spread over a solid's surface for a solid) and acts on the velocity the
//! node reaches in the step, after the wall conditions: `Δv = −Δt τ A_i /
//! m_i` along the tangential velocity, limited so that it never reverses it
//! ([`friction_step`], the one place the rule is applied). A node leaving
//! the wall feels none.

use serde::{Deserialize, Serialize};

use crate::core::boundary::solids::{nearest, SolidWalls};
use crate::core::boundary::walls::NodeConditions;
use crate::core::geometry::for_each_cell;
use crate::core::mesh::{GridMesh, Vector, MAX_NODES};

/// Von Kármán's constant.
const KAPPA: f64 = 0.41;

/// A wall's friction law.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Friction {
    /// Manning's n (s/m^(1/3)).
    Manning(f64),
    /// Log-law roughness height k_s (m).
    Roughness(f64),
}

impl Friction {
    /// The friction coefficient `c_f` of `τ = ρ c_f |u| u` at depth `r`.
    #[inline]
    pub fn coefficient(self, g: f64, r: f64) -> f64 {
        match self {
            Friction::Manning(n) => g * n * n / r.cbrt(),
            // Below a depth of k_s / 4 the log law has no meaning: held there.
            Friction::Roughness(ks) => (KAPPA / (12.0 * r / ks).max(3.0).ln()).powi(2),
        }
    }
}

/// The friction rule on one node: `trial` is the velocity the node reaches
/// in the step with the wall conditions applied, `u` its velocity now, `n`
/// the wall's unit normal (into the solid), `cf` the friction coefficient,
/// `area` the node's wall area, `mass` its mass. The tangential part of
/// `trial` loses `Δt ρ c_f |u_t|² A / m`, at most all of it.
#[inline]
#[allow(clippy::too_many_arguments)]
pub fn friction_step<const D: usize>(
    trial: &mut Vector<D>,
    u: &Vector<D>,
    n: &Vector<D>,
    cf: f64,
    rho: f64,
    area: f64,
    mass: f64,
    dt: f64,
) {
    let tangential = *trial - n * trial.dot(n);
    let speed = tangential.norm();
    if speed <= 0.0 || mass <= 0.0 {
        return;
    }
    let ut = u - n * u.dot(n);
    let loss = (dt * rho * cf * ut.norm_squared() * area / mass).min(speed);
    *trial -= tangential * (loss / speed);
}

/// Where the depth over a wall node is read: a point inside the water, as
/// the mesh nodes and weights of its element.
#[derive(Debug, Clone, Copy)]
struct DepthSample {
    nodes: [u32; MAX_NODES],
    weights: [f64; MAX_NODES],
}

/// One wall node that feels friction.
#[derive(Debug, Clone, Copy)]
struct FrictionNode<const D: usize> {
    node: u32,
    /// Unit normal into the wall.
    normal: Vector<D>,
    /// The node's share of the wall area (m², m in 2D).
    area: f64,
    law: Friction,
    /// Its depth samples, `samples[first..first + count]`.
    first: u32,
    count: u32,
}

/// The friction of every wall of a run that has one.
#[derive(Debug, Clone)]
pub struct WallFriction<const D: usize> {
    nodes: Vec<FrictionNode<D>>,
    samples: Vec<DepthSample>,
    h: f64,
    rho: f64,
    g: f64,
}

/// Depth samples along `-normal` from `start`, half a cell apart from half
/// a cell on, while they stay in present cells (at most 400).
fn depth_samples<const D: usize>(
    mesh: &GridMesh<D>,
    start: &Vector<D>,
    normal: &Vector<D>,
    out: &mut Vec<DepthSample>,
) -> (u32, u32) {
    let first = out.len() as u32;
    for k in 0..400 {
        let x = start - normal * ((k as f64 + 0.5) * mesh.h);
        match mesh.locate(&x) {
            Some(l) if mesh.kind(l.cell).present() => {
                out.push(DepthSample { nodes: l.nodes.map(|n| n as u32), weights: l.weights })
            }
            _ => break,
        }
    }
    (first, out.len() as u32 - first)
}

impl<const D: usize> WallFriction<D> {
    /// No friction anywhere.
    pub fn none() -> Self {
        WallFriction { nodes: Vec::new(), samples: Vec::new(), h: 1.0, rho: 0.0, g: 0.0 }
    }

    /// Friction `boxes` on the axis walls normal to the first `axes` axes
    /// (the z walls of an extruded 2D scene are left frictionless), and
    /// `solids[i]` on solid `i`'s surface; `rho` the water's density and
    /// `g` the magnitude of gravity.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        mesh: &GridMesh<D>,
        nc: &NodeConditions,
        boxes: Option<Friction>,
        axes: usize,
        solids: &SolidWalls<D>,
        solid_laws: &[Option<Friction>],
        rho: f64,
        g: f64,
    ) -> Self {
        let mut out = WallFriction { nodes: Vec::new(), samples: Vec::new(), h: mesh.h, rho, g };
        let h = mesh.h;
        if let Some(law) = boxes {
            let present = |ijk: [i64; D]| mesh.kind_at(ijk).present();
            for n in 0..mesh.node_count() {
                let ijk = mesh.node_coords(n);
                for d in 0..D.min(axes) {
                    for (bits, side) in [(nc.wall_below[n], -1.0), (nc.wall_above[n], 1.0)] {
                        if bits & (1 << d) == 0 {
                            continue;
                        }
                        // The faces around the node in the wall's plane whose
                        // water side is present and solid side is not.
                        let (mut lo, mut hi) = (ijk.map(|i| i - 1), ijk.map(|i| i + 1));
                        lo[d] = ijk[d];
                        hi[d] = ijk[d] + 1;
                        let mut faces = 0;
                        for_each_cell(&lo, &hi, |mut c| {
                            if side > 0.0 {
                                c[d] -= 1;
                            }
                            let mut beyond = c;
                            beyond[d] += side as i64;
                            if present(c) && !present(beyond) {
                                faces += 1;
                            }
                        });
                        let area = faces as f64 * h.powi(D as i32 - 1) / (1 << (D - 1)) as f64;
                        if area <= 0.0 {
                            continue;
                        }
                        let mut normal = Vector::<D>::zeros();
                        normal[d] = side;
                        let (first, count) = depth_samples(mesh, &mesh.node_position(n), &normal, &mut out.samples);
                        out.nodes.push(FrictionNode { node: n as u32, normal, area, law, first, count });
                    }
                }
            }
        }
        if solid_laws.iter().any(Option::is_some) {
            let mut area = vec![0.0; mesh.node_count()];
            let z = (mesh.origin[D - 1], mesh.origin[D - 1] + mesh.cells[D - 1] as f64 * h);
            for (i, shape) in solids.shapes().iter().enumerate() {
                if solid_laws.get(i).copied().flatten().is_none() {
                    continue;
                }
                for (x, a) in shape.surface_samples::<D>(0.25 * h, z) {
                    if let Some(l) = mesh.locate(&x).filter(|l| mesh.kind(l.cell).present()) {
                        for j in 0..=D {
                            area[l.nodes[j]] += l.weights[j] * a;
                        }
                    }
                }
            }
            for (n, &a) in area.iter().enumerate() {
                if a <= 0.0 {
                    continue;
                }
                let Some((i, p)) = nearest(solids.shapes(), &mesh.node_position(n)) else { continue };
                let Some(law) = solid_laws.get(i).copied().flatten() else { continue };
                let (first, count) = depth_samples(mesh, &p.point, &p.normal, &mut out.samples);
                out.nodes.push(FrictionNode { node: n as u32, normal: p.normal, area: a, law, first, count });
            }
        }
        out
    }

    /// True if no wall has friction.
    pub fn is_empty(&self) -> bool {
        self.nodes.is_empty()
    }

    /// Number of wall nodes with friction.
    pub fn len(&self) -> usize {
        self.nodes.len()
    }

    /// The local depth over friction node `k`: the water thickness along its
    /// normal, `h Σ fill` over its samples up to the first dry one (at
    /// least a tenth of a cell).
    fn depth(&self, f: &FrictionNode<D>, volume: &[f64], full: &[f64]) -> f64 {
        let mut sum = 0.0;
        for s in &self.samples[f.first as usize..(f.first + f.count) as usize] {
            let mut fill = 0.0;
            for j in 0..=D {
                let n = s.nodes[j] as usize;
                if full[n] > 0.0 {
                    fill += s.weights[j] * (volume[n] / full[n]).min(1.0);
                }
            }
            if fill <= 0.0 {
                break;
            }
            sum += fill;
        }
        (sum * self.h).max(0.1 * self.h)
    }

    /// Friction on the nodal accelerations (walls already applied): each
    /// friction node with mass, touching its wall, loses the tangential
    /// velocity [`friction_step`] takes in the step from the velocity it
    /// reaches, `p/m + a Δt` with `p` its mapped momentum; the stress is that
    /// of its velocity `velocity` (walls applied).
    #[allow(clippy::too_many_arguments)]
    pub fn apply(
        &self,
        nc: &NodeConditions,
        mass: &[f64],
        momentum: &[Vector<D>],
        volume: &[f64],
        velocity: &[Vector<D>],
        accel: &mut [Vector<D>],
        dt: f64,
    ) {
        for f in &self.nodes {
            let n = f.node as usize;
            let m = mass[n];
            if m <= 0.0 || nc.inflow[n] != crate::core::boundary::NO_INFLOW {
                continue;
            }
            let u = velocity[n];
            let trial = momentum[n] / m + accel[n] * dt;
            // Leaving the wall: no friction.
            if trial.dot(&f.normal) < -1e-9 * trial.norm() {
                continue;
            }
            let cf = f.law.coefficient(self.g, self.depth(f, volume, &nc.full_volume));
            let mut slowed = trial;
            friction_step(&mut slowed, &u, &f.normal, cf, self.rho, f.area, m, dt);
            accel[n] += (slowed - trial) / dt;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn friction_slows_and_never_reverses() {
        let n = Vector::<2>::new(0.0, -1.0);
        let u = Vector::<2>::new(1.0, 0.0);
        let mut v = u;
        friction_step(&mut v, &u, &n, 0.01, 1000.0, 0.01, 0.1, 1e-4);
        // Δv = Δt ρ c_f u² A / m = 1e-4 · 1000 · 0.01 · 1 · 0.01 / 0.1 = 1e-4.
        assert!((v[0] - (1.0 - 1e-4)).abs() < 1e-12 && v[1] == 0.0, "{v:?}");
        let mut v = u;
        friction_step(&mut v, &u, &n, 1e6, 1000.0, 1.0, 1e-6, 1.0);
        assert_eq!(v, Vector::<2>::zeros(), "limited to a stop");
        // Manning: c_f = g n² / R^(1/3).
        assert!((Friction::Manning(0.012).coefficient(9.81, 0.125) - 9.81 * 1.44e-4 / 0.5).abs() < 1e-15);
    }
}
