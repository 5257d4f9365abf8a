//! Errors as gRPC statuses, with messages a person can act on, and never
//! larger than a client accepts.
//!
//! | error | status |
//! |---|---|
//! | a bad scene, override or request field ([`CaseError`], [`TooLong`]) | `INVALID_ARGUMENT`, naming the field and the allowed range |
//! | an unknown job id | `NOT_FOUND` |
//! | an idempotency key used for another case | `ALREADY_EXISTS` |
//! | the queue is full, the planners are busy | `RESOURCE_EXHAUSTED` |
//! | a result of an unfinished job, a cancel of a finished one | `FAILED_PRECONDITION` |
//! | the server is stopping | `UNAVAILABLE` (retry against the restarted server) |
//! | a database failure ([`StoreError`]) | `INTERNAL` (logged) |
//!
//! A bad field is also sent as the `mpflow-field` response metadata, for
//! clients that want to highlight it.
//!
//! **Echoed input is capped.** Messages quote what the client sent (an
//! unknown key, a bad value, the line of TOML that failed to parse). gRPC
//! carries the message in the `grpc-message` header, and C-core clients
//! (Python grpcio) refuse a response whose headers pass their limit, reporting
//! RESOURCE_EXHAUSTED instead of the real error. So [`bounded`], applied to
//! every status the API returns, shortens every run of non-blank text to
//! [`MAX_ECHO`] bytes (noting the full length) and the whole message to
//! [`MAX_MESSAGE`](super::echo::MAX_MESSAGE) bytes ([`super::echo`]), and caps `mpflow-field` likewise. Field names of
//! the schema are far shorter than the cap, so they always arrive whole.

use tonic::metadata::MetadataValue;
use tonic::Status;

use super::case_spec::CaseError;
use super::echo::{cap_message, truncate, MAX_ECHO};
use super::limits::TooLong;
use super::store::StoreError;

/// Metadata key naming the field at fault.
pub const FIELD_KEY: &str = "mpflow-field";

/// A status with its message and `mpflow-field` capped (see the module doc).
pub fn bounded(status: Status) -> Status {
    let needs_cap = status.message().len() > MAX_ECHO
        || status.metadata().get(FIELD_KEY).is_some_and(|v| v.as_bytes().len() > MAX_ECHO);
    if !needs_cap {
        return status;
    }
    let mut metadata = status.metadata().clone();
    if let Some(field) = metadata.get(FIELD_KEY).and_then(|v| v.to_str().ok()).map(str::to_string) {
        metadata.remove(FIELD_KEY);
        if let Ok(v) = MetadataValue::try_from(truncate(&field, MAX_ECHO)) {
            metadata.insert(FIELD_KEY, v);
        }
    }
    Status::with_metadata(status.code(), cap_message(status.message()), metadata)
}

/// INVALID_ARGUMENT about `field`, with `mpflow-field` set.
pub fn invalid_field(field: &str, message: String) -> Status {
    let mut status = Status::invalid_argument(cap_message(&message));
    if let Ok(v) = MetadataValue::try_from(truncate(field, MAX_ECHO)) {
        status.metadata_mut().insert(FIELD_KEY, v);
    }
    status
}

/// A refused case.
pub fn invalid_case(e: &CaseError) -> Status {
    match e.field() {
        Some(field) => invalid_field(field, e.to_string()),
        None => Status::invalid_argument(cap_message(&e.to_string())),
    }
}

/// A request field over its size limit.
pub fn too_long(e: &TooLong) -> Status {
    invalid_field(&e.field, e.to_string())
}

/// A database failure: logged here, reported without internals.
pub fn internal(e: StoreError) -> Status {
    tracing::error!("{e}");
    Status::internal(cap_message(&format!("the job database failed: {e}")))
}

/// An unknown job.
pub fn not_found(id: &str) -> Status {
    Status::not_found(format!("no job with id {:?} (ListJobs shows the known ones)", truncate(id, MAX_ECHO)))
}

/// The server is stopping.
pub fn shutting_down() -> Status {
    Status::unavailable("the server is shutting down; retry when it is back")
}

/// Parses a job id from a request.
pub fn job_id(id: &str) -> Result<i64, Status> {
    super::limits::id("id", id).map_err(|e| too_long(&e))?;
    let id = id.trim();
    if id.is_empty() {
        return Err(invalid_field("id", "id: required (the id returned by SubmitCase)".into()));
    }
    id.parse::<i64>().map_err(|_| not_found(id))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn statuses_and_their_field_are_bounded() {
        let long_field = "x".repeat(5000);
        let s = bounded(invalid_field(&long_field, format!("{long_field}: unknown key")));
        assert_eq!(s.code(), tonic::Code::InvalidArgument);
        assert!(s.message().len() < 1024);
        let field = s.metadata().get(FIELD_KEY).unwrap().to_str().unwrap();
        assert!(field.len() < 256 && field.starts_with("xxx"), "{field}");
        let whole = bounded(invalid_field("mesh.cell", "mesh.cell: too small".into()));
        assert_eq!(whole.metadata().get(FIELD_KEY).unwrap(), "mesh.cell");
        assert!(not_found(&"9".repeat(10_000)).message().len() < 400);
    }
}
