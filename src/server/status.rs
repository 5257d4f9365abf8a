//! Errors as gRPC statuses, with messages a person can act on.
//!
//! | error | status |
//! |---|---|
//! | a bad scene, override or request field ([`CaseError`]) | `INVALID_ARGUMENT`, naming the field and the allowed range |
//! | an unknown job id | `NOT_FOUND` |
//! | the queue is full | `RESOURCE_EXHAUSTED` |
//! | a result of an unfinished job, a cancel of a finished one | `FAILED_PRECONDITION` |
//! | the server is stopping | `UNAVAILABLE` (retry against the restarted server) |
//! | a database failure ([`StoreError`]) | `INTERNAL` (logged) |
//!
//! A bad scene's field is also sent as the `mpflow-field` response metadata,
//! for clients that want to highlight it.

use tonic::Status;

use super::case_spec::CaseError;
use super::store::StoreError;

/// A refused case.
pub fn invalid_case(e: &CaseError) -> Status {
    let mut status = Status::invalid_argument(e.to_string());
    if let Some(field) = e.field() {
        if let Ok(v) = field.parse() {
            status.metadata_mut().insert("mpflow-field", v);
        }
    }
    status
}

/// A database failure: logged here, reported without internals.
pub fn internal(e: StoreError) -> Status {
    tracing::error!("{e}");
    Status::internal(format!("the job database failed: {e}"))
}

/// An unknown job.
pub fn not_found(id: &str) -> Status {
    Status::not_found(format!("no job with id {id:?} (ListJobs shows the known ones)"))
}

/// The server is stopping.
pub fn shutting_down() -> Status {
    Status::unavailable("the server is shutting down; retry when it is back")
}

/// Parses a job id from a request.
pub fn job_id(id: &str) -> Result<i64, Status> {
    let id = id.trim();
    if id.is_empty() {
        return Err(Status::invalid_argument("id: required (the id returned by SubmitCase)"));
    }
    id.parse::<i64>().map_err(|_| not_found(id))
}
