//! From a request's `CaseSpec` to a checked, costed scene.
//!
//! Order matters for a server that must never fall over on bad input:
//!
//! 0. every string and list of the request is held against its size limit
//!    ([`super::limits`]), before anything is parsed;
//! 1. the text is parsed and validated by the solver (every field, with its
//!    allowed range), then the overrides are applied and validated again;
//! 2. a cheap size estimate from the bounding box rejects scenes that would
//!    be too big to even *plan* (building the mesh of a 0.1 mm cell would
//!    take the memory the limits are there to protect);
//! 3. the solver's [`mpflow_solver::plan`] builds the set-up, which checks
//!    the geometry (e.g. an inflow opening that is not on the boundary), and
//!    estimates points, memory and steps, which are held against the limits.

use mpflow_solver::{Plan, Scene, SceneError, SolverError};

use super::config::Limits;
use super::echo::{truncate, MAX_ECHO};
use super::limits::{self, TooLong};
use super::proto as pb;

/// Why a case was refused. Each message names the field at fault and what is allowed.
#[derive(Debug, thiserror::Error)]
pub enum CaseError {
    /// No source was given.
    #[error("case: set one of case.preset, case.scene_toml or case.scene")]
    Missing,
    /// A request field is over its size limit.
    #[error(transparent)]
    TooLong(#[from] TooLong),
    /// The preset name is not a shipped one.
    #[error("case.preset = {name:?} is not a preset: expected one of {known}")]
    UnknownPreset {
        /// Name as given.
        name: String,
        /// Known names.
        known: String,
    },
    /// The scene or an override is invalid (the solver's message).
    #[error("{0}")]
    Scene(#[from] SceneError),
    /// The solver's set-up refused the scene.
    #[error("{0}")]
    Setup(SolverError),
    /// The scene is valid but bigger than this server runs.
    #[error("{field}: {what} is over this server's limit of {limit} ({flag})")]
    OverLimit {
        /// The field to change.
        field: &'static str,
        /// The estimate, in words.
        what: String,
        /// The limit, in words.
        limit: String,
        /// The server flag that sets the limit.
        flag: &'static str,
    },
}

impl CaseError {
    /// The field this error is about, when it names one.
    pub fn field(&self) -> Option<&str> {
        match self {
            CaseError::Missing => Some("case"),
            CaseError::TooLong(e) => Some(&e.field),
            CaseError::UnknownPreset { .. } => Some("case.preset"),
            CaseError::Scene(e) => e.field(),
            CaseError::Setup(SolverError::Scene(e)) => e.field(),
            CaseError::Setup(_) => None,
            CaseError::OverLimit { field, .. } => Some(field),
        }
    }
}

/// A case ready to queue.
#[derive(Debug, Clone)]
pub struct Resolved {
    /// The scene with overrides applied.
    pub scene: Scene,
    /// The scene as TOML (what the worker will run).
    pub scene_toml: String,
    /// How the case was given.
    pub source: String,
    /// The solver's cost estimate.
    pub plan: Plan,
}

/// Parses the source and applies the overrides (steps 1 and 2 above); cheap.
pub fn parse(spec: Option<&pb::CaseSpec>, limits: &Limits) -> Result<(Scene, String), CaseError> {
    use pb::case_spec::Source;
    let spec = spec.ok_or(CaseError::Missing)?;
    limits::case(spec)?;
    let (text, source) = match spec.source.as_ref().ok_or(CaseError::Missing)? {
        Source::Preset(name) => {
            let text = crate::case::preset(name).ok_or_else(|| CaseError::UnknownPreset {
                name: truncate(name, MAX_ECHO),
                known: crate::case::PRESETS.iter().map(|p| p.0).collect::<Vec<_>>().join(", "),
            })?;
            (text.to_string(), format!("preset {name}"))
        }
        Source::SceneToml(text) => (text.clone(), "scene_toml".to_string()),
        Source::Scene(msg) => (super::scene_message::to_toml(msg), "scene".to_string()),
    };
    let scene =
        Scene::from_toml_str(&text)?.with_overrides(&spec.overrides).map_err(|e| full_key(e, &spec.overrides))?;
    limits::bytes("name", &scene.name, limits::SCENE_NAME)?;
    precheck(&scene, limits)?;
    Ok((scene, source))
}

/// The solver names an unknown override by its last part (`size` for
/// `mesh.size=3`); name the whole key as the client wrote it.
fn full_key(e: SceneError, overrides: &[String]) -> SceneError {
    match e {
        SceneError::Override { key, reason } => {
            let keys = overrides.iter().map(|o| o.split_once('=').map_or(o.as_str(), |(k, _)| k).trim());
            let full = keys
                .clone()
                .find(|k| *k == key)
                .or_else(|| keys.clone().find(|k| k.ends_with(&format!(".{key}"))))
                .unwrap_or(&key)
                .to_string();
            SceneError::Override { key: full, reason }
        }
        other => other,
    }
}

/// Plans a parsed scene and holds the plan against the limits (step 3); may
/// take a while for a big scene, so call it off the async runtime.
pub fn plan(scene: Scene, source: String, limits: &Limits) -> Result<Resolved, CaseError> {
    let plan = mpflow_solver::plan(&scene).map_err(|e| match e {
        SolverError::Scene(s) => CaseError::Scene(s),
        other => CaseError::Setup(other),
    })?;
    if plan.peak_particles as u64 > limits.max_particles {
        return Err(CaseError::OverLimit {
            field: "mesh.cell",
            what: format!("an estimated peak of {} material points", plan.peak_particles),
            limit: format!("{} points; use a coarser mesh.cell or fewer particles.per_element", limits.max_particles),
            flag: "--max-particles",
        });
    }
    if plan.memory_bytes > limits.max_memory_bytes {
        return Err(CaseError::OverLimit {
            field: "mesh.cell",
            what: format!("an estimated {} MiB of memory", plan.memory_bytes >> 20),
            limit: format!("{} MiB; use a coarser mesh.cell", limits.max_memory_bytes >> 20),
            flag: "--max-memory-mb",
        });
    }
    let scene_toml = toml::to_string(&scene).map_err(|e| SceneError::Parse(e.to_string()))?;
    Ok(Resolved { scene, scene_toml, source, plan })
}

/// Upper bounds from the bounding box, before anything is allocated.
fn precheck(scene: &Scene, limits: &Limits) -> Result<(), CaseError> {
    if scene.time.end > limits.max_sim_time {
        return Err(CaseError::OverLimit {
            field: "time.end",
            what: format!("{} s of simulated time", scene.time.end),
            limit: format!("{} s", limits.max_sim_time),
            flag: "--max-sim-time",
        });
    }
    let cell = scene.mesh.cell;
    let dims = scene.mesh.boxes.first().map_or(2, |b| b.min.len());
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for b in &scene.mesh.boxes {
        for k in 0..dims.min(3) {
            lo[k] = lo[k].min(b.min[k]);
            hi[k] = hi[k].max(b.max[k]);
        }
    }
    let mut cells = 1.0;
    for k in 0..dims.min(3) {
        cells *= ((hi[k] - lo[k]) / cell).ceil().max(1.0);
    }
    if scene.dimension == 3 && dims == 2 {
        cells *= (scene.thickness() / cell).ceil().max(1.0);
    }
    // Each cell holds at least two elements, each element at least one point
    // once inflow fills it: a grid with more cells than the point limit is over it.
    if cells > limits.max_particles as f64 {
        return Err(CaseError::OverLimit {
            field: "mesh.cell",
            what: format!("mesh.cell = {cell} gives {cells:.3e} grid cells"),
            limit: format!("{} cells (the point limit); use a coarser mesh.cell", limits.max_particles),
            flag: "--max-particles",
        });
    }
    // Points seeded in the initial water, by volume.
    let simplices = if scene.dimension == 3 { 6.0 } else { 2.0 };
    let depth = if scene.dimension == 3 && dims == 2 { scene.thickness() / cell } else { 1.0 };
    let mut points = 0.0;
    for w in &scene.water {
        let mut v = 1.0;
        for k in 0..w.min.len().min(3) {
            v *= ((w.max[k] - w.min[k]) / cell).abs().ceil();
        }
        points += v * depth * simplices * scene.particles.per_element as f64;
    }
    if points > limits.max_particles as f64 {
        return Err(CaseError::OverLimit {
            field: "water",
            what: format!("about {points:.3e} material points at t = 0"),
            limit: format!("{} points; use a coarser mesh.cell or fewer particles.per_element", limits.max_particles),
            flag: "--max-particles",
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> Limits {
        Limits { max_particles: 1_000_000, max_memory_bytes: 1 << 30, max_sim_time: 10.0 }
    }

    fn preset(name: &str, overrides: &[&str]) -> pb::CaseSpec {
        pb::CaseSpec {
            source: Some(pb::case_spec::Source::Preset(name.into())),
            overrides: overrides.iter().map(|s| s.to_string()).collect(),
        }
    }

    #[test]
    fn a_preset_with_overrides_plans() {
        let spec = preset("hydrostatic-column", &["mesh.cell=0.02", "time.end=0.02"]);
        let (scene, source) = parse(Some(&spec), &limits()).unwrap();
        assert_eq!(source, "preset hydrostatic-column");
        let r = plan(scene, source, &limits()).unwrap();
        assert!(r.plan.steps > 0 && r.plan.initial_particles > 0);
        assert!(Scene::from_toml_str(&r.scene_toml).is_ok());
    }

    #[test]
    fn errors_name_the_field() {
        let l = limits();
        let e = parse(Some(&preset("nope", &[])), &l).unwrap_err();
        assert_eq!(e.field(), Some("case.preset"));
        let e = parse(Some(&preset("dam-break", &["mesh.cell=-1"])), &l).unwrap_err();
        assert_eq!(e.field(), Some("mesh.cell"));
        let e = parse(Some(&preset("dam-break", &["time.end=100"])), &l).unwrap_err();
        assert_eq!(e.field(), Some("time.end"));
        let e = parse(Some(&preset("free-overfall", &["mesh.cell=0.0002"])), &l).unwrap_err();
        assert_eq!(e.field(), Some("mesh.cell"), "{e}");
        assert_eq!(parse(None, &l).unwrap_err().field(), Some("case"));
        let e = parse(Some(&preset("dam-break", &["mesh.size=3"])), &l).unwrap_err();
        assert_eq!(e.field(), Some("mesh.size"), "{e}");
        let long_name = format!("name=\"{}\"", "n".repeat(200));
        let e = parse(Some(&preset("dam-break", &[long_name.as_str()])), &l).unwrap_err();
        assert_eq!(e.field(), Some("name"), "{e}");
        assert!(e.to_string().contains("128 bytes"), "{e}");
    }
}
