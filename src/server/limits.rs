//! Size limits on the strings and lists of every request.
//!
//! Everything a client sends is kept (the job row) and sent back (GetJob,
//! ListJobs, WatchJob): without limits, two jobs with 3 MB idempotency keys
//! make every ListJobs response larger than a client's default 4 MB receive
//! limit. The limits keep a `Job` message under about 6 KiB, so a full page
//! of 500 jobs stays under 3 MB. A field over its limit is INVALID_ARGUMENT
//! naming the field and the limit (without echoing the value).

use super::proto as pb;

/// Bytes of `SubmitCaseRequest.idempotency_key`.
pub const IDEMPOTENCY_KEY: usize = 128;
/// Bytes of `CaseSpec.preset`.
pub const PRESET: usize = 64;
/// Bytes of `CaseSpec.scene_toml`, and of the encoded `CaseSpec.scene`.
pub const SCENE: usize = 256 * 1024;
/// Entries of `CaseSpec.overrides`.
pub const OVERRIDES: usize = 64;
/// Bytes of one override.
pub const OVERRIDE: usize = 256;
/// Bytes of all overrides together.
pub const OVERRIDES_TOTAL: usize = 4096;
/// Bytes of the scene's `name` (the job's `case_name`).
pub const SCENE_NAME: usize = 128;
/// Bytes of a job id (an i64 has at most 20 characters).
pub const ID: usize = 20;
/// Bytes of `ListJobsRequest.page_token`.
pub const PAGE_TOKEN: usize = 20;
/// Bytes of the bearer token in `authorization`.
pub const TOKEN: usize = 1024;

/// A request field over its limit.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field}: {size} is over the limit of {limit}")]
pub struct TooLong {
    /// The field, as the API names it.
    pub field: String,
    /// Its size, in words ("300 bytes", "80 entries").
    pub size: String,
    /// The limit, in words.
    pub limit: String,
}

/// Checks that `value` of `field` has at most `max` bytes.
pub fn bytes(field: &str, value: &str, max: usize) -> Result<(), TooLong> {
    if value.len() > max {
        return Err(TooLong {
            field: field.into(),
            size: format!("{} bytes", value.len()),
            limit: format!("{max} bytes"),
        });
    }
    Ok(())
}

/// A job id field.
pub fn id(field: &str, value: &str) -> Result<(), TooLong> {
    bytes(field, value, ID)
}

/// The sources and overrides of a case.
pub fn case(spec: &pb::CaseSpec) -> Result<(), TooLong> {
    use pb::case_spec::Source;
    use prost::Message as _;
    match &spec.source {
        Some(Source::Preset(p)) => bytes("case.preset", p, PRESET)?,
        Some(Source::SceneToml(t)) => bytes("case.scene_toml", t, SCENE)?,
        Some(Source::Scene(s)) => {
            let n = s.encoded_len();
            if n > SCENE {
                return Err(TooLong {
                    field: "case.scene".into(),
                    size: format!("{n} bytes encoded"),
                    limit: format!("{SCENE} bytes"),
                });
            }
        }
        None => {}
    }
    if spec.overrides.len() > OVERRIDES {
        return Err(TooLong {
            field: "case.overrides".into(),
            size: format!("{} entries", spec.overrides.len()),
            limit: format!("{OVERRIDES} entries"),
        });
    }
    for (i, o) in spec.overrides.iter().enumerate() {
        bytes(&format!("case.overrides[{i}]"), o, OVERRIDE)?;
    }
    let total: usize = spec.overrides.iter().map(String::len).sum();
    if total > OVERRIDES_TOTAL {
        return Err(TooLong {
            field: "case.overrides".into(),
            size: format!("{total} bytes in all"),
            limit: format!("{OVERRIDES_TOTAL} bytes"),
        });
    }
    Ok(())
}

/// The fields of a submission outside its case.
pub fn submit(req: &pb::SubmitCaseRequest) -> Result<(), TooLong> {
    bytes("idempotency_key", &req.idempotency_key, IDEMPOTENCY_KEY)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(overrides: Vec<String>) -> pb::CaseSpec {
        pb::CaseSpec { source: Some(pb::case_spec::Source::Preset("dam-break".into())), overrides }
    }

    #[test]
    fn each_limit_names_its_field() {
        assert!(case(&spec(vec!["time.end=1".into()])).is_ok());
        let e = case(&spec(vec!["x".repeat(OVERRIDE + 1)])).unwrap_err();
        assert_eq!(e.field, "case.overrides[0]");
        assert_eq!(e.to_string(), "case.overrides[0]: 257 bytes is over the limit of 256 bytes");
        assert_eq!(case(&spec(vec!["a=1".into(); OVERRIDES + 1])).unwrap_err().field, "case.overrides");
        assert_eq!(case(&spec(vec!["y".repeat(200); 30])).unwrap_err().field, "case.overrides");
        let toml =
            pb::CaseSpec { source: Some(pb::case_spec::Source::SceneToml("#".repeat(SCENE + 1))), overrides: vec![] };
        assert_eq!(case(&toml).unwrap_err().field, "case.scene_toml");
        let key = pb::SubmitCaseRequest { idempotency_key: "k".repeat(IDEMPOTENCY_KEY + 1), ..Default::default() };
        assert_eq!(submit(&key).unwrap_err().field, "idempotency_key");
        assert!(id("id", &"1".repeat(ID)).is_ok() && id("id", &"1".repeat(ID + 1)).is_err());
    }
}
