//! Shutdown: the signal that starts it, and the one type everything else
//! waits on.
//!
//! Modelled on tokio's mini-redis (`src/shutdown.rs`): a [`Shutdown`] is a
//! listener that tasks hold and ask ([`Shutdown::is_shutdown`]) or await
//! ([`Shutdown::recv`]); a [`Trigger`] is the one place that begins shutdown.
//! Unlike mini-redis's broadcast channel this wraps a [`tokio::sync::watch`],
//! so a listener made after shutdown began still sees it at once.
//!
//! `tokio::signal::ctrl_c` only sees SIGINT; containers and service managers
//! stop a process with SIGTERM, so [`signal`] awaits both. What happens next
//! is in [`super::Shared::begin_shutdown`]: the listener stops accepting,
//! running jobs are cancelled through their flags and re-queued, watch streams
//! end with UNAVAILABLE, and the process exits within the shutdown grace period.

use tokio::sync::watch;

/// Begins shutdown; held once, by the server's shared state.
#[derive(Debug)]
pub struct Trigger {
    tx: watch::Sender<bool>,
}

impl Default for Trigger {
    fn default() -> Trigger {
        Trigger { tx: watch::Sender::new(false) }
    }
}

impl Trigger {
    /// Marks the server as shutting down. Returns `true` the first time only.
    pub fn fire(&self) -> bool {
        !self.tx.send_replace(true)
    }

    /// A new listener.
    pub fn subscribe(&self) -> Shutdown {
        let rx = self.tx.subscribe();
        let is_shutdown = *rx.borrow();
        Shutdown { is_shutdown, rx }
    }
}

/// Listens for shutdown: ask with [`is_shutdown`](Self::is_shutdown), wait with [`recv`](Self::recv).
#[derive(Debug, Clone)]
pub struct Shutdown {
    is_shutdown: bool,
    rx: watch::Receiver<bool>,
}

impl Shutdown {
    /// Whether shutdown has begun (as of the last look).
    pub fn is_shutdown(&self) -> bool {
        self.is_shutdown || *self.rx.borrow()
    }

    /// Resolves once shutdown has begun (at once if it already has).
    pub async fn recv(&mut self) {
        if self.is_shutdown {
            return;
        }
        // An error means the trigger is gone, which only happens as the server ends.
        let _ = self.rx.wait_for(|s| *s).await;
        self.is_shutdown = true;
    }
}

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

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn listeners_see_shutdown_early_and_late() {
        let trigger = Trigger::default();
        let mut early = trigger.subscribe();
        assert!(!early.is_shutdown());
        let waiter = tokio::spawn(async move {
            early.recv().await;
            early.is_shutdown()
        });
        assert!(trigger.fire());
        assert!(!trigger.fire(), "only the first call begins shutdown");
        assert!(waiter.await.unwrap());
        let mut late = trigger.subscribe();
        assert!(late.is_shutdown());
        late.recv().await;
    }
}
