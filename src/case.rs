//! Loading a case: a scene file or a shipped preset name, plus `KEY=VALUE` overrides.

use std::path::Path;

use anyhow::Context;
use mpflow_solver::Scene;

/// Shipped presets, by name, compiled into the binary.
pub const PRESETS: [(&str, &str); 11] = [
    ("free-overfall", include_str!("../cases/free-overfall.toml")),
    ("uniform-channel", include_str!("../cases/uniform-channel.toml")),
    ("hydrostatic-column", include_str!("../cases/hydrostatic-column.toml")),
    ("dam-break", include_str!("../cases/dam-break.toml")),
    ("trapezoid-at-rest", include_str!("../cases/trapezoid-at-rest.toml")),
    ("slope-slide", include_str!("../cases/slope-slide.toml")),
    ("broad-crested-weir", include_str!("../cases/broad-crested-weir.toml")),
    ("sloped-channel", include_str!("../cases/sloped-channel.toml")),
    ("dyke-overtopping", include_str!("../cases/dyke-overtopping.toml")),
    ("free-overfall-polygon", include_str!("../cases/free-overfall-polygon.toml")),
    ("hydraulic-jump", include_str!("../cases/hydraulic-jump.toml")),
];

/// TOML text of a preset.
pub fn preset(name: &str) -> Option<&'static str> {
    PRESETS.iter().find(|(n, _)| *n == name).map(|(_, t)| *t)
}

/// Reads a case from a file path, or from a preset when no such file exists,
/// and applies the overrides.
pub fn load(case: &str, overrides: &[String]) -> anyhow::Result<Scene> {
    // A file's scene knows its folder, for the files it names (STL solids).
    let scene = if Path::new(case).exists() {
        Scene::from_toml_file(Path::new(case)).with_context(|| format!("in case {case}"))?
    } else if let Some(t) = preset(case) {
        Scene::from_toml_str(t).with_context(|| format!("in case {case}"))?
    } else {
        let names: Vec<&str> = PRESETS.iter().map(|p| p.0).collect();
        anyhow::bail!("no case file `{case}` and no preset of that name (presets: {})", names.join(", "));
    };
    Ok(scene.with_overrides(overrides)?)
}
