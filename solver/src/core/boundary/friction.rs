//! Bed friction: a wall shear stress from open-channel practice, carried
//! through the depth of the water over the wall.
//!
//! The stress is `τ = ρ c_f |U| U` with `U` the mean tangential velocity of
//! the water column over a wall node and, for **Manning's n**, `c_f = g n² /
//! R^(1/3)`; for a **log-law roughness height** `k_s` (Keulegan's rough-wall
//! law for the mean velocity, `U/u* = ln(12 R / k_s) / κ`), `c_f = (κ /
//! ln(12 R / k_s))²`. `R` is the hydraulic radius, taken as the local depth
//! (a wide channel): the water thickness along the inward normal from the
//! wall, from the nodal fill ratios at samples a cell apart
//! ([`WallFriction`]).
//!
//! Both laws relate the bed shear to the depth-mean velocity, and in a real
//! channel turbulence carries that shear up through the depth. This model
//! resolves no turbulence (its water is nearly inviscid), so a stress
//! applied to the wall nodes alone would slow only the bed layer while the
//! water above kept accelerating: the channel would run shallower than the
//! law's normal depth. The wall force `τ A_i` of each wall node (`A_i = ∫ N_i
//! dΓ`: half of each adjacent grid face for an axis wall, from points spread
//! over a solid's surface for a solid) is therefore spread over its column
//! as a body force, in proportion to the water at each depth sample; in
//! uniform flow it balances gravity along the bed at the law's normal
//! depth. It is a nodal force, formed with the other forces before the
//! wall conditions, so the walls hold whatever part of it points into them;
//! a share never reverses a node's velocity along it ([`friction_share`],
//! the one place the rule is applied). A wall node feels friction while its
//! wall held it in the step before (the walls decide contact after the
//! forces); water leaving the wall feels none.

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
    /// How its contact with the wall is read.
    contact: WallContact,
    /// Its depth samples, `samples[first..first + count]`.
    first: u32,
    count: u32,
}

/// Where a friction node's contact with its wall is read: the wall
/// conditions' own decision of the step before (friction is a force, formed
/// before this step's walls decide).
#[derive(Debug, Clone, Copy)]
enum WallContact {
    /// The box wall normal to this axis held the node.
    Axis(u8),
    /// Solid node `i` of [`SolidWalls::nodes`] touched its solid.
    Solid(u32),
}

/// The friction of every wall of a run that has one.
#[derive(Debug, Clone)]
pub struct WallFriction<const D: usize> {
    nodes: Vec<FrictionNode<D>>,
    samples: Vec<DepthSample>,
    /// Per mesh node, the number of column samples it takes friction from
    /// (empty without friction): each share is limited to that part of the
    /// node's velocity, so that all of them together never reverse it.
    touches: Vec<u32>,
    h: f64,
    rho: f64,
    g: f64,
}

/// Depth samples along `-normal` from `start`, a cell apart from half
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
        WallFriction { nodes: Vec::new(), samples: Vec::new(), touches: Vec::new(), h: 1.0, rho: 0.0, g: 0.0 }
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
        let mut out = WallFriction { nodes: Vec::new(), samples: Vec::new(), touches: Vec::new(), h: mesh.h, rho, g };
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
                        let contact = WallContact::Axis(d as u8);
                        out.nodes.push(FrictionNode { node: n as u32, normal, area, law, contact, first, count });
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
            let mut solid_node = vec![u32::MAX; mesh.node_count()];
            for (i, sn) in solids.nodes.iter().enumerate() {
                solid_node[sn.node as usize] = i as u32;
            }
            for (n, &a) in area.iter().enumerate() {
                // A node off the solid nodes has no wall condition to be in contact through.
                if a <= 0.0 || solid_node[n] == u32::MAX {
                    continue;
                }
                let Some((i, p)) = nearest(solids.shapes(), &mesh.node_position(n)) else { continue };
                let Some(law) = solid_laws.get(i).copied().flatten() else { continue };
                let (first, count) = depth_samples(mesh, &p.point, &p.normal, &mut out.samples);
                let contact = WallContact::Solid(solid_node[n]);
                out.nodes.push(FrictionNode { node: n as u32, normal: p.normal, area: a, law, contact, first, count });
            }
        }
        if !out.nodes.is_empty() {
            out.touches = vec![0; mesh.node_count()];
            for f in &out.nodes {
                for s in &out.samples[f.first as usize..(f.first + f.count) as usize] {
                    for j in 0..=D {
                        if s.weights[j] > 0.0 {
                            out.touches[s.nodes[j] as usize] += 1;
                        }
                    }
                }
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

    /// The water column over friction node `f`: its depth, the water
    /// thickness along the normal (`h Σ fill` over the samples up to the
    /// first dry one, at least a tenth of a cell), its fill-weighted mean
    /// velocity, the number of wet samples and the sum of their fills. Fill ratios are of mass
    /// (`m / ρ V_full`) and velocities `p / m`: the mapped mass and momentum,
    /// which depend on no density.
    fn column(&self, f: &FrictionNode<D>, mass: &[f64], momentum: &[Vector<D>], full: &[f64]) -> Column<D> {
        let (mut sum, mut flow, mut wet) = (0.0, Vector::<D>::zeros(), 0);
        for s in &self.samples[f.first as usize..(f.first + f.count) as usize] {
            let fill = self.fill(s, mass, full);
            if fill <= 0.0 {
                break;
            }
            let mut u = Vector::<D>::zeros();
            for j in 0..=D {
                let k = s.nodes[j] as usize;
                if mass[k] > 0.0 {
                    u += momentum[k] * (s.weights[j] / mass[k]);
                }
            }
            sum += fill;
            flow += u * fill;
            wet += 1;
        }
        Column { depth: (sum * self.h).max(0.1 * self.h), mean: flow / sum.max(f64::MIN_POSITIVE), wet, fills: sum }
    }

    /// The fill ratio of the water at a depth sample (0 dry, 1 full), from
    /// the nodal masses against the mass of water filling each node's share.
    #[inline]
    fn fill(&self, s: &DepthSample, mass: &[f64], full: &[f64]) -> f64 {
        let mut fill = 0.0;
        for j in 0..=D {
            let n = s.nodes[j] as usize;
            if full[n] > 0.0 {
                fill += s.weights[j] * (mass[n] / (self.rho * full[n])).min(1.0);
            }
        }
        fill
    }

    /// Friction as nodal forces, added to `force` before the accelerations
    /// and the wall conditions are formed (so the walls hold what friction
    /// pushes into them, as they hold every other force). Manning's and the
    /// log law are laws of the depth-mean velocity, and the shear they give
    /// is carried up the depth by turbulence this model does not resolve; so
    /// each friction node in contact with its wall (as the walls decided in
    /// the step before: `held`, the axes the box walls held, and `touching`,
    /// the solid nodes' contacts) takes the stress of
    /// its column's mean tangential velocity `U` (from the mapped momenta
    /// `momentum` and masses `mass`), `τ = ρ c_f |U| U`, and its wall force
    /// `τ A_i` is spread over the column as a body force, in proportion to
    /// the water at each sample and by the shape functions there: in uniform
    /// flow, gravity along the bed balances it at exactly the law's normal
    /// depth. No node's velocity along a force is reversed by the step
    /// ([`friction_share`] limits each share).
    #[allow(clippy::too_many_arguments)]
    pub fn apply(
        &self,
        nc: &NodeConditions,
        mass: &[f64],
        momentum: &[Vector<D>],
        held: &[u8],
        touching: &[bool],
        force: &mut [Vector<D>],
        dt: f64,
    ) {
        let full = &nc.full_volume;
        for f in &self.nodes {
            let n = f.node as usize;
            let m = mass[n];
            if m <= 0.0 || nc.inflow[n] != crate::core::boundary::NO_INFLOW {
                continue;
            }
            let in_contact = match f.contact {
                WallContact::Axis(d) => held[n] & (1 << d) != 0,
                WallContact::Solid(i) => touching.get(i as usize).copied().unwrap_or(false),
            };
            // Away from the wall (water leaving it): no friction.
            if !in_contact {
                continue;
            }
            let c = self.column(f, mass, momentum, full);
            let ut = c.mean - f.normal * c.mean.dot(&f.normal);
            let cf = f.law.coefficient(self.g, c.depth);
            let total_force = self.rho * cf * ut.norm_squared() * f.area;
            if total_force <= 0.0 || c.wet == 0 {
                continue;
            }
            let dir = ut / ut.norm();
            let samples = &self.samples[f.first as usize..f.first as usize + c.wet];
            for s in samples {
                let share = total_force * self.fill(s, mass, full) / c.fills;
                for j in 0..=D {
                    let k = s.nodes[j] as usize;
                    let mk = mass[k];
                    if mk <= 0.0 || s.weights[j] <= 0.0 || nc.inflow[k] != crate::core::boundary::NO_INFLOW {
                        continue;
                    }
                    let along = momentum[k].dot(&dir) / mk / self.touches[k].max(1) as f64;
                    force[k] -= dir * friction_share(share * s.weights[j], along, mk, dt);
                }
            }
        }
    }
}

/// A friction node's water column (see [`WallFriction::column`]).
struct Column<const D: usize> {
    depth: f64,
    mean: Vector<D>,
    wet: usize,
    /// The sum of the wet samples' fills (the depth in cells).
    fills: f64,
}

/// The force (N, or N/m in 2D) with which a node of mass `mass` takes its
/// share `force` of a column's friction in a step `dt`, against its velocity
/// `along` in the direction of the column's flow: all of it while the step
/// would not reverse that velocity, at most what stops it, none when the
/// node does not move with the flow.
#[inline]
pub fn friction_share(force: f64, along: f64, mass: f64, dt: f64) -> f64 {
    if along <= 0.0 || mass <= 0.0 || dt <= 0.0 {
        return 0.0;
    }
    force.min(along * mass / dt)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn friction_slows_and_never_reverses() {
        // Δv = Δt F / m = 1e-4 · 0.1 / 0.1 = 1e-4: all of the share.
        assert_eq!(friction_share(0.1, 1.0, 0.1, 1e-4), 0.1);
        // A share that would stop the node within the step: what stops it.
        assert!((friction_share(1e6, 0.5, 1e-6, 1.0) - 0.5e-6).abs() < 1e-18);
        // A node moving against the column's flow is not pushed.
        assert_eq!(friction_share(1.0, -1.0, 1.0, 1.0), 0.0);
        // Manning: c_f = g n² / R^(1/3).
        assert!((Friction::Manning(0.012).coefficient(9.81, 0.125) - 9.81 * 1.44e-4 / 0.5).abs() < 1e-15);
    }
}
