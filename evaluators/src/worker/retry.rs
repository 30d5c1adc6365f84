//! Retrying RPCs the server refused for now, with exponential backoff and jitter
//! ([`robopt_client::Backoff`]). Most calls retry `UNAVAILABLE` only (shutting down,
//! restarting, not yet listening): resending an invalid or unauthorized request cannot help.
//! Report is idempotent, so a finished evaluation is resent on every transient status
//! ([`is_transient`]) until it lands or the server answers for good (the lease is gone, the
//! study was deleted): a worker never drops a result the server may not have.

use robopt_client::Backoff;
use std::future::Future;
use std::time::Duration;
use tokio::sync::watch;
use tonic::{Code, Status};

/// How many times, and how patiently, a worker retries an `UNAVAILABLE` RPC.
#[derive(Debug, Clone, PartialEq)]
pub struct RetryPolicy {
    /// Waits between attempts.
    pub backoff: Backoff,
    /// Retries after the first attempt before the status is returned.
    pub max_retries: u32,
}

impl Default for RetryPolicy {
    /// 100 ms doubling up to 10 s, 12 retries: about a minute and a half in all, enough to
    /// ride out a server restart without spinning against one that is gone.
    fn default() -> Self {
        RetryPolicy {
            backoff: Backoff {
                initial: Duration::from_millis(100),
                max: Duration::from_secs(10),
                multiplier: 2.0,
            },
            max_retries: 12,
        }
    }
}

impl RetryPolicy {
    /// The ceilings of the waits before each retry, in order (the actual waits are drawn in
    /// `[ceiling/2, ceiling]`).
    pub fn ceilings(&self) -> Vec<Duration> {
        (0..self.max_retries).map(|retry| self.backoff.ceiling(retry)).collect()
    }
}

/// Whether `status` is worth retrying: the server is (temporarily) unavailable, or the call
/// lost a race with another writer of the study and wrote nothing (ABORTED: replicas on one
/// database).
pub fn is_retryable(status: &Status) -> bool {
    matches!(status.code(), Code::Unavailable | Code::Aborted)
}

/// Whether an idempotent call (Report) should be resent after `status`: every status that
/// says the call may not have taken effect and a later one may — unavailable, deadline
/// exceeded, cancelled, unknown (a broken connection), resource exhausted (a full queue),
/// internal (a storage hiccup), aborted (a lost race with another replica's write).
pub fn is_transient(status: &Status) -> bool {
    matches!(
        status.code(),
        Code::Unavailable
            | Code::Aborted
            | Code::DeadlineExceeded
            | Code::Cancelled
            | Code::Unknown
            | Code::ResourceExhausted
            | Code::Internal
    )
}

impl RetryPolicy {
    /// The policy for Report: the same backoff, and patience for a long outage — about
    /// 15 minutes at the 10 s ceiling (the default lease is an hour; a longer outage loses the
    /// lease anyway).
    pub fn for_reports(&self) -> RetryPolicy {
        RetryPolicy { backoff: self.backoff.clone(), max_retries: self.max_retries.max(100) }
    }
}

/// Runs `operation` until it succeeds, fails with a status that is not retryable, or the
/// retries run out. With `stop` given, a stop request ends the waiting early (the last status
/// is returned), so a worker being shut down does not sit out a long backoff.
pub async fn with_retry<T, F, Fut, R>(
    policy: &RetryPolicy,
    rng: &mut R,
    stop: Option<&mut watch::Receiver<bool>>,
    operation: F,
) -> Result<T, Status>
where
    F: FnMut() -> Fut,
    Fut: Future<Output = Result<T, Status>>,
    R: rand::Rng + ?Sized,
{
    with_retry_on(policy, rng, stop, is_retryable, operation).await
}

/// As [`with_retry`], retrying the statuses `retryable` accepts.
pub async fn with_retry_on<T, F, Fut, R>(
    policy: &RetryPolicy,
    rng: &mut R,
    mut stop: Option<&mut watch::Receiver<bool>>,
    retryable: fn(&Status) -> bool,
    mut operation: F,
) -> Result<T, Status>
where
    F: FnMut() -> Fut,
    Fut: Future<Output = Result<T, Status>>,
    R: rand::Rng + ?Sized,
{
    let mut retry = 0;
    loop {
        let status = match operation().await {
            Ok(value) => return Ok(value),
            Err(status) => status,
        };
        if !retryable(&status) || retry >= policy.max_retries {
            return Err(status);
        }
        let delay = policy.backoff.delay(retry, rng);
        tracing::debug!(retry, ?delay, code = ?status.code(), message = status.message(), "retrying");
        match stop.as_deref_mut() {
            Some(stop) => {
                if *stop.borrow() {
                    return Err(status);
                }
                tokio::select! {
                    () = tokio::time::sleep(delay) => {}
                    _ = stop.wait_for(|stopping| *stopping) => return Err(status),
                }
            }
            None => tokio::time::sleep(delay).await,
        }
        retry += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::worker::noise::slot_rng;
    use std::sync::atomic::{AtomicU32, Ordering};

    #[test]
    fn default_schedule_doubles_from_100_ms_and_caps_at_10_s() {
        let ceilings = RetryPolicy::default().ceilings();
        let expected_ms = [100, 200, 400, 800, 1600, 3200, 6400, 10_000, 10_000, 10_000, 10_000, 10_000];
        assert_eq!(ceilings, expected_ms.map(Duration::from_millis).to_vec());
        let total: Duration = ceilings.iter().sum();
        assert!(total >= Duration::from_secs(60) && total <= Duration::from_secs(70), "{total:?}");
    }

    #[tokio::test(start_paused = true)]
    async fn unavailable_is_retried_until_it_succeeds_with_growing_waits() {
        let attempts = AtomicU32::new(0);
        let started = tokio::time::Instant::now();
        let value = with_retry(&RetryPolicy::default(), &mut slot_rng(0, 0), None, || async {
            if attempts.fetch_add(1, Ordering::SeqCst) < 3 {
                Err(Status::unavailable("restarting"))
            } else {
                Ok(42)
            }
        })
        .await;
        assert_eq!(value.unwrap(), 42);
        assert_eq!(attempts.load(Ordering::SeqCst), 4);
        // Three waits of at least half of 100, 200 and 400 ms, at most their sum.
        let waited = started.elapsed();
        assert!(waited >= Duration::from_millis(350) && waited <= Duration::from_millis(700), "{waited:?}");
    }

    #[tokio::test(start_paused = true)]
    async fn other_codes_are_final_and_retries_run_out() {
        let attempts = AtomicU32::new(0);
        let result: Result<(), Status> =
            with_retry(&RetryPolicy::default(), &mut slot_rng(0, 0), None, || async {
                attempts.fetch_add(1, Ordering::SeqCst);
                Err(Status::invalid_argument("bad"))
            })
            .await;
        assert_eq!(result.unwrap_err().code(), Code::InvalidArgument);
        assert_eq!(attempts.load(Ordering::SeqCst), 1);

        let policy = RetryPolicy { max_retries: 3, ..RetryPolicy::default() };
        let attempts = AtomicU32::new(0);
        let result: Result<(), Status> = with_retry(&policy, &mut slot_rng(0, 0), None, || async {
            attempts.fetch_add(1, Ordering::SeqCst);
            Err(Status::unavailable("down"))
        })
        .await;
        assert_eq!(result.unwrap_err().code(), Code::Unavailable);
        assert_eq!(attempts.load(Ordering::SeqCst), 4);
    }

    #[tokio::test(start_paused = true)]
    async fn a_stop_request_ends_the_backoff_wait() {
        let (stop_sender, mut stop) = watch::channel(false);
        let attempts = AtomicU32::new(0);
        let policy = RetryPolicy { max_retries: 100, ..RetryPolicy::default() };
        let mut rng = slot_rng(0, 0);
        let retrying = with_retry(&policy, &mut rng, Some(&mut stop), || async {
            attempts.fetch_add(1, Ordering::SeqCst);
            Err::<(), _>(Status::unavailable("down"))
        });
        let stopper = async {
            tokio::time::sleep(Duration::from_secs(3)).await;
            stop_sender.send(true).unwrap();
        };
        let (result, ()) = tokio::join!(retrying, stopper);
        assert_eq!(result.unwrap_err().code(), Code::Unavailable);
        // 3 s of virtual time covers only the first handful of waits, far from 100 retries.
        assert!(attempts.load(Ordering::SeqCst) < 10);
    }
}
