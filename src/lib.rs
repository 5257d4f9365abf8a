//! `mpflow`: the CLI's case loading and the gRPC job service (`mpflow serve`).
//!
//! The solver itself lives in the `mpflow-solver` crate and knows nothing of
//! this; [`server`] wraps it in a queue, a database and a gRPC API.

pub mod case;
pub mod server;
