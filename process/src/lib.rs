//! What robopt's binaries share at the process edge. `robopt-server` drains and flushes on
//! the first signal; `robopt-worker` finishes and reports its running evaluations on the
//! first and exits on a second; `robopt experiment` keeps its finished runs and says how to
//! resume. All of them wait for the same thing: [`shutdown_signal`].

/// Completes on SIGINT (Ctrl-C) or, on Unix, SIGTERM (what `kill`, systemd and Kubernetes
/// send). `who` names the process in the warning logged when SIGTERM cannot be watched (then
/// only SIGINT stops it). Each call installs its own listeners, so calling it again after it
/// completed waits for the next signal.
pub async fn shutdown_signal(who: &str) {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match signal(SignalKind::terminate()) {
            Ok(mut terminate) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = terminate.recv() => {}
                }
            }
            Err(error) => {
                tracing::warn!(%error, "cannot listen for SIGTERM; only SIGINT stops the {who}");
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = who;
        let _ = tokio::signal::ctrl_c().await;
    }
}

#[cfg(all(test, unix))]
mod tests {
    use super::*;
    use std::time::Duration;

    /// SIGTERM to this process completes the wait, and only then.
    #[tokio::test]
    async fn sigterm_completes_the_wait() {
        let waiting = tokio::spawn(shutdown_signal("test"));
        // Give the listener time to be installed, and check nothing completed it yet.
        tokio::time::sleep(Duration::from_millis(100)).await;
        assert!(!waiting.is_finished());
        // SAFETY: sends SIGTERM to this process, whose handler tokio installed above (so the
        // default action, termination, does not run).
        assert_eq!(unsafe { libc::kill(libc::getpid(), libc::SIGTERM) }, 0);
        tokio::time::timeout(Duration::from_secs(5), waiting).await.expect("completes").expect("joins");
    }
}
