//! Overrides: `KEY=VALUE` pairs that set any scene field by its dotted path
//! (`--set mesh.cell=0.01`, `inflow.0.velocity=2.0`).

use super::{shape_error, Scene};
use crate::error::SceneError;

impl Scene {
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
        let mut scene: Scene = serde_path_to_error::deserialize(value).map_err(|e| {
            let msg = e.inner().message();
            match msg.split('`').nth(1).filter(|_| msg.contains("unknown field")) {
                Some(name) => {
                    let path = e.path().to_string();
                    let key = match path.as_str() {
                        "." | "" => name.to_string(),
                        p if p.ends_with(name) => p.to_string(),
                        p => format!("{p}.{name}"),
                    };
                    SceneError::Override { key, reason: "unknown key".into() }
                }
                None => shape_error(e),
            }
        })?;
        scene.base_dir = self.base_dir.clone();
        scene.validate()?;
        Ok(scene)
    }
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
