//! The scene: everything a user states about a case, as read from TOML.
//!
//! A scene is plain data with defaults for everything but the geometry. It is
//! checked once by [`Scene::validate`], which names the offending field and the
//! allowed range, so that nothing later in the solver has to guess. Overrides
//! (`--set KEY=VALUE`) address any field by its dotted path, see
//! [`Scene::set`].
//!
//! Coordinates are written in the scene's own dimension. A two-dimensional
//! scene (vectors of length 2) may be run in 3D: its boxes are extruded over
//! `mesh.thickness` (one cell by default) with frictionless front and back
//! walls, which is the paper's quasi-2D set-up.

use serde::{Deserialize, Serialize};

use crate::error::SceneError;

/// A complete case description: geometry, material, boundaries, time and outputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    /// Case name, copied into the report.
    #[serde(default = "default_name")]
    pub name: String,
    /// Number of space dimensions the run uses: 2 (triangles) or 3 (tetrahedra).
    #[serde(default = "default_dimension")]
    pub dimension: usize,
    /// Gravity vector in m/s² (y is up). A 2-vector is padded with z = 0 in 3D.
    #[serde(default = "default_gravity")]
    pub gravity: Vec<f64>,
    /// Background mesh and the domain it covers.
    pub mesh: MeshSpec,
    /// Fluid properties.
    #[serde(default)]
    pub material: MaterialSpec,
    /// Material point seeding.
    #[serde(default)]
    pub particles: ParticleSpec,
    /// Integration and smoothing switches.
    #[serde(default)]
    pub integration: IntegrationSpec,
    /// Wall conditions on the parts of the boundary that are not inflow or outflow.
    #[serde(default)]
    pub boundary: BoundarySpec,
    /// Run length and time step control.
    pub time: TimeSpec,
    /// Bounds beyond which a run is declared unstable.
    #[serde(default)]
    pub stability: StabilitySpec,
    /// Bodies of water present at t = 0.
    #[serde(default)]
    pub water: Vec<WaterSpec>,
    /// Velocity-controlled openings where points are created.
    #[serde(default)]
    pub inflow: Vec<InflowSpec>,
    /// Pressure-controlled openings where points are removed.
    #[serde(default)]
    pub outflow: Vec<OutflowSpec>,
    /// Vertical sections where depth and profiles are sampled.
    #[serde(default)]
    pub sections: Vec<SectionSpec>,
    /// Snapshots and time series.
    #[serde(default)]
    pub output: OutputSpec,
    /// Scalar results compared against references at the end of the run.
    #[serde(default)]
    pub metrics: Vec<MetricSpec>,
}

/// An axis-aligned box given by two corners.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoxSpec {
    /// Lower corner (m).
    pub min: Vec<f64>,
    /// Upper corner (m).
    pub max: Vec<f64>,
}

/// The structured simplex mesh and the domain it covers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeshSpec {
    /// Edge of a grid cell (m); each cell is split into 2 triangles or 6 tetrahedra.
    pub cell: f64,
    /// The domain as a union of boxes; bounds are snapped to the grid `k * cell`.
    pub boxes: Vec<BoxSpec>,
    /// z extent when a 2D scene is run in 3D (m); defaults to one cell.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub thickness: Option<f64>,
}

/// Weakly compressible Newtonian fluid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MaterialSpec {
    /// Reference density ρ0 (kg/m³).
    #[serde(default = "default_density")]
    pub density: f64,
    /// Dynamic viscosity μ (Pa·s); stress is σ = −p I + 2 μ dev(ε̇).
    #[serde(default = "default_viscosity")]
    pub viscosity: f64,
    /// Bulk modulus K (Pa); p = K (ρ/ρ0 − 1).
    #[serde(default = "default_bulk_modulus")]
    pub bulk_modulus: f64,
    /// Lowest pressure water can carry (Pa, ≤ 0); 0 means no tension.
    #[serde(default)]
    pub cavitation_pressure: f64,
    /// Nodal fill ratio below which a point of a partly filled element is on the
    /// free surface and gets zero pressure.
    #[serde(default = "default_free_surface_fill")]
    pub free_surface_fill: f64,
}

/// How many material points each element starts with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParticleSpec {
    /// Points per element (PPE); see [`crate::seeding`] for the supported counts.
    #[serde(default = "default_ppe")]
    pub per_element: usize,
}

/// Mixed integration and smoothing switches.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IntegrationSpec {
    /// Integrate filled elements at their Gauss point, partly filled ones at the points.
    #[serde(default = "yes")]
    pub mixed: bool,
    /// An element is filled when its points' volume is at least this share of its own.
    #[serde(default = "default_fill_threshold")]
    pub fill_threshold: f64,
    /// Volume-average the volumetric strain increment over filled elements via the nodes.
    #[serde(default = "yes")]
    pub strain_smoothing: bool,
    /// Weight β of the smoothed value: Δε = β Δε_smoothed + (1 − β) Δε_own.
    /// Below 1 the element's own strain resists the checkerboard modes that
    /// node averaging cannot see.
    #[serde(default = "default_smoothing_weight")]
    pub smoothing_weight: f64,
    /// Give each point of a filled element the element's mean pressure.
    #[serde(default = "yes")]
    pub pressure_smoothing: bool,
    /// Reorder points by cell every this many steps (0 = never); memory locality only.
    #[serde(default = "default_sort_interval")]
    pub sort_interval: usize,
}

/// Wall behaviour.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WallKind {
    /// Frictionless: the normal velocity is zero, the tangential one free.
    Slip,
    /// Both components zero.
    NoSlip,
}

/// Conditions on walls.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoundarySpec {
    /// Condition on every wall (boundary faces without inflow or outflow).
    #[serde(default = "default_walls")]
    pub walls: WallKind,
}

/// Run length and time step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimeSpec {
    /// Simulated time at which the run ends (s).
    pub end: f64,
    /// Courant factor α in Δt = α l_e / (c + |v|max); the paper uses 0.98.
    #[serde(default = "default_courant")]
    pub courant: f64,
    /// Optional cap on the time step (s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_dt: Option<f64>,
    /// Optional cap on the number of steps (a run that hits it ends early).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_steps: Option<u64>,
}

/// Limits of a physically sane state; leaving them stops the run with an error.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StabilitySpec {
    /// Largest allowed point speed as a multiple of the wave speed c = √(K/ρ0).
    #[serde(default = "default_max_mach")]
    pub max_mach: f64,
    /// Allowed density range as multiples of ρ0: [low, high].
    #[serde(default = "default_density_band")]
    pub density_band: Vec<f64>,
}

/// Initial stress of created water.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InitialStress {
    /// p = ρ0 |g| (surface − y) below the stated surface.
    Hydrostatic,
    /// p = 0: the water is released and must find its equilibrium.
    Zero,
}

/// A body of water at t = 0.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WaterSpec {
    /// Lower corner (m).
    pub min: Vec<f64>,
    /// Upper corner (m).
    pub max: Vec<f64>,
    /// Initial stress state; hydrostatic by default.
    #[serde(default = "default_stress")]
    pub stress: InitialStress,
    /// Free-surface level for the hydrostatic state (m); the box top by default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub surface: Option<f64>,
    /// Initial velocity (m/s); zero by default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity: Option<Vec<f64>>,
}

/// A face of the domain's bounding directions: x−, x+, y−, y+, z−, z+.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Face {
    /// x− face.
    Left,
    /// x+ face.
    Right,
    /// y− face.
    Bottom,
    /// y+ face.
    Top,
    /// z− face (3D only).
    Back,
    /// z+ face (3D only).
    Front,
}

impl Face {
    /// Axis normal to the face.
    pub fn axis(self) -> usize {
        match self {
            Face::Left | Face::Right => 0,
            Face::Bottom | Face::Top => 1,
            Face::Back | Face::Front => 2,
        }
    }
    /// +1 if the outward normal points along +axis, −1 otherwise.
    pub fn sign(self) -> f64 {
        match self {
            Face::Right | Face::Top | Face::Front => 1.0,
            _ => -1.0,
        }
    }
}

/// A velocity-controlled inflow opening.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InflowSpec {
    /// Boundary face the opening lies on (the layer is attached outside it).
    pub face: Face,
    /// Lower corner of the opening (m); its normal component locates the face.
    pub min: Vec<f64>,
    /// Upper corner of the opening (m).
    pub max: Vec<f64>,
    /// Inflow speed normal to the face, into the domain (m/s).
    #[serde(default)]
    pub velocity: f64,
    /// Optional piecewise-linear table of [t, velocity]; overrides `velocity`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub hydrograph: Vec<Vec<f64>>,
    /// Stress of created points; hydrostatic below the opening's top by default,
    /// so the entering stream already carries its weight and sends no pressure
    /// wave into the domain.
    #[serde(default = "default_stress")]
    pub stress: InitialStress,
}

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

/// A pressure-controlled outflow opening.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutflowSpec {
    /// Boundary face the opening lies on.
    pub face: Face,
    /// Lower corner of the opening (m).
    pub min: Vec<f64>,
    /// Upper corner of the opening (m).
    pub max: Vec<f64>,
    /// Prescribed pressure.
    #[serde(default = "default_outflow_pressure")]
    pub pressure: OutflowPressure,
    /// Water level for `hydrostatic` (m), and the cap for `hydrostatic_following`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub level: Option<f64>,
    /// Time constant of the level filter of `hydrostatic_following` (s).
    #[serde(default = "default_follow_time")]
    pub follow_time: f64,
}

/// A vertical section x = const where depth and profiles are sampled.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SectionSpec {
    /// Label, e.g. "A-A".
    pub name: String,
    /// Section position (m).
    pub x: f64,
    /// Bed level under the section (m); the domain's lowest y at x by default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bed: Option<f64>,
    /// Half-width of the slab of points taken as the section (m); cell/10 by default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub half_width: Option<f64>,
    /// Simulated times at which to sample (s).
    #[serde(default)]
    pub times: Vec<f64>,
    /// Number of height bins for the averaged profile.
    #[serde(default = "default_bins")]
    pub bins: usize,
}

/// Snapshots and series.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputSpec {
    /// Times of particle snapshots (written only when the run has an output folder).
    #[serde(default)]
    pub snapshot_times: Vec<f64>,
    /// Names of time series to record (see [`crate::outputs::SeriesKind`]).
    #[serde(default)]
    pub series: Vec<String>,
    /// Sampling interval of the series (s); 0 samples every step.
    #[serde(default)]
    pub series_interval: f64,
    /// Record the free-surface profile along x at the end of the run.
    #[serde(default)]
    pub surface_profile: bool,
    /// Characteristic depth y_c for non-dimensional profiles (m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub critical_depth: Option<f64>,
}

/// A scalar result with an optional reference value.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MetricSpec {
    /// Which quantity (see [`crate::outputs::MetricKind`]).
    pub name: String,
    /// Reference value; each metric has a default where one is defined.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference: Option<f64>,
    /// Start of the x range the metric averages over (m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub from: Option<f64>,
    /// End of the x range (m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub to: Option<f64>,
    /// Section name the metric reads, where it reads one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub section: Option<String>,
    /// Averaging window at the end of the run for rate metrics (s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub window: Option<f64>,
}

fn default_name() -> String {
    "unnamed".into()
}
fn default_dimension() -> usize {
    2
}
fn default_gravity() -> Vec<f64> {
    vec![0.0, -9.81]
}
fn default_density() -> f64 {
    1000.0
}
fn default_viscosity() -> f64 {
    1.0e-3
}
fn default_bulk_modulus() -> f64 {
    2.0e7
}
fn default_free_surface_fill() -> f64 {
    0.75
}
fn default_ppe() -> usize {
    4
}
fn yes() -> bool {
    true
}
fn default_fill_threshold() -> f64 {
    0.9
}
fn default_smoothing_weight() -> f64 {
    0.9
}
fn default_sort_interval() -> usize {
    25
}
fn default_walls() -> WallKind {
    WallKind::Slip
}
fn default_courant() -> f64 {
    0.98
}
fn default_max_mach() -> f64 {
    1.0
}
fn default_density_band() -> Vec<f64> {
    vec![0.8, 1.2]
}
fn default_stress() -> InitialStress {
    InitialStress::Hydrostatic
}
fn default_outflow_pressure() -> OutflowPressure {
    OutflowPressure::Zero
}
fn default_follow_time() -> f64 {
    0.02
}
fn default_bins() -> usize {
    10
}

impl Default for MaterialSpec {
    fn default() -> Self {
        MaterialSpec {
            density: default_density(),
            viscosity: default_viscosity(),
            bulk_modulus: default_bulk_modulus(),
            cavitation_pressure: 0.0,
            free_surface_fill: default_free_surface_fill(),
        }
    }
}
impl Default for ParticleSpec {
    fn default() -> Self {
        ParticleSpec { per_element: default_ppe() }
    }
}
impl Default for IntegrationSpec {
    fn default() -> Self {
        IntegrationSpec {
            mixed: true,
            fill_threshold: default_fill_threshold(),
            strain_smoothing: true,
            smoothing_weight: default_smoothing_weight(),
            pressure_smoothing: true,
            sort_interval: default_sort_interval(),
        }
    }
}
impl Default for BoundarySpec {
    fn default() -> Self {
        BoundarySpec { walls: default_walls() }
    }
}
impl Default for StabilitySpec {
    fn default() -> Self {
        StabilitySpec { max_mach: default_max_mach(), density_band: default_density_band() }
    }
}

/// Largest number of grid cells a scene may ask for (keeps a typo from eating the machine).
pub const MAX_CELLS: usize = 4_000_000;
/// Largest number of material points a filled domain may hold.
pub const MAX_POINTS: usize = 50_000_000;

impl Scene {
    /// Parses a scene from TOML text and validates it.
    pub fn from_toml_str(text: &str) -> Result<Scene, SceneError> {
        let scene: Scene = toml::from_str(text).map_err(|e| SceneError::Parse(e.to_string()))?;
        scene.validate()?;
        Ok(scene)
    }

    /// Applies overrides of the form `dotted.path=value` and re-validates.
    ///
    /// The value is read as a TOML literal (`0.01`, `true`, `[1, 2]`, `"left"`);
    /// anything that is not one is taken as a bare string. Array elements are
    /// addressed by index (`inflow.0.velocity=2.0`). An unknown key is an error
    /// naming the key.
    pub fn with_overrides<S: AsRef<str>>(&self, overrides: &[S]) -> Result<Scene, SceneError> {
        let mut value = toml::Value::try_from(self).map_err(|e| SceneError::Parse(e.to_string()))?;
        for item in overrides {
            let item = item.as_ref();
            let (key, raw) = item
                .split_once('=')
                .ok_or_else(|| SceneError::Override { key: item.to_string(), reason: "expected KEY=VALUE".into() })?;
            set_path(&mut value, key.trim(), parse_literal(raw.trim()))?;
        }
        let scene: Scene = value.try_into().map_err(|e: toml::de::Error| {
            let msg = e.to_string();
            if let Some(field) = msg.split('`').nth(1).filter(|_| msg.contains("unknown field")) {
                SceneError::Override { key: field.to_string(), reason: "unknown key".into() }
            } else {
                SceneError::Parse(msg)
            }
        })?;
        scene.validate()?;
        Ok(scene)
    }

    /// Board thickness used when the scene runs in 3D (m).
    pub fn thickness(&self) -> f64 {
        self.mesh.thickness.unwrap_or(self.mesh.cell)
    }

    /// Wave speed c = √(K/ρ0) (m/s).
    pub fn wave_speed(&self) -> f64 {
        (self.material.bulk_modulus / self.material.density).sqrt()
    }

    /// Magnitude of gravity (m/s²).
    pub fn g(&self) -> f64 {
        self.gravity.iter().map(|g| g * g).sum::<f64>().sqrt()
    }

    /// Checks every field; the error names the field and the allowed range.
    pub fn validate(&self) -> Result<(), SceneError> {
        let d = self.dimension;
        if d != 2 && d != 3 {
            return Err(invalid("dimension", d, "2 or 3"));
        }
        let vec_ok = |len: usize| len == d || (d == 3 && len == 2);
        let dims_msg = if d == 3 { "3 (or 2, extruded)" } else { "2" };
        if !vec_ok(self.gravity.len()) {
            return Err(invalid("gravity", format!("{} components", self.gravity.len()), dims_msg));
        }
        for (i, g) in self.gravity.iter().enumerate() {
            finite(&format!("gravity[{i}]"), *g, f64::MIN, f64::MAX, "a finite number (m/s²), |g| ≤ 1000")?;
            if g.abs() > 1000.0 {
                return Err(invalid(&format!("gravity[{i}]"), g, "|g| ≤ 1000 m/s²"));
            }
        }
        let cell = self.mesh.cell;
        positive("mesh.cell", cell, 1e-5, 100.0, "1e-5 ≤ cell ≤ 100 (m)")?;
        if let Some(t) = self.mesh.thickness {
            positive("mesh.thickness", t, cell * 0.999, 1e4, "at least one cell (m)")?;
        }
        if self.mesh.boxes.is_empty() {
            return Err(invalid("mesh.boxes", "[]", "at least one box"));
        }
        let mut bbox_min = [f64::INFINITY; 3];
        let mut bbox_max = [f64::NEG_INFINITY; 3];
        for (i, b) in self.mesh.boxes.iter().enumerate() {
            check_box(&format!("mesh.boxes[{i}]"), &b.min, &b.max, d, cell)?;
            for k in 0..b.min.len() {
                bbox_min[k] = bbox_min[k].min(b.min[k]);
                bbox_max[k] = bbox_max[k].max(b.max[k]);
            }
        }
        let dims2 = self.mesh.boxes[0].min.len();
        if self.mesh.boxes.iter().any(|b| b.min.len() != dims2) {
            return Err(invalid("mesh.boxes", "mixed dimensions", "all boxes with the same number of components"));
        }
        let mut cells: f64 = 1.0;
        for k in 0..dims2 {
            cells *= ((bbox_max[k] - bbox_min[k]) / cell).ceil() + 2.0;
        }
        if d == 3 && dims2 == 2 {
            cells *= (self.thickness() / cell).ceil() + 2.0;
        }
        if cells > MAX_CELLS as f64 {
            return Err(invalid(
                "mesh.cell",
                cell,
                &format!("a cell giving at most {MAX_CELLS} grid cells (this gives {cells:.3e})"),
            ));
        }
        let m = &self.material;
        positive("material.density", m.density, 1e-3, 1e5, "0.001 to 100000 (kg/m³)")?;
        positive("material.bulk_modulus", m.bulk_modulus, 1.0, 1e12, "1 to 1e12 (Pa)")?;
        finite("material.viscosity", m.viscosity, 0.0, 1e6, "0 to 1e6 (Pa·s)")?;
        finite("material.cavitation_pressure", m.cavitation_pressure, -1e9, 0.0, "−1e9 to 0 (Pa)")?;
        if m.cavitation_pressure <= -m.bulk_modulus {
            return Err(invalid("material.cavitation_pressure", m.cavitation_pressure, "above −bulk_modulus"));
        }
        finite("material.free_surface_fill", m.free_surface_fill, 0.0, 1.0, "0 to 1")?;
        let ppe = self.particles.per_element;
        let supported = crate::seeding::supported_counts(d);
        if !supported.contains(&ppe) {
            return Err(invalid("particles.per_element", ppe, &format!("one of {supported:?} in {d}D")));
        }
        let mut domain_cells = 0.0;
        for b in &self.mesh.boxes {
            let mut n = 1.0;
            for k in 0..b.min.len() {
                n *= ((b.max[k] - b.min[k]) / cell).round().max(1.0);
            }
            if d == 3 && b.min.len() == 2 {
                n *= (self.thickness() / cell).round().max(1.0);
            }
            domain_cells += n;
        }
        let points = domain_cells * if d == 3 { 6.0 } else { 2.0 } * ppe as f64;
        if points > MAX_POINTS as f64 {
            return Err(invalid(
                "mesh.cell",
                cell,
                &format!(
                    "a cell and PPE giving at most {MAX_POINTS} points in a filled domain (this gives {points:.3e})"
                ),
            ));
        }
        finite("integration.fill_threshold", self.integration.fill_threshold, 0.0, 1.0, "0 to 1")?;
        finite("integration.smoothing_weight", self.integration.smoothing_weight, 0.0, 1.0, "0 to 1")?;
        let t = &self.time;
        positive("time.end", t.end, 0.0, 1e6, "0 < end ≤ 1e6 (s)")?;
        positive("time.courant", t.courant, 0.0, 10.0, "0 < courant ≤ 10 (values above ~1 are unstable)")?;
        if let Some(dt) = t.max_dt {
            positive("time.max_dt", dt, 0.0, 1e3, "0 < max_dt (s)")?;
        }
        let s = &self.stability;
        positive("stability.max_mach", s.max_mach, 0.0, 100.0, "0 < max_mach ≤ 100")?;
        if s.density_band.len() != 2 || !(s.density_band[0] < 1.0 && s.density_band[1] > 1.0) {
            return Err(invalid("stability.density_band", format!("{:?}", s.density_band), "[low < 1, high > 1]"));
        }
        for (i, w) in self.water.iter().enumerate() {
            let f = format!("water[{i}]");
            check_box(&f, &w.min, &w.max, d, 0.0)?;
            if w.min.len() != dims2 {
                return Err(invalid(&format!("{f}.min"), w.min.len(), "as many components as mesh.boxes"));
            }
            if let Some(sfc) = w.surface {
                finite(&format!("{f}.surface"), sfc, -1e6, 1e6, "a finite level (m)")?;
            }
            if let Some(v) = &w.velocity {
                if !vec_ok(v.len()) {
                    return Err(invalid(&format!("{f}.velocity"), v.len(), dims_msg));
                }
                for (k, c) in v.iter().enumerate() {
                    finite(&format!("{f}.velocity[{k}]"), *c, -1e4, 1e4, "−1e4 to 1e4 (m/s)")?;
                }
            }
        }
        for (i, inf) in self.inflow.iter().enumerate() {
            let f = format!("inflow[{i}]");
            check_face(&f, inf.face, &inf.min, &inf.max, d, dims2)?;
            finite(&format!("{f}.velocity"), inf.velocity, 0.0, 1e3, "0 to 1000 (m/s), into the domain")?;
            let mut last = f64::NEG_INFINITY;
            for (k, row) in inf.hydrograph.iter().enumerate() {
                if row.len() != 2 {
                    return Err(invalid(&format!("{f}.hydrograph[{k}]"), row.len(), "[t, velocity] pairs"));
                }
                finite(&format!("{f}.hydrograph[{k}][0]"), row[0], 0.0, 1e6, "times ≥ 0, increasing (s)")?;
                if row[0] <= last {
                    return Err(invalid(&format!("{f}.hydrograph[{k}][0]"), row[0], "times strictly increasing"));
                }
                last = row[0];
                finite(&format!("{f}.hydrograph[{k}][1]"), row[1], 0.0, 1e3, "0 to 1000 (m/s)")?;
            }
        }
        // A point's removal flag holds the outflow id in a byte (two values reserved).
        if self.outflow.len() > 250 {
            return Err(invalid("outflow", self.outflow.len(), "at most 250 outflow openings"));
        }
        for (i, out) in self.outflow.iter().enumerate() {
            let f = format!("outflow[{i}]");
            check_face(&f, out.face, &out.min, &out.max, d, dims2)?;
            match out.pressure {
                OutflowPressure::Zero => {}
                _ => {
                    let level = out.level.ok_or_else(|| {
                        invalid(&format!("{f}.level"), "missing", "a water level (m) for hydrostatic outflow")
                    })?;
                    finite(&format!("{f}.level"), level, -1e6, 1e6, "a finite level (m)")?;
                }
            }
            positive(&format!("{f}.follow_time"), out.follow_time, 0.0, 1e3, "0 < follow_time (s)")?;
        }
        for (i, sec) in self.sections.iter().enumerate() {
            let f = format!("sections[{i}]");
            if sec.name.is_empty() {
                return Err(invalid(&format!("{f}.name"), "\"\"", "a non-empty label"));
            }
            finite(&format!("{f}.x"), sec.x, bbox_min[0], bbox_max[0], "inside the domain's x range")?;
            if let Some(b) = sec.bed {
                finite(&format!("{f}.bed"), b, -1e6, 1e6, "a finite level (m)")?;
            }
            if let Some(w) = sec.half_width {
                positive(&format!("{f}.half_width"), w, 0.0, cell * 10.0, "0 < half_width ≤ 10 cells (m)")?;
            }
            if sec.bins == 0 || sec.bins > 10_000 {
                return Err(invalid(&format!("{f}.bins"), sec.bins, "1 to 10000"));
            }
            for (k, t) in sec.times.iter().enumerate() {
                finite(&format!("{f}.times[{k}]"), *t, 0.0, 1e6, "0 ≤ t (s); times after time.end are not reached")?;
            }
        }
        for (k, t) in self.output.snapshot_times.iter().enumerate() {
            finite(
                &format!("output.snapshot_times[{k}]"),
                *t,
                0.0,
                1e6,
                "0 ≤ t (s); times after time.end are not reached",
            )?;
        }
        finite("output.series_interval", self.output.series_interval, 0.0, 1e6, "≥ 0 (s)")?;
        for (k, name) in self.output.series.iter().enumerate() {
            if crate::outputs::SeriesKind::parse(name).is_none() {
                return Err(invalid(
                    &format!("output.series[{k}]"),
                    name,
                    &format!("one of {:?}", crate::outputs::SeriesKind::NAMES),
                ));
            }
        }
        if let Some(yc) = self.output.critical_depth {
            positive("output.critical_depth", yc, 0.0, 1e6, "> 0 (m)")?;
        }
        for (k, m) in self.metrics.iter().enumerate() {
            let kind = crate::outputs::MetricKind::parse(&m.name).ok_or_else(|| {
                invalid(
                    &format!("metrics[{k}].name"),
                    &m.name,
                    &format!("one of {:?}", crate::outputs::MetricKind::NAMES),
                )
            })?;
            if kind.needs_section() {
                let name = m
                    .section
                    .as_deref()
                    .ok_or_else(|| invalid(&format!("metrics[{k}].section"), "missing", "the name of a section"))?;
                if !self.sections.iter().any(|s| s.name == name) {
                    return Err(invalid(
                        &format!("metrics[{k}].section"),
                        name,
                        "the name of a section in [[sections]]",
                    ));
                }
            }
            if let Some(r) = m.reference {
                finite(&format!("metrics[{k}].reference"), r, f64::MIN, f64::MAX, "a finite number")?;
            }
        }
        Ok(())
    }
}

fn invalid(field: &str, value: impl std::fmt::Display, allowed: &str) -> SceneError {
    SceneError::Invalid { field: field.to_string(), value: value.to_string(), allowed: allowed.to_string() }
}

fn finite(field: &str, v: f64, lo: f64, hi: f64, allowed: &str) -> Result<(), SceneError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(invalid(field, v, allowed))
    }
}

fn positive(field: &str, v: f64, lo: f64, hi: f64, allowed: &str) -> Result<(), SceneError> {
    if v.is_finite() && v > lo && v <= hi && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(field, v, allowed))
    }
}

fn check_box(field: &str, min: &[f64], max: &[f64], d: usize, cell: f64) -> Result<(), SceneError> {
    let ok_len = |n: usize| n == d || (d == 3 && n == 2);
    if !ok_len(min.len()) {
        return Err(invalid(&format!("{field}.min"), format!("{} components", min.len()), "as many as the dimension"));
    }
    if max.len() != min.len() {
        return Err(invalid(&format!("{field}.max"), format!("{} components", max.len()), "as many as min"));
    }
    for k in 0..min.len() {
        finite(&format!("{field}.min[{k}]"), min[k], -1e6, 1e6, "a finite coordinate, |x| ≤ 1e6 (m)")?;
        finite(&format!("{field}.max[{k}]"), max[k], -1e6, 1e6, "a finite coordinate, |x| ≤ 1e6 (m)")?;
        if max[k] - min[k] < cell.max(1e-12) {
            return Err(invalid(
                &format!("{field}.max[{k}]"),
                max[k],
                &format!("greater than min[{k}] = {} by at least {} (m)", min[k], cell.max(1e-12)),
            ));
        }
    }
    Ok(())
}

fn check_face(field: &str, face: Face, min: &[f64], max: &[f64], d: usize, dims2: usize) -> Result<(), SceneError> {
    if face.axis() >= dims2.min(d) {
        return Err(invalid(
            &format!("{field}.face"),
            format!("{face:?}").to_lowercase(),
            "left, right, bottom or top in 2D",
        ));
    }
    if min.len() != dims2 || max.len() != dims2 {
        return Err(invalid(&format!("{field}.min"), min.len(), "as many components as mesh.boxes"));
    }
    for k in 0..dims2 {
        finite(&format!("{field}.min[{k}]"), min[k], -1e6, 1e6, "a finite coordinate (m)")?;
        finite(&format!("{field}.max[{k}]"), max[k], -1e6, 1e6, "a finite coordinate (m)")?;
        if k == face.axis() {
            if (max[k] - min[k]).abs() > 1e-9 {
                return Err(invalid(
                    &format!("{field}.max[{k}]"),
                    max[k],
                    &format!("equal to min[{k}]: the opening lies on the face"),
                ));
            }
        } else if max[k] <= min[k] {
            return Err(invalid(&format!("{field}.max[{k}]"), max[k], &format!("greater than min[{k}] = {}", min[k])));
        }
    }
    Ok(())
}

fn parse_literal(raw: &str) -> toml::Value {
    let doc = format!("v = {raw}");
    match toml::from_str::<toml::Table>(&doc) {
        Ok(mut t) => t.remove("v").unwrap_or_else(|| toml::Value::String(raw.to_string())),
        Err(_) => toml::Value::String(raw.to_string()),
    }
}

fn set_path(root: &mut toml::Value, key: &str, value: toml::Value) -> Result<(), SceneError> {
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(SceneError::Override { key: key.into(), reason: "empty path segment".into() });
    }
    let mut cur = root;
    for (i, part) in parts.iter().enumerate() {
        let last = i + 1 == parts.len();
        let unknown = || SceneError::Override { key: key.into(), reason: "unknown key".into() };
        match cur {
            toml::Value::Table(t) => {
                if last {
                    t.insert(part.to_string(), value);
                    return Ok(());
                }
                if !t.contains_key(*part) {
                    // An optional sub-table that was left out: create it so that
                    // serde can say whether the key exists.
                    t.insert(part.to_string(), toml::Value::Table(toml::Table::new()));
                }
                cur = t.get_mut(*part).ok_or_else(unknown)?;
            }
            toml::Value::Array(a) => {
                let idx: usize = part.parse().map_err(|_| SceneError::Override {
                    key: key.into(),
                    reason: format!("`{part}` is not an array index"),
                })?;
                let len = a.len();
                let slot = a.get_mut(idx).ok_or_else(|| SceneError::Override {
                    key: key.into(),
                    reason: format!("index {idx} out of range (the list has {len})"),
                })?;
                if last {
                    *slot = value;
                    return Ok(());
                }
                cur = slot;
            }
            _ => return Err(unknown()),
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const MIN: &str = r#"
        [mesh]
        cell = 0.01
        boxes = [{ min = [0.0, 0.0], max = [0.2, 0.1] }]
        [time]
        end = 0.1
    "#;

    #[test]
    fn defaults_fill_in() {
        let s = Scene::from_toml_str(MIN).unwrap();
        assert_eq!(s.dimension, 2);
        assert_eq!(s.material.bulk_modulus, 2.0e7);
        assert_eq!(s.time.courant, 0.98);
        assert!(s.integration.mixed && s.integration.strain_smoothing);
    }

    #[test]
    fn overrides_reach_nested_and_defaulted_fields() {
        let s = Scene::from_toml_str(MIN).unwrap();
        let s2 = s
            .with_overrides(&[
                "dimension=3",
                "mesh.cell=0.02",
                "time.courant=0.5",
                "material.viscosity=1",
                "time.max_dt=1e-4",
            ])
            .unwrap();
        assert_eq!(s2.dimension, 3);
        assert_eq!(s2.mesh.cell, 0.02);
        assert_eq!(s2.time.courant, 0.5);
        assert_eq!(s2.material.viscosity, 1.0);
        assert_eq!(s2.time.max_dt, Some(1e-4));
    }

    #[test]
    fn unknown_override_key_is_named() {
        let s = Scene::from_toml_str(MIN).unwrap();
        let e = s.with_overrides(&["material.viscosty=1"]).unwrap_err();
        assert!(e.to_string().contains("viscosty"), "{e}");
        let e = s.with_overrides(&["nonsense=1"]).unwrap_err();
        assert!(e.to_string().contains("nonsense"), "{e}");
    }

    #[test]
    fn bad_values_name_field_and_range() {
        let s = Scene::from_toml_str(MIN).unwrap();
        for (kv, field) in [
            ("mesh.cell=-1", "mesh.cell"),
            ("particles.per_element=0", "particles.per_element"),
            ("material.bulk_modulus=nan", "material.bulk_modulus"),
            ("time.end=0", "time.end"),
            ("dimension=4", "dimension"),
            ("mesh.cell=1e-5", "mesh.cell"),
        ] {
            let e = s.with_overrides(&[kv]).unwrap_err().to_string();
            assert!(e.contains(field), "{kv}: {e}");
        }
    }
}
