//! gRPC health that tells the truth about storage.
//!
//! A load balancer or an evaluator fleet reads `grpc.health.v1.Health` to decide where to send
//! work. A server whose store cannot make writes durable must not say SERVING: every Report it
//! took would fail (and a worker would retry elsewhere or later). [`follow_storage`] turns the
//! overall status ("") and the Optimizer's NOT_SERVING on the first failed flush — a client's or
//! its own periodic probe, which catches faults while no client writes — and back to SERVING
//! once a flush succeeds again. Shutdown turns both NOT_SERVING for good (see [`crate::run`]).

use crate::store::Store;
use std::time::Duration;
use tonic::server::NamedService;
use tonic_health::server::HealthReporter;
use tonic_health::ServingStatus;

/// The services whose health follows storage: the server as a whole and the Optimizer.
fn names() -> [&'static str; 2] {
    ["", <robopt_proto::v1::optimizer_server::OptimizerServer<crate::service::OptimizerService> as NamedService>::NAME]
}

/// Sets every followed service to `status`.
pub async fn set_all(reporter: &HealthReporter, status: ServingStatus) {
    for name in names() {
        reporter.set_service_status(name, status).await;
    }
}

/// Follows the store's flush outcomes and probes it every `probe_every`, keeping `reporter`
/// in step. Runs until the store's flusher stops; abort it at shutdown.
pub async fn follow_storage(store: Store, reporter: HealthReporter, probe_every: Duration) {
    let mut failures = store.flush_failures();
    let mut probe = tokio::time::interval(probe_every);
    probe.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut serving = true;
    loop {
        let fault = tokio::select! {
            _ = probe.tick() => store.probe().await.err().map(|err| err.to_string()),
            changed = failures.changed() => {
                if changed.is_err() {
                    return;
                }
                failures.borrow_and_update().clone()
            }
        };
        match (serving, fault) {
            (true, Some(fault)) => {
                tracing::error!(%fault, "storage cannot make writes durable: health NOT_SERVING");
                set_all(&reporter, ServingStatus::NotServing).await;
                serving = false;
            }
            (false, None) => {
                tracing::info!("storage flushes again: health SERVING");
                set_all(&reporter, ServingStatus::Serving).await;
                serving = true;
            }
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;
    use tonic_health::pb::health_server::Health;
    use tonic_health::pb::{health_check_response, HealthCheckRequest};
    use tonic_health::server::HealthService;

    async fn status(health: &HealthService, service: &str) -> i32 {
        let request = tonic::Request::new(HealthCheckRequest { service: service.into() });
        health.check(request).await.expect("registered").into_inner().status
    }

    async fn wait_for(health: &HealthService, wanted: health_check_response::ServingStatus) {
        // A deadline, not a count of polls: a loaded machine must not turn a wait into a failure.
        let deadline = std::time::Instant::now() + Duration::from_secs(60);
        while std::time::Instant::now() < deadline {
            if status(health, "").await == wanted as i32 && status(health, names()[1]).await == wanted as i32
            {
                return;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        panic!("health never became {wanted:?}");
    }

    #[tokio::test]
    async fn health_turns_not_serving_while_flushes_fail_and_back_when_they_recover() {
        use health_check_response::ServingStatus::{NotServing, Serving};
        let dir = tempfile::tempdir().expect("tempdir");
        let failing = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&failing);
        let flush = Box::new(move || {
            if flag.load(Ordering::SeqCst) {
                Err("injected: No space left on device".to_string())
            } else {
                Ok(())
            }
        });
        let store = Store::open_with_flush(dir.path(), flush).expect("store");
        let reporter = HealthReporter::new();
        set_all(&reporter, ServingStatus::Serving).await;
        let health = HealthService::from_health_reporter(reporter.clone());
        let follower = tokio::spawn(follow_storage(store.clone(), reporter, Duration::from_millis(20)));
        wait_for(&health, Serving).await;

        failing.store(true, Ordering::SeqCst);
        // Caught by the probe alone: no client is writing.
        wait_for(&health, NotServing).await;
        assert!(store.flush().await.is_err(), "a client's flush fails too");

        failing.store(false, Ordering::SeqCst);
        wait_for(&health, Serving).await;
        store.flush().await.expect("flushes again");
        follower.abort();
    }
}
