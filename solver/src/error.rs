//! Error types of the solver: a bad scene, an unstable run, a cancelled run.

use thiserror::Error;

/// A scene that cannot be run, with the field at fault.
#[derive(Debug, Clone, Error, PartialEq)]
pub enum SceneError {
    /// The text is not valid TOML or does not fit the scene's shape.
    #[error("scene: {0}")]
    Parse(String),
    /// A field holds a value of the wrong shape (type, unknown name).
    #[error("{field}: {reason}")]
    Shape {
        /// Dotted path of the field, e.g. `metrics[0].name`.
        field: String,
        /// What is wrong, with what is expected.
        reason: String,
    },
    /// A field holds a value outside what the solver accepts.
    #[error("{field} = {value} is not allowed: expected {allowed}")]
    Invalid {
        /// Dotted path of the field, e.g. `mesh.cell` or `inflow[0].min[1]`.
        field: String,
        /// The value as given.
        value: String,
        /// The allowed range or set, in words.
        allowed: String,
    },
    /// An override (`KEY=VALUE`) that does not apply.
    #[error("override `{key}`: {reason}")]
    Override {
        /// The key as given.
        key: String,
        /// Why it was refused.
        reason: String,
    },
}

impl SceneError {
    /// The field (or override key) this error is about, when there is one.
    pub fn field(&self) -> Option<&str> {
        match self {
            SceneError::Parse(_) => None,
            SceneError::Shape { field, .. } | SceneError::Invalid { field, .. } => Some(field),
            SceneError::Override { key, .. } => Some(key),
        }
    }
}

/// Why a run did not produce a report.
#[derive(Debug, Clone, Error, PartialEq)]
pub enum SolverError {
    /// The scene was refused before the run started.
    #[error(transparent)]
    Scene(#[from] SceneError),
    /// The state left its physical bounds: the run stopped rather than report garbage.
    #[error("unstable at step {step}, t = {time:.6} s, point {point} at {position}: {what}")]
    Unstable {
        /// Step number (1-based) at which the check failed.
        step: u64,
        /// Simulated time (s).
        time: f64,
        /// Index of the offending point in the current point list.
        point: usize,
        /// Its position, formatted.
        position: String,
        /// What broke, with the bound that was crossed.
        what: String,
    },
    /// A checkpoint to resume from was refused before the run started.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// The caller's cancel flag was raised.
    #[error("cancelled at step {step}, t = {time:.6} s")]
    Cancelled {
        /// Step at which the flag was seen.
        step: u64,
        /// Simulated time (s).
        time: f64,
    },
}

/// Why a checkpoint could not be read or resumed.
#[derive(Debug, Clone, Error, PartialEq)]
pub enum CheckpointError {
    /// The bytes are not a checkpoint, are cut short or were altered (bad
    /// header or checksum, or a body that does not decode).
    #[error("not a readable checkpoint: {0}")]
    Corrupt(String),
    /// A checkpoint of another format version.
    #[error("checkpoint format version {found}; this solver reads version {expected}")]
    Version {
        /// The version in the checkpoint.
        found: u32,
        /// The version this solver writes and reads.
        expected: u32,
    },
    /// The checkpoint was taken from a run of another scene.
    #[error("checkpoint of another scene: it differs in {fields}")]
    SceneMismatch {
        /// The top-level scene keys that differ, comma-separated.
        fields: String,
    },
    /// The saved state does not fit the simulation built from the scene.
    #[error("checkpoint state does not fit the scene: {0}")]
    Inconsistent(String),
}
