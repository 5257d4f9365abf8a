//! `mpflow health`: asks a server's standard gRPC health service whether it
//! serves, and exits 0 if it does. The container health check uses it, so
//! the image needs no separate probe binary.

use std::path::PathBuf;
use std::time::Duration;

use clap::Args;
use tonic::transport::{Certificate, ClientTlsConfig};
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;
use tonic_health::pb::HealthCheckRequest;

/// Flags of `mpflow health`.
#[derive(Args, Debug, Clone)]
pub struct HealthArgs {
    /// Server address.
    #[arg(long, env = "MPFLOW_HEALTH_ADDR", default_value = "127.0.0.1:50051")]
    pub addr: String,
    /// Service to ask about; empty asks about the server as a whole.
    #[arg(long, default_value = "mpflow.v1.Simulations")]
    pub service: String,
    /// Give up after this many seconds.
    #[arg(long, default_value_t = 3.0)]
    pub timeout: f64,
    /// PEM certificate of the CA (or the self-signed certificate) to trust:
    /// ask over TLS, as a server started with --tls-cert needs.
    #[arg(long, env = "MPFLOW_HEALTH_TLS_CA")]
    pub tls_ca: Option<PathBuf>,
    /// The name the server's certificate must carry (with --tls-ca).
    #[arg(long, env = "MPFLOW_HEALTH_TLS_DOMAIN", default_value = "localhost")]
    pub tls_domain: String,
}

/// Why the probe failed.
#[derive(Debug, thiserror::Error)]
pub enum ProbeError {
    /// No connection.
    #[error("cannot connect to {addr}: {source}")]
    Connect {
        /// Address.
        addr: String,
        /// Cause.
        source: tonic::transport::Error,
    },
    /// The call failed.
    #[error("health check failed: {0}")]
    Call(#[from] tonic::Status),
    /// The answer was not SERVING.
    #[error("the server is not serving ({0:?})")]
    NotServing(ServingStatus),
    /// Too slow.
    #[error("no answer within the timeout")]
    Timeout,
    /// The CA certificate could not be read.
    #[error("reading --tls-ca {path}: {source}")]
    Ca {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
}

/// Runs the probe.
pub async fn probe(args: &HealthArgs) -> Result<(), ProbeError> {
    let call = async {
        let scheme = if args.tls_ca.is_some() { "https" } else { "http" };
        let connect_error = |source| ProbeError::Connect { addr: args.addr.clone(), source };
        let mut endpoint =
            tonic::transport::Endpoint::from_shared(format!("{scheme}://{}", args.addr)).map_err(connect_error)?;
        if let Some(path) = &args.tls_ca {
            let pem = std::fs::read(path).map_err(|source| ProbeError::Ca { path: path.clone(), source })?;
            let tls = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(pem)).domain_name(&args.tls_domain);
            endpoint = endpoint.tls_config(tls).map_err(connect_error)?;
        }
        let channel = endpoint.connect().await.map_err(connect_error)?;
        let mut client = HealthClient::new(channel);
        let status = client.check(HealthCheckRequest { service: args.service.clone() }).await?.into_inner().status();
        match status {
            ServingStatus::Serving => Ok(()),
            other => Err(ProbeError::NotServing(other)),
        }
    };
    tokio::time::timeout(Duration::from_secs_f64(args.timeout.max(0.1)), call).await.map_err(|_| ProbeError::Timeout)?
}

/// `mpflow health` at the binary's edge.
pub fn run_blocking(args: HealthArgs) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    runtime.block_on(probe(&args))?;
    println!("SERVING");
    Ok(())
}
