//! From a valid scene to the core's input: coordinates in the run's
//! dimension, the geometry, the water, the boundaries, the seeded points.
//!
//! This is the one place where scene fields meet core types; errors from the
//! core are given back the names of the scene fields they are about.

use crate::core::boundary::{Boundaries, Hydrograph, Inflow, NodeConditions, Outflow, OutflowInput};
use crate::core::geometry::{DomainBox, Geometry, GeometryError, GeometryInput, Opening, OpeningKind, Snap};
use crate::core::mesh::{simplices_per_cell, Vector};
use crate::core::monitor::Limits;
use crate::core::particles::Particles;
use crate::core::seeding::seed_box;
use crate::core::timestep::TimeStepper;
use crate::core::water::Water;
use crate::core::{Options, Setup, Simulation};
use crate::error::{SceneError, SolverError};
use crate::spec::{InflowSpec, MaterialSpec, Scene};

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

/// The domain boxes and openings of the scene in run coordinates.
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
    }
}

/// The scene's geometry, with the field at fault named on error.
pub fn geometry<const D: usize>(scene: &Scene) -> Result<Geometry<D>, SceneError> {
    Geometry::build(&geometry_input::<D>(scene)).map_err(geometry_error)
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
    let inflows = scene
        .inflow
        .iter()
        .zip(&geometry.inflows)
        .map(|(s, layer)| Inflow::new(layer, hydrograph(s), s.stress, mesh, &water, g, ppe))
        .collect();
    let outflows = scene
        .outflow
        .iter()
        .zip(&geometry.outflows)
        .map(|(s, layer)| {
            let input = OutflowInput { pressure: s.pressure, level: s.level, follow_time: s.follow_time };
            Outflow::new(&input, layer, mesh)
        })
        .collect();
    let nodes = NodeConditions::new(mesh, scene.boundary.walls, scene.boundary.contact);
    let boundaries = Boundaries { nodes, inflows, outflows };

    // Capacity: a full domain plus the layers, so inflow never reallocates.
    let present = (0..mesh.cell_count()).filter(|&c| mesh.kind(c).present()).count();
    let mut particles = Particles::with_capacity(present * simplices_per_cell(D) * ppe + 16);
    let (water_boxes, _) = water_boxes::<D>(scene);
    for (i, (w, (lo, hi))) in scene.water.iter().zip(&water_boxes).enumerate() {
        let surface = w.surface.unwrap_or(hi[1]);
        let v = w.velocity.as_ref().map_or(Vector::<D>::zeros(), |v| to_vector::<D>(v, 0.0));
        let seeded = seed_box(mesh, lo, hi, ppe, |x, vol| {
            let rho = w.stress.density(&water, g, surface, x[1]);
            particles.push(x, v, rho * vol, rho);
        });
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
