//! Names on the wire: the serde spelling of a unit enum variant (the scene's
//! and the report's spelling, e.g. `hydrostatic_following`), so that every
//! name comes from one `#[serde(rename_all = ...)]` and no table repeats it.

use serde::Serialize;

/// The serde name of `value`, a unit enum variant (anything else: its JSON text).
pub fn name<T: Serialize>(value: &T) -> String {
    match serde_json::to_value(value) {
        Ok(serde_json::Value::String(s)) => s,
        Ok(other) => other.to_string(),
        Err(e) => format!("<{e}>"),
    }
}

#[cfg(test)]
mod tests {
    use crate::core::boundary::OutflowPressure;
    use crate::core::timestep::StepLimit;
    use crate::spec::MetricKind;

    #[test]
    fn names_are_the_serde_spellings() {
        assert_eq!(super::name(&OutflowPressure::HydrostaticFollowing), "hydrostatic_following");
        assert_eq!(super::name(&StepLimit::Acoustic), "acoustic");
        assert_eq!(super::name(&MetricKind::EndDepthRatio), "end_depth_ratio");
    }
}
