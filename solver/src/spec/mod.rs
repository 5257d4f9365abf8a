//! The scene: everything a user states about a case, as read from TOML, and
//! how it becomes the core's input.
//!
//! A scene is plain data with defaults for everything but the geometry. It is
//! checked once ([`Scene::validate`], in [`validate`]), which names the
//! offending field and the allowed range, so that nothing later in the
//! solver has to guess. Overrides (`--set KEY=VALUE`) address any field by
//! its dotted path ([`Scene::with_overrides`], in [`overrides`]). [`build`]
//! turns a valid scene into the core's [`crate::core::Setup`]; [`plan`]
//! estimates what a run would cost without building anything big.
//!
//! Coordinates are written in the scene's own dimension. A two-dimensional
//! scene (vectors of length 2) may be run in 3D: its boxes are extruded over
//! `mesh.thickness` (one cell by default) with frictionless front and back
//! walls, which is the paper's quasi-2D set-up.

pub mod build;
pub mod kinds;
pub mod overrides;
pub mod plan;
pub mod validate;

use serde::{Deserialize, Serialize};

pub use crate::core::boundary::{Contact, OutflowPressure, WallKind};
pub use crate::core::geometry::{Face, SolidMethod};
pub use crate::core::seeding::InitialStress;
use crate::error::SceneError;
pub use kinds::{MetricKind, SeriesKind};
pub use plan::{plan, Plan};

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
    /// Solid shapes taken out of the domain (weirs, dykes, gates, sloped beds).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub solids: Vec<SolidSpec>,
    /// Vertical sections where depth and profiles are sampled.
    #[serde(default)]
    pub sections: Vec<SectionSpec>,
    /// Snapshots and time series.
    #[serde(default)]
    pub output: OutputSpec,
    /// Scalar results compared against references at the end of the run.
    #[serde(default)]
    pub metrics: Vec<MetricSpec>,
    /// Folder the scene was read from, for the files it names (`solids[i].stl`);
    /// none for a scene given as text.
    #[serde(skip)]
    pub base_dir: Option<std::path::PathBuf>,
}

/// A solid shape taken out of the domain: a polygon (2D, or extruded in 3D)
/// or a closed triangulated surface from an STL file (3D).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SolidSpec {
    /// Vertices `[[x, y], ...]` of a simple polygon, in either orientation
    /// (m). In 3D without `extrude` it is extruded through the whole
    /// thickness along z; with `extrude` its coordinates are those of the
    /// two other axes in order (for `axis = "y"`, `[x, z]`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub polygon: Vec<Vec<f64>>,
    /// Extrusion of the polygon along an axis over a range (3D only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub extrude: Option<ExtrudeSpec>,
    /// A closed triangulated surface (3D only): an STL file (ASCII or
    /// binary), its path relative to the scene file.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stl: Option<String>,
    /// Condition along the surface; `boundary.walls` by default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wall: Option<WallKind>,
    /// Friction on the surface; `boundary.friction` by default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub friction: Option<FrictionSpec>,
}

/// The axis and range a polygon is extruded over in 3D.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExtrudeSpec {
    /// `"x"`, `"y"` or `"z"`.
    pub axis: Axis,
    /// Start of the range along the axis (m).
    pub from: f64,
    /// End of the range (m).
    pub to: f64,
}

/// A coordinate axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Axis {
    /// x.
    X,
    /// y (up).
    Y,
    /// z.
    Z,
}

impl Axis {
    /// The axis index.
    pub fn index(self) -> usize {
        self as usize
    }
}

/// Wall friction: Manning's n or a log-law roughness height (one of them).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrictionSpec {
    /// Manning's n (s/m^(1/3)): τ = ρ g n² |u| u / R^(1/3).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub manning: Option<f64>,
    /// Log-law roughness height k_s (m): τ = ρ (κ / ln(12 R / k_s))² |u| u.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub roughness: Option<f64>,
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
    /// Nodal fill ratio below which every node of an element is nearly empty:
    /// its points are detached (spray) and move with the nodal velocity,
    /// without pressure. 0 switches it off.
    #[serde(default = "default_detached_fill")]
    pub detached_fill: f64,
}

/// How many material points each element starts with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParticleSpec {
    /// Points per element (PPE); see [`crate::core::seeding`] for the supported counts.
    #[serde(default = "default_ppe")]
    pub per_element: usize,
    /// Point shifting coefficient A: points move down the gradient of the
    /// nodes' overfill by `A h U Δt ∇ψ` per step, so they do not clump where
    /// the flow converges at a wall ([`crate::core::shifting`]); 0 is off.
    /// Unset: [`DEFAULT_SHIFTING`] in a scene with solids, off without.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shifting: Option<f64>,
}

/// Point shifting coefficient of a scene with solids that does not set
/// `particles.shifting`: their stagnation corners and slopes gather points
/// into clumps without it (docs/VALIDATION.md, "Weir and dyke run long").
pub const DEFAULT_SHIFTING: f64 = 0.1;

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
    /// Weight γ (0 ≤ γ < 1; 0 is off) with which the pressure of a filled
    /// element's force is blended towards its neighbours' piezometric
    /// pressure (docs/METHOD.md, "Force-pressure smoothing").
    #[serde(default)]
    pub force_smoothing: f64,
    /// Reorder points by cell every this many steps (0 = never); memory locality only.
    #[serde(default = "default_sort_interval")]
    pub sort_interval: usize,
}

/// Conditions on walls.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoundarySpec {
    /// Condition along every wall (boundary faces without inflow or outflow).
    #[serde(default = "default_walls")]
    pub walls: WallKind,
    /// Condition across the walls: `separable` (water presses on a wall and
    /// may leave it) or `bilateral` (the normal velocity is zero both ways).
    #[serde(default = "default_contact")]
    pub contact: Contact,
    /// Friction on every wall (the z walls of an extruded 2D scene excepted).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub friction: Option<FrictionSpec>,
    /// How the walls of solids are represented: `"normal"` (cut cells, the
    /// wall condition with the surface's own normal) or `"staircase"` (cells
    /// whose centre is in a solid leave the mesh; for comparison).
    #[serde(default = "default_solid_method")]
    pub solid_method: SolidMethod,
    /// Nodes up to this many cells outside a solid's surface take its wall
    /// condition (those inside always do).
    #[serde(default = "default_solid_reach")]
    pub solid_reach: f64,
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
    /// End the run once the flow is steady (`end` stays the upper bound).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub steady: Option<SteadySpec>,
}

/// When a flow counts as steady: over the last `window` seconds the outflow
/// mass rate matches the inflow's (for a scene with both) and no windowed
/// metric has drifted, both within `tolerance`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SteadySpec {
    /// The window the rates and the metric means are compared over (s).
    pub window: f64,
    /// Relative tolerance: |Q_out / Q_in − 1|, and the change of a windowed
    /// metric's mean from the window before, over its scale (its reference
    /// when non-zero, else its mean).
    #[serde(default = "default_steady_tolerance")]
    pub tolerance: f64,
    /// Do not call the flow steady before this time (s).
    #[serde(default)]
    pub after: f64,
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
    /// A discharge instead of a velocity (m²/s in a scene written in 2D,
    /// also when it runs in 3D; m³/s in a scene written in 3D): the depth of
    /// the stream follows the water just inside the opening (between
    /// `min_depth` and the opening's height) and the velocity is the
    /// discharge over it. [`InflowSpec::discharge_in`] gives it in the run's
    /// units.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub discharge: Option<f64>,
    /// Least depth of a discharge inflow (m); the critical depth (q²/g)^⅓ by default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_depth: Option<f64>,
    /// Stress of created points; hydrostatic below the opening's top by default,
    /// so the entering stream already carries its weight and sends no pressure
    /// wave into the domain.
    #[serde(default = "default_stress")]
    pub stress: InitialStress,
}

impl InflowSpec {
    /// The discharge in the units of a run in `dimension` dimensions (m²/s
    /// in 2D, m³/s in 3D): a scene written in 2D (two-component corners)
    /// gives it per metre of width, so run in 3D it is carried over the
    /// extruded `thickness`.
    ///
    /// Why: the quasi-2D run of a 2D case must pass the same flow per metre
    /// as the 2D run; taken as m³/s through a board one cell thick, the
    /// shipped weir's 0.05 m²/s became 5 m²/s and the run stopped at its
    /// sixth step.
    pub fn discharge_in(&self, dimension: usize, thickness: f64) -> Option<f64> {
        let per_width = dimension == 3 && self.min.len() == 2;
        self.discharge.map(|q| if per_width { q * thickness } else { q })
    }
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
    /// Water level for `hydrostatic` and the mean level of `hydrostatic_absorbing`
    /// (m), and the cap for `hydrostatic_following`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub level: Option<f64>,
    /// Time constant of the level filter of `hydrostatic_following` (s).
    #[serde(default = "default_follow_time")]
    pub follow_time: f64,
    /// Time constant of the running mean velocity of `hydrostatic_absorbing`
    /// (s): waves much shorter than it leave, slower changes see `level`.
    #[serde(default = "default_absorb_time")]
    pub absorb_time: f64,
    /// The mean-state outward velocity of `hydrostatic_absorbing` (m/s, q /
    /// level in a channel), held instead of the running mean.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean_velocity: Option<f64>,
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
    /// Time series to record.
    #[serde(default)]
    pub series: Vec<SeriesKind>,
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
    /// Which quantity.
    pub name: MetricKind,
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
    /// Averaging window at the end of the run (s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub window: Option<f64>,
    /// Direction of `centroid_acceleration` (a vector; gravity's by default).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub direction: Option<Vec<f64>>,
    /// Crest level of `head_over_crest` (m), or the depth threshold of
    /// `jump_toe` (m above the bed; by default halfway between the first
    /// inflow's depth and the first hydrostatic outflow's level).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub level: Option<f64>,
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
fn default_detached_fill() -> f64 {
    0.15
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
fn default_contact() -> Contact {
    Contact::Separable
}
fn default_solid_method() -> SolidMethod {
    SolidMethod::Normal
}
fn default_solid_reach() -> f64 {
    1.5
}
fn default_steady_tolerance() -> f64 {
    0.01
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
fn default_absorb_time() -> f64 {
    10.0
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
            detached_fill: default_detached_fill(),
        }
    }
}
impl Default for ParticleSpec {
    fn default() -> Self {
        ParticleSpec { per_element: default_ppe(), shifting: None }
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
            force_smoothing: 0.0,
            sort_interval: default_sort_interval(),
        }
    }
}
impl Default for BoundarySpec {
    fn default() -> Self {
        BoundarySpec {
            walls: default_walls(),
            contact: default_contact(),
            friction: None,
            solid_method: default_solid_method(),
            solid_reach: default_solid_reach(),
        }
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
    /// The point shifting coefficient this scene runs with: its own, else
    /// [`DEFAULT_SHIFTING`] with solids and none without.
    pub fn shifting(&self) -> f64 {
        let default = if self.solids.is_empty() { 0.0 } else { DEFAULT_SHIFTING };
        self.particles.shifting.unwrap_or(default)
    }

    /// Parses a scene from TOML text and validates it. A value of the wrong
    /// shape is an error naming its dotted path.
    pub fn from_toml_str(text: &str) -> Result<Scene, SceneError> {
        Self::parse(text, None)
    }

    /// Reads a scene file; the files it names (`solids[i].stl`) are found
    /// relative to its folder.
    pub fn from_toml_file(path: &std::path::Path) -> Result<Scene, SceneError> {
        let text = std::fs::read_to_string(path).map_err(|e| SceneError::Parse(format!("{}: {e}", path.display())))?;
        let dir = path.parent().map(|p| if p.as_os_str().is_empty() { std::path::Path::new(".") } else { p });
        Self::parse(&text, dir.map(|d| d.to_path_buf()))
    }

    fn parse(text: &str, base_dir: Option<std::path::PathBuf>) -> Result<Scene, SceneError> {
        let de = toml::Deserializer::parse(text).map_err(|e| SceneError::Parse(e.to_string()))?;
        let mut scene: Scene = serde_path_to_error::deserialize(de).map_err(shape_error)?;
        scene.base_dir = base_dir;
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
}

/// A deserialization error, with the dotted path of the field it is about.
pub(crate) fn shape_error(e: serde_path_to_error::Error<toml::de::Error>) -> SceneError {
    let field = e.path().to_string();
    let reason = e.inner().message().trim().to_string();
    if field == "." || field.is_empty() {
        SceneError::Parse(reason)
    } else {
        SceneError::Shape { field, reason }
    }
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
    fn point_shifting_is_on_by_default_only_with_solids() {
        let s = Scene::from_toml_str(MIN).unwrap();
        assert!(s.solids.is_empty());
        assert_eq!(s.shifting(), 0.0);
        let with_solid = s.with_overrides(&["solids=[{ polygon = [[0.0, 0.0], [0.1, 0.0], [0.1, 0.1]] }]"]).unwrap();
        assert_eq!(with_solid.shifting(), DEFAULT_SHIFTING);
        assert_eq!(with_solid.with_overrides(&["particles.shifting=0"]).unwrap().shifting(), 0.0);
        assert_eq!(s.with_overrides(&["particles.shifting=0.3"]).unwrap().shifting(), 0.3);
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
            ("particles.shifting=-0.1", "particles.shifting"),
            ("particles.shifting=2", "particles.shifting"),
            ("integration.force_smoothing=1", "integration.force_smoothing"),
            ("integration.force_smoothing=-0.5", "integration.force_smoothing"),
            ("integration.force_smoothing=nan", "integration.force_smoothing"),
            ("material.bulk_modulus=nan", "material.bulk_modulus"),
            ("time.end=0", "time.end"),
            ("dimension=4", "dimension"),
            ("mesh.cell=1e-5", "mesh.cell"),
            ("mesh.cell=9e-6", "mesh.cell"),
            ("metrics=[{ name = \"beauty\" }]", "metrics[0].name"),
            ("output.series=[\"front_x\", \"nope\"]", "output.series[1]"),
            ("material.viscosity=\"thick\"", "material.viscosity"),
        ] {
            let e = s.with_overrides(&[kv]).unwrap_err();
            assert_eq!(e.field(), Some(field), "{kv}: {e}");
        }
    }

    #[test]
    fn shape_errors_in_the_text_name_the_field() {
        let text = format!("{MIN}\n[[metrics]]\nname = \"beauty\"\n");
        let e = Scene::from_toml_str(&text).unwrap_err();
        assert_eq!(e.field(), Some("metrics[0].name"), "{e}");
        assert!(e.to_string().contains("beauty") && e.to_string().contains("brink_depth"), "{e}");
        let e = Scene::from_toml_str(&format!("{MIN}\n[integration]\nmixed = 3\n")).unwrap_err();
        assert_eq!(e.field(), Some("integration.mixed"), "{e}");
    }
}
