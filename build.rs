//! Generates the gRPC code of `proto/mpflow/v1/simulations.proto` without a
//! system `protoc`: protox parses the proto files in pure Rust, the encoded
//! descriptor set goes to `OUT_DIR` for server reflection, and
//! tonic-prost-build turns it into messages, a client and a server trait.

use std::path::PathBuf;

use prost::Message;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=proto");
    // `sqlx::migrate!` embeds migrations/ at compile time: rebuild when they change.
    println!("cargo:rerun-if-changed=migrations");
    let fds = protox::compile(["mpflow/v1/simulations.proto"], ["proto"])?;
    let out = PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(out.join("mpflow_descriptor.bin"), fds.encode_to_vec())?;
    tonic_prost_build::configure().compile_fds(fds)?;
    Ok(())
}
