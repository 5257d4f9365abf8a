//! Optional bearer-token check on the Simulations API.
//!
//! With `--token` set, every call must carry the metadata
//! `authorization: Bearer TOKEN` (the scheme in any letter case, as RFC 7235
//! has it); others get `UNAUTHENTICATED`. It runs before the method, so an
//! unauthenticated call never reaches the planner or the database. Health and
//! reflection stay open so that orchestrators and grpcurl can discover the
//! server. A tonic interceptor is synchronous, which is all a header
//! comparison needs (anything async would be a tower layer).

use std::sync::Arc;

use tonic::service::Interceptor;
use tonic::{Request, Status};

/// The interceptor; `None` lets every call through.
#[derive(Clone, Debug, Default)]
pub struct BearerAuth {
    token: Option<Arc<str>>,
}

impl BearerAuth {
    /// Checks for `token`, or nothing when `None`.
    pub fn new(token: Option<&str>) -> BearerAuth {
        BearerAuth { token: token.map(Arc::from) }
    }
}

/// Equal in time independent of where the first difference is.
fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

impl Interceptor for BearerAuth {
    fn call(&mut self, req: Request<()>) -> Result<Request<()>, Status> {
        let Some(expected) = &self.token else { return Ok(req) };
        let given = req.metadata().get("authorization").and_then(|v| v.to_str().ok());
        let token = given.and_then(|v| {
            let (scheme, rest) = v.trim_start().split_once(' ')?;
            scheme.eq_ignore_ascii_case("bearer").then_some(rest)
        });
        match token {
            Some(t) if t.len() > super::limits::TOKEN => Err(Status::unauthenticated(format!(
                "the bearer token is over the limit of {} bytes",
                super::limits::TOKEN
            ))),
            Some(t) if same(t.trim().as_bytes(), expected.as_bytes()) => Ok(req),
            Some(_) => Err(Status::unauthenticated("the bearer token is wrong")),
            None => Err(Status::unauthenticated(
                "this server requires a token: send the metadata `authorization: Bearer TOKEN`",
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with(header: Option<&str>) -> Request<()> {
        let mut r = Request::new(());
        if let Some(h) = header {
            r.metadata_mut().insert("authorization", h.parse().unwrap());
        }
        r
    }

    #[test]
    fn checks_the_token() {
        let mut open = BearerAuth::new(None);
        assert!(open.call(with(None)).is_ok());
        let mut auth = BearerAuth::new(Some("s3cret"));
        for good in ["Bearer s3cret", "bearer s3cret", "BEARER s3cret", "Bearer  s3cret "] {
            assert!(auth.call(with(Some(good))).is_ok(), "{good}");
        }
        let huge = format!("Bearer {}", "x".repeat(5000));
        for bad in [None, Some("Bearer nope"), Some("s3cret"), Some("Bearer s3cre"), Some("Basic s3cret"), Some(&huge)]
        {
            assert_eq!(auth.call(with(bad)).unwrap_err().code(), tonic::Code::Unauthenticated);
        }
    }
}
