//! The trial state machine, as pure functions of a trial, the request and the time.
//!
//! ```text
//!   Suggest ──► PENDING ──Report(value)──► COMPLETED
//!                 │  ▲ ──Report(failure)─► FAILED
//!   lease passes  │  │ Suggest by the same worker / Heartbeat: lease renewed
//!                 ▼  │
//!               STALE ──Report──► COMPLETED / FAILED   (a late result is still welcome)
//! ```
//!
//! A report is final: the same report again is an idempotent retry (answered OK), a
//! different one is a conflict. The service reads and writes the store around these
//! functions and holds the study's lock while it does; nothing here touches either, so every
//! transition has its own unit test.

use crate::error::ServiceError;
use crate::points::TrialValues;
use robopt_proto::v1 as pb;
use std::collections::HashMap;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// A protobuf timestamp of `time`.
pub fn timestamp(time: SystemTime) -> prost_types::Timestamp {
    let since = time.duration_since(UNIX_EPOCH).unwrap_or_default();
    prost_types::Timestamp { seconds: since.as_secs() as i64, nanos: since.subsec_nanos() as i32 }
}

fn to_system_time(ts: &prost_types::Timestamp) -> SystemTime {
    UNIX_EPOCH + Duration::new(ts.seconds.max(0) as u64, ts.nanos.clamp(0, 999_999_999) as u32)
}

fn is(trial: &pb::Trial, state: pb::TrialState) -> bool {
    trial.state == state as i32
}

/// Applies lease expiry: a PENDING trial past its lease is STALE. Returns whether it changed.
pub fn expire(trial: &mut pb::Trial, now: SystemTime) -> bool {
    let expired = is(trial, pb::TrialState::Pending)
        && trial.lease_expire_time.as_ref().is_some_and(|ts| to_system_time(ts) <= now);
    if expired {
        trial.state = pb::TrialState::Stale as i32;
    }
    expired
}

/// What a Suggest does to the study's PENDING trials before it proposes anything.
#[derive(Debug, Default, PartialEq)]
pub struct Renewal {
    /// Up to `count` trials the worker already held, with their leases renewed: affinity
    /// gives a restarted worker its trials back.
    pub leased: Vec<pb::Trial>,
    /// Every trial whose stored form changed (expired ones, renewed ones).
    pub changed: Vec<pb::Trial>,
}

/// Expires the leases that have passed and renews up to `count` of `worker_id`'s, in id order.
/// `pending` are the trials stored as PENDING; they come back with expiry applied.
pub fn expire_and_renew(
    pending: &mut [pb::Trial],
    worker_id: &str,
    count: usize,
    now: SystemTime,
    lease: Duration,
) -> Renewal {
    let mut renewal = Renewal::default();
    let lease_expire_time = Some(timestamp(now + lease));
    for trial in pending.iter_mut() {
        if expire(trial, now) {
            renewal.changed.push(trial.clone());
        } else if renewal.leased.len() < count
            && is(trial, pb::TrialState::Pending)
            && trial.worker_id == worker_id
        {
            trial.lease_expire_time = lease_expire_time;
            renewal.leased.push(trial.clone());
            renewal.changed.push(trial.clone());
        }
    }
    renewal
}

/// A new PENDING trial leased to `worker_id`.
pub fn new_pending(
    id: u64,
    study: &str,
    values: TrialValues,
    worker_id: &str,
    now: SystemTime,
    lease: Duration,
) -> pb::Trial {
    pb::Trial {
        id,
        study: study.to_string(),
        state: pb::TrialState::Pending as i32,
        parameters: values.parameters,
        categories: values.categories,
        worker_id: worker_id.to_string(),
        lease_expire_time: Some(timestamp(now + lease)),
        create_time: Some(timestamp(now)),
        ..Default::default()
    }
}

/// What a Report does to its trial.
#[derive(Debug, PartialEq)]
pub enum ReportEffect {
    /// Store this trial; `completes` says whether it adds an observation to the study.
    Finish {
        /// The trial with its outcome.
        trial: pb::Trial,
        /// A value (COMPLETED), not a failure.
        completes: bool,
    },
    /// The trial already holds exactly this report: an idempotent retry, answered with it.
    Retry(pb::Trial),
}

/// The effect of reporting `outcome` (with its executed parameters and metadata) on `trial`:
/// PENDING and STALE trials finish; a finished trial accepts only the identical report again.
pub fn report(
    trial: &pb::Trial,
    outcome: &pb::report_request::Outcome,
    executed_parameters: &HashMap<String, f64>,
    metadata: &HashMap<String, String>,
    now: SystemTime,
) -> Result<ReportEffect, ServiceError> {
    let (state, value, failure_reason) = match outcome {
        pb::report_request::Outcome::Value(v) => (pb::TrialState::Completed, Some(*v), String::new()),
        pb::report_request::Outcome::Failure(f) => (pb::TrialState::Failed, None, f.reason.clone()),
    };
    if is(trial, pb::TrialState::Completed) || is(trial, pb::TrialState::Failed) {
        let identical = is(trial, state)
            && trial.value.map(f64::to_bits) == value.map(f64::to_bits)
            && trial.failure_reason == failure_reason
            && &trial.executed_parameters == executed_parameters
            && &trial.metadata == metadata;
        return if identical {
            Ok(ReportEffect::Retry(trial.clone()))
        } else {
            Err(ServiceError::ConflictingReport {
                study: trial.study.clone(),
                trial_id: trial.id,
                stored: outcome_description(trial),
            })
        };
    }
    let mut finished = trial.clone();
    finished.state = state as i32;
    finished.value = value;
    finished.failure_reason = failure_reason;
    finished.executed_parameters = executed_parameters.clone();
    finished.metadata = metadata.clone();
    finished.complete_time = Some(timestamp(now));
    Ok(ReportEffect::Finish { trial: finished, completes: value.is_some() })
}

fn outcome_description(trial: &pb::Trial) -> String {
    match trial.value {
        Some(value) if is(trial, pb::TrialState::Completed) => format!("COMPLETED with value {value}"),
        _ => format!("FAILED with reason {:?}", trial.failure_reason),
    }
}

/// What a Heartbeat does to its trial.
#[derive(Debug)]
pub enum HeartbeatEffect {
    /// The lease was renewed: store and return this trial.
    Renewed(pb::Trial),
    /// The lease had passed: store this (now STALE) trial, then refuse with the error.
    Expired(pb::Trial, ServiceError),
}

/// The effect of `worker_id`'s heartbeat on `trial`: only the holder of a live lease renews it.
pub fn heartbeat(
    trial: &pb::Trial,
    worker_id: &str,
    now: SystemTime,
    lease: Duration,
) -> Result<HeartbeatEffect, ServiceError> {
    let mut trial = trial.clone();
    if expire(&mut trial, now) {
        let refusal = ServiceError::FailedPrecondition(format!(
            "trial {} lease expired (it is STALE); report its result anyway, or ask Suggest for a new trial",
            trial.id
        ));
        return Ok(HeartbeatEffect::Expired(trial, refusal));
    }
    if !is(&trial, pb::TrialState::Pending) {
        return Err(ServiceError::FailedPrecondition(format!(
            "trial {} is {}, not PENDING; only pending trials have leases",
            trial.id,
            pb::TrialState::try_from(trial.state).map(|s| s.as_str_name()).unwrap_or("UNKNOWN")
        )));
    }
    if trial.worker_id != worker_id {
        return Err(ServiceError::FailedPrecondition(format!(
            "trial {} is leased to worker {:?}, not {:?}",
            trial.id, trial.worker_id, worker_id
        )));
    }
    trial.lease_expire_time = Some(timestamp(now + lease));
    Ok(HeartbeatEffect::Renewed(trial))
}

#[cfg(test)]
mod tests {
    use super::*;
    use pb::report_request::Outcome;
    use pb::TrialState::{Completed, Failed, Pending, Stale};

    const LEASE: Duration = Duration::from_secs(60);

    fn at(seconds: u64) -> SystemTime {
        UNIX_EPOCH + Duration::from_secs(1_000_000 + seconds)
    }

    fn leased(id: u64, worker: &str, until: u64) -> pb::Trial {
        let mut trial = new_pending(
            id,
            "s",
            TrialValues { parameters: HashMap::from([("x".into(), 0.5)]), ..Default::default() },
            worker,
            at(0),
            LEASE,
        );
        trial.lease_expire_time = Some(timestamp(at(until)));
        trial
    }

    fn state(trial: &pb::Trial) -> pb::TrialState {
        pb::TrialState::try_from(trial.state).expect("valid state")
    }

    #[test]
    fn a_lease_expires_at_its_deadline_and_only_pending_trials_expire() {
        let mut trial = leased(1, "w", 10);
        assert!(!expire(&mut trial, at(9)));
        assert_eq!(state(&trial), Pending);
        assert!(expire(&mut trial, at(10)));
        assert_eq!(state(&trial), Stale);
        assert!(!expire(&mut trial, at(11)), "STALE stays STALE, reported once");
        let mut done = leased(2, "w", 10);
        done.state = Completed as i32;
        assert!(!expire(&mut done, at(100)));
        assert_eq!(state(&done), Completed);
    }

    #[test]
    fn suggest_expires_passed_leases_and_renews_up_to_count_of_the_workers_own() {
        let mut pending = vec![
            leased(1, "a", 5),
            leased(2, "a", 50),
            leased(3, "b", 50),
            leased(4, "a", 50),
            leased(5, "a", 50),
        ];
        let renewal = expire_and_renew(&mut pending, "a", 2, at(10), LEASE);
        let ids = |trials: &[pb::Trial]| trials.iter().map(|t| t.id).collect::<Vec<_>>();
        assert_eq!(ids(&renewal.leased), [2, 4], "the worker's own, in id order, at most count");
        assert_eq!(ids(&renewal.changed), [1, 2, 4], "the expired one and the renewed ones");
        assert_eq!(state(&pending[0]), Stale);
        for trial in &renewal.leased {
            assert_eq!(trial.lease_expire_time, Some(timestamp(at(10) + LEASE)));
        }
        assert_eq!(pending[4].lease_expire_time, Some(timestamp(at(50))), "beyond count: untouched");
        assert_eq!(expire_and_renew(&mut pending, "c", 3, at(10), LEASE), Renewal::default());
    }

    #[test]
    fn a_report_finishes_pending_and_stale_trials_and_counts_only_values() {
        let executed = HashMap::from([("x".to_string(), 0.51)]);
        let metadata = HashMap::from([("robot".to_string(), "r2".to_string())]);
        for start in [Pending, Stale] {
            let mut trial = leased(7, "w", 10);
            trial.state = start as i32;
            let Ok(ReportEffect::Finish { trial: done, completes }) =
                report(&trial, &Outcome::Value(1.5), &executed, &metadata, at(20))
            else {
                panic!("a {start:?} trial takes a report")
            };
            assert!(completes);
            assert_eq!((state(&done), done.value), (Completed, Some(1.5)));
            assert_eq!((done.executed_parameters, done.metadata), (executed.clone(), metadata.clone()));
            assert_eq!(done.complete_time, Some(timestamp(at(20))));
        }
        let failure = Outcome::Failure(pb::Failure { reason: "fell over".into() });
        let Ok(ReportEffect::Finish { trial: failed, completes }) =
            report(&leased(8, "w", 10), &failure, &HashMap::new(), &HashMap::new(), at(1))
        else {
            panic!("a failure finishes the trial")
        };
        assert!(!completes, "a failure adds no observation");
        assert_eq!((state(&failed), failed.failure_reason.as_str()), (Failed, "fell over"));
    }

    #[test]
    fn a_finished_trial_takes_the_identical_report_again_and_refuses_any_other() {
        let (none, no_metadata) = (HashMap::new(), HashMap::new());
        let Ok(ReportEffect::Finish { trial: done, .. }) =
            report(&leased(3, "w", 10), &Outcome::Value(2.0), &none, &no_metadata, at(1))
        else {
            panic!("first report")
        };
        assert_eq!(
            report(&done, &Outcome::Value(2.0), &none, &no_metadata, at(5)).ok(),
            Some(ReportEffect::Retry(done.clone()))
        );
        let different_value = report(&done, &Outcome::Value(2.5), &none, &no_metadata, at(5));
        assert!(matches!(different_value, Err(ServiceError::ConflictingReport { trial_id: 3, .. })));
        let executed = HashMap::from([("x".to_string(), 0.4)]);
        let different_executed = report(&done, &Outcome::Value(2.0), &executed, &no_metadata, at(5));
        assert!(matches!(different_executed, Err(ServiceError::ConflictingReport { .. })));
        let failure = Outcome::Failure(pb::Failure { reason: "late".into() });
        let Err(err) = report(&done, &failure, &none, &no_metadata, at(5)) else { panic!("conflict") };
        assert!(err.to_string().contains("COMPLETED with value 2"), "{err}");
    }

    #[test]
    fn only_the_holder_of_a_live_lease_renews_it() {
        let trial = leased(4, "w", 10);
        let Ok(HeartbeatEffect::Renewed(renewed)) = heartbeat(&trial, "w", at(5), LEASE) else {
            panic!("the holder renews its live lease")
        };
        assert_eq!(renewed, pb::Trial { lease_expire_time: Some(timestamp(at(5) + LEASE)), ..trial.clone() });
        let Err(ServiceError::FailedPrecondition(other)) = heartbeat(&trial, "v", at(5), LEASE) else {
            panic!("another worker's heartbeat is refused")
        };
        assert!(other.contains("leased to worker \"w\""), "{other}");
        let Ok(HeartbeatEffect::Expired(stale, ServiceError::FailedPrecondition(why))) =
            heartbeat(&trial, "w", at(10), LEASE)
        else {
            panic!("a passed lease is not renewed")
        };
        assert_eq!(state(&stale), Stale, "stored as STALE");
        assert!(why.contains("report its result anyway"), "{why}");
        let mut done = trial;
        done.state = Completed as i32;
        assert!(matches!(heartbeat(&done, "w", at(5), LEASE), Err(ServiceError::FailedPrecondition(_))));
    }
}
