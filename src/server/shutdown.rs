//! Waiting for the signal to stop.
//!
//! `tokio::signal::ctrl_c` only sees SIGINT; containers and service managers
//! stop a process with SIGTERM, so both are awaited. What happens next is in
//! [`super::serve`]: the listener stops accepting, running jobs are cancelled
//! through their flags and re-queued, watch streams end with UNAVAILABLE, and
//! the process exits within the shutdown grace period.

/// Resolves at the first SIGINT or SIGTERM.
pub async fn signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(e) => {
                tracing::warn!("cannot listen for SIGTERM ({e}); only SIGINT stops the server");
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}
