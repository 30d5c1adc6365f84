//! The study's answer: what GetRecommendation sends, and the history of it that every model
//! fit appends to (ListRecommendations, the dashboard's convergence plot).

use crate::error::ServiceError;
use crate::model_cache::{CachedModel, EngineParts};
use crate::points::trial_values;
use crate::store::{Store, StudyRecord};
use robopt_proto::v1 as pb;

/// The recommendation `cached` (a model of `record`'s data) gives, in the objective's units
/// and orientation, with the recommended trial's parameters, or the untried point's when
/// the model recommends one (`trial_id` then names the trial whose neighbourhood it refines).
pub async fn answer(
    store: &Store,
    record: &StudyRecord,
    parts: &EngineParts,
    cached: &CachedModel,
) -> Result<pb::Recommendation, ServiceError> {
    let maximize = parts.maximize;
    let name = &record.name;
    let recommendation = cached.model.recommend().ok_or_else(|| {
        ServiceError::FailedPrecondition(format!("study {name:?} has no completed trials yet"))
    })?;
    let trial_id = *cached.trial_ids.get(recommendation.index).ok_or_else(|| {
        ServiceError::Internal(format!(
            "recommendation index {} outside the {} observations",
            recommendation.index,
            cached.trial_ids.len()
        ))
    })?;
    let trial = store
        .trial(record.id, trial_id)
        .await?
        .ok_or(ServiceError::TrialNotFound { study: name.to_string(), trial_id })?;
    let orient = |v: f64| if maximize { -v } else { v };
    let (parameters, categories) = match &recommendation.point {
        Some(point) => {
            let values = trial_values(&parts.space, &parts.space.to_user(point));
            (values.parameters, values.categories)
        }
        None => (trial.parameters, trial.categories),
    };
    Ok(pb::Recommendation {
        trial_id,
        parameters,
        categories,
        robust_value: recommendation.robust_value.map(orient),
        observed_value: trial.value.unwrap_or(f64::NAN),
        method: recommendation.method.name().to_string(),
        robust_std_dev: recommendation.robust_std_dev,
    })
}

/// Appends the answer of a fit of `record` (read when the fit read its data) to the study's
/// history. A failure is logged, never raised: the history must not cost a study its fit.
pub async fn record_fit(store: &Store, record: &StudyRecord, parts: &EngineParts, fitted: &CachedModel) {
    let recorded = async {
        let recommendation = answer(store, record, parts, fitted).await?;
        let snapshot = pb::RecommendationSnapshot {
            completed_trials: record.completed_count,
            time: Some(prost_types::Timestamp::from(std::time::SystemTime::now())),
            recommendation: Some(recommendation),
        };
        store.record_recommendation(record, fitted.data_version, &snapshot).await?;
        Ok::<_, ServiceError>(())
    }
    .await;
    if let Err(error) = recorded {
        tracing::warn!(study = %record.name, %error, "the fit's recommendation was not recorded");
    }
}
