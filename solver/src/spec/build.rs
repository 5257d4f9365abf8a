//! From a valid scene to the core's input: coordinates in the run's
//! dimension, the geometry, the water, the boundaries, the seeded points.
//!
//! This is the one place where scene fields meet core types; errors from the
//! core are given back the names of the scene fields they are about.

use crate::core::boundary::{
    Boundaries, Friction, Hydrograph, Inflow, NodeConditions, Outflow, OutflowInput, SolidWalls, WallFriction,
};
use crate::core::geometry::{DomainBox, Geometry, GeometryError, GeometryInput, Opening, OpeningKind, Snap};
use crate::core::mesh::{simplices_per_cell, Vector};
use crate::core::monitor::Limits;
use crate::core::particles::Particles;
use crate::core::seeding::{seed_box, seed_cell};
use crate::core::solids::{Polygon, Shape, Surface};
use crate::core::timestep::TimeStepper;
use crate::core::water::Water;
use crate::core::{Options, Setup, Simulation};
use crate::error::{SceneError, SolverError};
use crate::spec::{FrictionSpec, InflowSpec, MaterialSpec, Scene, SolidSpec};

/// Converts a scene vector to run dimension, padding a missing z with `z`.
pub fn to_vector<const D: usize>(v: &[f64], z: f64) -> Vector<D> {
    Vector::<D>::from_fn(|d, _| if d < v.len() { v[d] } else { z })
}

/// A scene box in run coordinates (a 2D box in 3D spans `0..thickness` in z).
pub fn to_box<const D: usize>(min: &[f64], max: &[f64], thickness: f64) -> (Vector<D>, Vector<D>) {
    (to_vector::<D>(min, 0.0), to_vector::<D>(max, thickness))
}

/// The water of the scene's material.
pub fn water(m: &MaterialSpec) -> Water {
    Water::new(m.density, m.bulk_modulus, m.viscosity, m.cavitation_pressure)
}

/// A scene's friction as the core's law.
pub fn friction(f: &FrictionSpec) -> Option<Friction> {
    match (f.manning, f.roughness) {
        (Some(n), _) => Some(Friction::Manning(n)),
        (None, Some(k)) => Some(Friction::Roughness(k)),
        (None, None) => None,
    }
}

/// The shape of solid `i` of the scene in `D` dimensions; an STL file is
/// read here (relative to the scene's folder).
pub fn solid_shape<const D: usize>(scene: &Scene, i: usize, spec: &SolidSpec) -> Result<Shape, SceneError> {
    let field = |k: &str| format!("solids[{i}].{k}");
    let bad = |k: &str, value: String, allowed: String| SceneError::Invalid { field: field(k), value, allowed };
    if let Some(path) = &spec.stl {
        let Some(dir) = &scene.base_dir else {
            return Err(bad("stl", path.clone(), "an STL file next to a scene file".into()));
        };
        let full = dir.join(path);
        let mesh = std::fs::File::open(&full)
            .and_then(|mut f| stl_io::read_stl(&mut f))
            .map_err(|e| bad("stl", path.clone(), format!("a readable STL file ({}: {e})", full.display())))?;
        let vertices = mesh.vertices.iter().map(|v| v.0.map(stl_coordinate)).collect();
        let triangles = mesh.faces.iter().map(|t| t.vertices.map(|k| k as u32)).collect();
        return Surface::new(vertices, triangles)
            .map(Shape::Surface)
            .map_err(|e| bad("stl", path.clone(), format!("a closed, consistently oriented surface ({e})")));
    }
    let vertices: Vec<[f64; 2]> = spec.polygon.iter().map(|v| [v[0], v[1]]).collect();
    let poly = Polygon::new(&vertices)
        .map_err(|e| bad("polygon", format!("{:?}", spec.polygon), format!("a simple polygon ({e})")))?;
    match (&spec.extrude, D) {
        (Some(e), 3) => Surface::prism(&poly, e.axis.index(), e.from, e.to)
            .map(Shape::Surface)
            .map_err(|err| bad("extrude", format!("{e:?}"), format!("a prism that can be built ({err})"))),
        _ => Ok(Shape::Polygon(poly)),
    }
}

/// An STL file's coordinate (single precision, by the format) as the
/// decimal it was written from: the shortest decimal that reads back as the
/// same `f32`, so 0.08 is 0.08 and not 0.0799999982. A surface meant to lie
/// on a grid line then does, and the nodes on it are on it: widened by
/// `as f64`, a box pier's faces stood 1.8e-9 m inside its grid lines, its
/// edge nodes were not taken for corners, and still water around it ran at
/// 0.12 m/s (docs/VALIDATION.md, "STL solids at rest"). It moves a
/// coordinate by at most half a unit in the last place of the `f32`.
pub fn stl_coordinate(c: f32) -> f64 {
    c.to_string().parse().unwrap_or(c as f64)
}

/// The domain boxes and openings of the scene in run coordinates, without
/// its solids.
pub fn geometry_input<const D: usize>(scene: &Scene) -> GeometryInput<D> {
    let t = scene.thickness();
    let boxes = scene
        .mesh
        .boxes
        .iter()
        .map(|b| {
            let (lo, hi) = to_box::<D>(&b.min, &b.max, t);
            DomainBox { lo, hi, stated_axes: b.min.len() }
        })
        .collect();
    let opening = |face, min: &[f64], max: &[f64]| {
        let (lo, hi) = to_box::<D>(min, max, t);
        Opening { face, lo, hi }
    };
    GeometryInput {
        cell: scene.mesh.cell,
        boxes,
        inflows: scene.inflow.iter().map(|o| opening(o.face, &o.min, &o.max)).collect(),
        outflows: scene.outflow.iter().map(|o| opening(o.face, &o.min, &o.max)).collect(),
        solids: Vec::new(),
        solid_method: scene.boundary.solid_method,
    }
}

/// The scene's geometry with its solids, with the field at fault named on error.
pub fn geometry<const D: usize>(scene: &Scene) -> Result<Geometry<D>, SceneError> {
    let mut input = geometry_input::<D>(scene);
    for (i, s) in scene.solids.iter().enumerate() {
        input.solids.push(solid_shape::<D>(scene, i, s)?);
    }
    // A solid whose bounds miss the domain's is outside it.
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for b in &input.boxes {
        for d in 0..D {
            lo[d] = lo[d].min(b.lo[d]);
            hi[d] = hi[d].max(b.hi[d]);
        }
    }
    for (i, shape) in input.solids.iter().enumerate() {
        let (slo, shi) = shape.bounds();
        if (0..D).any(|d| slo[d] >= hi[d] || shi[d] <= lo[d]) {
            let k = if scene.solids[i].stl.is_some() { "stl" } else { "polygon" };
            return Err(SceneError::Invalid {
                field: format!("solids[{i}].{k}"),
                value: format!("a shape within {slo:?}..{shi:?}"),
                allowed: "a solid that overlaps the domain".into(),
            });
        }
    }
    let geo = Geometry::build(&input).map_err(geometry_error)?;
    Ok(geo)
}

/// A core geometry error as the scene field it is about.
fn geometry_error(e: GeometryError) -> SceneError {
    let opening = |kind: OpeningKind, index: usize| match kind {
        OpeningKind::Inflow => format!("inflow[{index}].min"),
        OpeningKind::Outflow => format!("outflow[{index}].min"),
    };
    match e {
        GeometryError::ThinBox { index, axis, value, cell } => SceneError::Invalid {
            field: format!("mesh.boxes[{index}].max[{axis}]"),
            value: value.to_string(),
            allowed: format!("at least one cell ({cell} m) above min[{axis}] after snapping to the grid"),
        },
        GeometryError::Overlap { kind, index, lo } => SceneError::Invalid {
            field: opening(kind, index),
            value: format!("{lo:?}"),
            allowed: "an opening that does not overlap another inflow or outflow".into(),
        },
        GeometryError::OffBoundary { kind, index, lo, face, snapped } => SceneError::Invalid {
            field: opening(kind, index),
            value: format!("{lo:?}"),
            allowed: format!(
                "an opening on a {} boundary face of the domain (the face coordinate snaps to {snapped} m)",
                crate::wire::name(&face)
            ),
        },
    }
}

/// The snapped box bounds as the report lists them: field, given, used.
pub fn snapped_fields(snaps: &[Snap]) -> Vec<Moved> {
    snaps
        .iter()
        .map(|s| {
            let bound = if s.upper { "max" } else { "min" };
            (format!("mesh.boxes[{}].{bound}[{}]", s.index, s.axis), s.given, s.used)
        })
        .collect()
}

/// A water body in run coordinates: its lower and upper corners.
pub type WaterBox<const D: usize> = (Vector<D>, Vector<D>);

/// A bound the set-up moved: the field, the value given, the value used.
pub type Moved = (String, f64, f64);

/// How close to a grid line, in cells, a bound of a water body is moved onto
/// it. A body whose edge falls just past a grid line (1e-9 m off, from a
/// cell computed as L/60) would otherwise seed a sliver of points holding a
/// vanishing share of an element's volume; farther from a line the partly
/// covered cells are seeded over the covered part, so the volume is exact.
pub const WATER_SNAP: f64 = 0.05;

/// The scene's water bodies in run coordinates, with every bound within
/// [`WATER_SNAP`] cells of a grid line moved onto it, and the bounds moved
/// as the report lists them: field, given, used.
pub fn water_boxes<const D: usize>(scene: &Scene) -> (Vec<WaterBox<D>>, Vec<Moved>) {
    let h = scene.mesh.cell;
    let mut moved = Vec::new();
    let boxes = scene
        .water
        .iter()
        .enumerate()
        .map(|(i, w)| {
            let (mut lo, mut hi) = to_box::<D>(&w.min, &w.max, scene.thickness());
            for d in 0..w.min.len().min(D) {
                for (name, x) in [("min", &mut lo[d]), ("max", &mut hi[d])] {
                    let line = (*x / h).round() * h;
                    if *x != line && (*x - line).abs() <= WATER_SNAP * h {
                        moved.push((format!("water[{i}].{name}[{d}]"), *x, line));
                        *x = line;
                    }
                }
            }
            (lo, hi)
        })
        .collect();
    (boxes, moved)
}

/// The velocity history of an inflow: its table if given, else its velocity.
fn hydrograph(spec: &InflowSpec) -> Hydrograph {
    if spec.hydrograph.is_empty() {
        Hydrograph::constant(spec.velocity)
    } else {
        Hydrograph::new(spec.hydrograph.iter().map(|r| (r[0], r[1])).collect())
    }
}

/// Per cut element, the factor on the volume (and mass) of the points seeded
/// in it, so that a full seeding of its open part holds its open volume
/// `φ V_e` exactly: `φ · PPE / n` with `n` the points of the element's
/// pattern that fall outside the solids. A cut element none of whose
/// pattern points is open has no factor: it is given one point of its own
/// ([`open_centroids`]).
fn cut_scales<const D: usize>(geo: &Geometry<D>, ppe: usize) -> std::collections::HashMap<usize, f64> {
    let mesh = &geo.mesh;
    let ns = simplices_per_cell(D);
    let mut outside: std::collections::HashMap<usize, usize> = Default::default();
    let mut cells: Vec<usize> = geo.carving.fractions.iter().map(|&(e, _)| e as usize / ns).collect();
    cells.dedup();
    for c in cells {
        let lo = mesh.cell_min(c);
        seed_cell(mesh, &lo, &lo.add_scalar(mesh.h), ppe, |x, _| {
            if let Some(l) = mesh.locate(&x) {
                if !geo.solids.iter().any(|s| s.contains(&x)) {
                    *outside.entry(l.elem).or_default() += 1;
                }
            }
        });
    }
    geo.carving
        .fractions
        .iter()
        .filter_map(|&(e, phi)| {
            let n = *outside.get(&(e as usize))?;
            Some((e as usize, phi * ppe as f64 / n as f64))
        })
        .collect()
}

/// Per cut element with an open share, the centroid of its open part (from
/// the weights the carving measured, [`crate::core::geometry::Carving::open_weights`])
/// and the share φ.
fn open_parts<const D: usize>(geo: &Geometry<D>) -> std::collections::BTreeMap<usize, (Vector<D>, f64)> {
    let (mesh, carving) = (&geo.mesh, &geo.carving);
    let parts = carving.fractions.iter().zip(&carving.open_weights).filter(|(f, _)| f.1 > 0.0);
    parts
        .map(|(&(e, phi), w)| {
            let nodes = mesh.element_nodes(e as usize);
            let c = (0..=D).fold(Vector::<D>::zeros(), |c, j| c + mesh.node_position(nodes[j]) * w[j]);
            (e as usize, (c, phi))
        })
        .collect()
}

/// The cut elements with an open share but no open point of the seeding
/// pattern (`scales` has no factor for them), each with the centroid of its
/// open part and its open share φ. Without a point such an element carries
/// no pressure while its open volume counts in its nodes' support, and the
/// nodes on a slope lose the push of the water there: at rest on a 1:1.5
/// slope at PPE 4, a tenth of an element every other cell, which left a
/// tangential force of 0.8 N/m (30 m/s²) on the solid nodes next to it.
fn open_centroids<const D: usize>(
    parts: &std::collections::BTreeMap<usize, (Vector<D>, f64)>,
    scales: &std::collections::HashMap<usize, f64>,
) -> Vec<(Vector<D>, f64)> {
    parts.iter().filter(|(e, _)| !scales.contains_key(e)).map(|(_, &p)| p).collect()
}

/// Moves the points `(position, volume)` seeded in each cut element that
/// the water box `[lo, hi]` covers so that their centroid is the centroid
/// of the element's open part (`parts`, [`open_parts`]): the pattern is
/// translated, and shrunk towards that centroid (by 3/4, 1/2, 1/4) where
/// the translated points would enter a solid or leave the element; an
/// element where none of these fits keeps its points.
///
/// Why: a point carries its weight to the nodes as `m_p N_j(x_p)` and its
/// element's pressure is the hydrostatic one at the points' mean height.
/// Water at rest over the open part balances at the nodes when these equal
/// the open part's own integrals, `ρ g ∫ N_j` and the pressure at its
/// centroid; both are linear in the position, so they do exactly when the
/// points' centroid is the open part's. The pattern points that happen to
/// fall outside a solid have some other centroid, and the nodes of the cut
/// elements, light and deep in the solid, started out of balance: at rest on
/// the shipped 1:1.5 banks the pressure then missed by 3.8 % after 1 s, and
/// by 100 % with the banks moved by 3.7 mm, where a one-point sliver was
/// pulled apart to the no-tension clamp (docs/VALIDATION.md, "Trapezoid at
/// rest, seventh round").
fn centre_on_open_parts<const D: usize>(
    geo: &Geometry<D>,
    parts: &std::collections::BTreeMap<usize, (Vector<D>, f64)>,
    lo: &Vector<D>,
    hi: &Vector<D>,
    points: &mut [(Vector<D>, f64)],
) {
    if parts.is_empty() {
        return;
    }
    let mesh = &geo.mesh;
    let ns = simplices_per_cell(D);
    let covered = |e: usize| {
        let c = mesh.cell_min(e / ns);
        let tol = 1e-9 * mesh.h;
        (0..D).all(|d| c[d] >= lo[d] - tol && c[d] + mesh.h <= hi[d] + tol)
    };
    let mut groups: std::collections::BTreeMap<usize, Vec<usize>> = Default::default();
    for (k, (x, _)) in points.iter().enumerate() {
        if let Some(l) = mesh.locate(x).filter(|l| parts.contains_key(&l.elem) && covered(l.elem)) {
            groups.entry(l.elem).or_default().push(k);
        }
    }
    let open = |x: &Vector<D>, e: usize| {
        mesh.locate(x).is_some_and(|l| l.elem == e) && !geo.solids.iter().any(|s| s.contains(x))
    };
    for (e, members) in groups {
        let centre = parts[&e].0;
        let mean = members.iter().fold(Vector::<D>::zeros(), |m, &k| m + points[k].0) / members.len() as f64;
        let place = |k: usize, shrink: f64| centre + (points[k].0 - mean) * shrink;
        let Some(shrink) = [1.0, 0.75, 0.5, 0.25].into_iter().find(|&f| members.iter().all(|&k| open(&place(k, f), e)))
        else {
            continue;
        };
        let placed: Vec<_> = members.iter().map(|&k| place(k, shrink)).collect();
        for (&k, x) in members.iter().zip(placed) {
            points[k].0 = x;
        }
    }
}

/// Time constant of the depth filter of a discharge inflow (s).
pub const DISCHARGE_FOLLOW_TIME: f64 = 0.05;

/// Everything the core needs to run `scene` in `D` dimensions.
pub fn setup<const D: usize>(scene: &Scene) -> Result<Setup<D>, SolverError> {
    scene.validate()?;
    if scene.dimension != D {
        return Err(SceneError::Invalid {
            field: "dimension".into(),
            value: scene.dimension.to_string(),
            allowed: format!("{D} for this simulation type"),
        }
        .into());
    }
    let geometry = geometry::<D>(scene)?;
    let water = water(&scene.material);
    let gravity = to_vector::<D>(&scene.gravity, 0.0);
    let g = scene.g();
    let mesh = &geometry.mesh;
    let stepper = TimeStepper::new(&water, D, mesh.min_edge(), scene.time.courant, scene.time.max_dt);
    let ppe = scene.particles.per_element;
    let mut inflows: Vec<Inflow<D>> = scene
        .inflow
        .iter()
        .zip(&geometry.inflows)
        .map(|(s, layer)| match s.discharge_in(D, scene.thickness()) {
            Some(q) => {
                let width = if D == 3 { layer.hi[2] - layer.lo[2] } else { 1.0 };
                let critical = ((q / width).powi(2) / g).cbrt();
                let least = s.min_depth.unwrap_or(critical).min(layer.hi[1] - layer.lo[1]);
                Inflow::with_discharge(layer, q, least, DISCHARGE_FOLLOW_TIME, s.stress, mesh, &water, g, ppe)
            }
            None => Inflow::new(layer, hydrograph(s), s.stress, mesh, &water, g, ppe),
        })
        .collect();
    let outflows = scene
        .outflow
        .iter()
        .zip(&geometry.outflows)
        .map(|(s, layer)| {
            let (pressure, level) = (s.pressure, s.level);
            let (follow_time, absorb_time, mean_velocity) = (s.follow_time, s.absorb_time, s.mean_velocity);
            let input = OutflowInput { pressure, level, follow_time, absorb_time, mean_velocity };
            Outflow::new(&input, layer, mesh)
        })
        .collect();
    let b = &scene.boundary;
    let mut nodes = NodeConditions::with_carving(mesh, &geometry.carving, b.walls, b.contact);
    for (i, inflow) in inflows.iter_mut().enumerate() {
        inflow.attach(i as u16, mesh, &nodes);
        inflow.open(&mut nodes);
    }
    let walls: Vec<_> = scene.solids.iter().map(|s| s.wall.unwrap_or(b.walls)).collect();
    let solids = SolidWalls::new(&geometry, &walls, b.contact, b.solid_reach);
    let box_friction = b.friction.as_ref().and_then(friction).filter(|_| b.walls == crate::spec::WallKind::Slip);
    let solid_friction: Vec<Option<Friction>> = scene
        .solids
        .iter()
        .zip(&walls)
        .map(|(s, w)| {
            let law = s.friction.as_ref().or(b.friction.as_ref()).and_then(friction);
            law.filter(|_| *w == crate::spec::WallKind::Slip)
        })
        .collect();
    // The z walls of a 2D scene run in 3D stay frictionless.
    let axes = scene.mesh.boxes[0].min.len();
    let friction = if box_friction.is_some() || solid_friction.iter().any(Option::is_some) {
        WallFriction::new(mesh, &nodes, box_friction, axes, &solids, &solid_friction, water.rho0, g)
    } else {
        WallFriction::none()
    };
    let boundaries = Boundaries { nodes, inflows, outflows, solids, friction };

    // Capacity: a full domain plus the layers, so inflow never reallocates.
    let present = (0..mesh.cell_count()).filter(|&c| mesh.kind(c).present()).count();
    let mut particles = Particles::with_capacity(present * simplices_per_cell(D) * ppe + 16);
    let scales = cut_scales(&geometry, ppe);
    let parts = open_parts(&geometry);
    let lonely = open_centroids(&parts, &scales);
    let (water_boxes, _) = water_boxes::<D>(scene);
    for (i, (w, (lo, hi))) in scene.water.iter().zip(&water_boxes).enumerate() {
        let surface = w.surface.unwrap_or(hi[1]);
        let v = w.velocity.as_ref().map_or(Vector::<D>::zeros(), |v| to_vector::<D>(v, 0.0));
        // A staircase keeps whole cells: only cut cells lose their solid part.
        let shapes: &[_] = if geometry.carving.fractions.is_empty() { &[] } else { &geometry.solids };
        let mut points = Vec::new();
        let seeded = seed_box(mesh, lo, hi, ppe, |x, vol| {
            if shapes.iter().any(|s| s.contains(&x)) {
                return;
            }
            let scale = if scales.is_empty() {
                1.0
            } else {
                mesh.locate(&x).and_then(|l| scales.get(&l.elem).copied()).unwrap_or(1.0)
            };
            // A closed element (open share 0) holds no water, even where a
            // pattern point of it falls outside the solids.
            if scale > 0.0 {
                points.push((x, vol * scale));
            }
        });
        centre_on_open_parts(&geometry, &parts, lo, hi, &mut points);
        for &(x, vol) in &points {
            let rho = w.stress.density(&water, g, surface, x[1]);
            particles.push(x, v, rho * vol, rho);
        }
        // Cut elements whose open part no pattern point reached: one point
        // at its centroid holding its open volume, if the body covers it.
        let mut seeded = seeded;
        let ve = mesh.element_volume();
        for &(x, phi) in &lonely {
            if (0..D).all(|d| x[d] >= lo[d] && x[d] < hi[d]) {
                let rho = w.stress.density(&water, g, surface, x[1]);
                particles.push(x, v, rho * phi * ve, rho);
                seeded += 1;
            }
        }
        if seeded == 0 {
            return Err(SceneError::Invalid {
                field: format!("water[{i}].min"),
                value: format!("{:?}", w.min),
                allowed: "a box that overlaps the domain".into(),
            }
            .into());
        }
    }
    let i = &scene.integration;
    let options = Options {
        mixed: i.mixed,
        fill_threshold: i.fill_threshold,
        strain_smoothing: i.strain_smoothing.then_some(i.smoothing_weight),
        pressure_smoothing: i.pressure_smoothing,
        free_surface_fill: scene.material.free_surface_fill,
        detached_fill: scene.material.detached_fill,
        sort_interval: i.sort_interval,
        shifting: scene.shifting(),
        force_smoothing: (i.force_smoothing > 0.0).then_some(i.force_smoothing),
    };
    let band = &scene.stability.density_band;
    let limits = Limits { max_mach: scene.stability.max_mach, density_band: [band[0], band[1]] };
    Ok(Setup { geometry, water, gravity, g, options, stepper, boundaries, particles, limits })
}

impl<const D: usize> Simulation<D> {
    /// Builds the simulation of a scene, which must ask for this dimension;
    /// the scene is validated again here.
    pub fn from_scene(scene: &Scene) -> Result<Self, SolverError> {
        Ok(Simulation::new(setup::<D>(scene)?))
    }
}

#[cfg(test)]
mod tests {
    use super::stl_coordinate;

    /// An STL coordinate reads as the decimal it was written from, and
    /// never leaves its `f32`.
    #[test]
    fn stl_coordinates_read_as_their_decimals() {
        assert_eq!(stl_coordinate(0.08), 0.08);
        assert_eq!(stl_coordinate(-0.1), -0.1);
        assert_ne!(0.08f32 as f64, 0.08, "the widened f32 is off the decimal");
        for c in [0.08f32, 1.0 / 3.0, 123.456, -7.25e-4, 3.0e7, f32::MIN_POSITIVE] {
            let d = stl_coordinate(c);
            assert_eq!(d as f32, c, "{c}: {d} leaves the f32");
            assert!((d - c as f64).abs() <= 0.5 * (c.abs() * f32::EPSILON) as f64, "{c}: moved to {d}");
        }
    }
}
