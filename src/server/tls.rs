//! TLS for the gRPC listener: `--tls-cert` and `--tls-key` name PEM files,
//! read once at start-up into the identity tonic's rustls acceptor serves.
//!
//! With TLS on, a bearer token (`--token`) travels encrypted; without it the
//! token is readable by anyone on the path, so use both on any network that
//! is not the loopback. The crypto is rustls with the *ring* provider (tonic's
//! `tls-ring` feature), the same one sqlx uses for PostgreSQL's `sslmode`.

use std::path::{Path, PathBuf};

use tonic::transport::Identity;

use super::config::TlsFiles;

/// Why the certificate or key could not be used.
#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    /// A file could not be read.
    #[error("reading {what} {path}: {source}")]
    Read {
        /// "--tls-cert" or "--tls-key".
        what: &'static str,
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A file is not PEM.
    #[error("{what} {path}: not a PEM file (expected \"-----BEGIN …\")")]
    NotPem {
        /// "--tls-cert" or "--tls-key".
        what: &'static str,
        /// The file.
        path: PathBuf,
    },
}

fn read(what: &'static str, path: &Path) -> Result<Vec<u8>, TlsError> {
    let bytes = std::fs::read(path).map_err(|source| TlsError::Read { what, path: path.into(), source })?;
    if !bytes.windows(11).any(|w| w == b"-----BEGIN ") {
        return Err(TlsError::NotPem { what, path: path.into() });
    }
    Ok(bytes)
}

/// Reads the certificate chain and key.
pub fn load(files: &TlsFiles) -> Result<Identity, TlsError> {
    let cert = read("--tls-cert", &files.cert)?;
    let key = read("--tls-key", &files.key)?;
    Ok(Identity::from_pem(cert, key))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_and_non_pem_files_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let junk = dir.path().join("junk.pem");
        std::fs::write(&junk, "not a certificate").unwrap();
        let files = TlsFiles { cert: dir.path().join("missing.pem"), key: junk.clone() };
        assert!(load(&files).unwrap_err().to_string().contains("--tls-cert"));
        let files = TlsFiles { cert: junk.clone(), key: junk };
        assert!(load(&files).unwrap_err().to_string().contains("not a PEM file"));
    }
}
