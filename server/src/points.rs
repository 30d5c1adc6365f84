//! Between the wire and the engine: parameter maps ↔ points, and a study's completed trials
//! as the engine's [`Dataset`].

use robopt_engine::space::{SearchSpace, UnitPoint, UserPoint};
use robopt_engine::strategy::{Dataset, Observation, MODEL_MAX_OBSERVATIONS};
use robopt_proto::v1 as pb;
use std::collections::{HashMap, HashSet};

/// The parameter map of a user point, by the space's parameter names.
pub fn parameters_map(space: &SearchSpace, x: &UserPoint) -> HashMap<String, f64> {
    space.parameters().iter().zip(&x.0).map(|(p, &v)| (p.name.clone(), v)).collect()
}

/// The user point of a parameter map, or what is missing/unknown.
pub fn user_point(space: &SearchSpace, values: &HashMap<String, f64>) -> Result<UserPoint, String> {
    let names: HashSet<&str> = space.parameters().iter().map(|p| p.name.as_str()).collect();
    if let Some(unknown) = values.keys().find(|k| !names.contains(k.as_str())) {
        return Err(format!("unknown parameter {unknown:?}; the study has {:?}", sorted(&names)));
    }
    let mut point = Vec::with_capacity(space.dim());
    for parameter in space.parameters() {
        match values.get(&parameter.name) {
            Some(&v) => point.push(v),
            None => return Err(format!("missing parameter {:?}", parameter.name)),
        }
    }
    Ok(UserPoint(point))
}

/// Where a trial ran, in the unit cube: its reported executed parameters, the intended value
/// for any parameter the worker left out. `None` when nothing was reported, or when a value
/// has no place in the cube (e.g. ≤ 0 on a log scale).
pub fn executed_point(
    space: &SearchSpace,
    intended: &UserPoint,
    executed: &HashMap<String, f64>,
) -> Option<UnitPoint> {
    if executed.is_empty() {
        return None;
    }
    let values = space
        .parameters()
        .iter()
        .zip(&intended.0)
        .map(|(parameter, &value)| executed.get(&parameter.name).copied().unwrap_or(value))
        .collect();
    let unit = space.to_unit(&UserPoint(values));
    unit.0.iter().all(|v| v.is_finite()).then_some(unit)
}

/// Names in a stable order, for messages.
pub fn sorted<'a>(names: &HashSet<&'a str>) -> Vec<&'a str> {
    let mut names: Vec<_> = names.iter().copied().collect();
    names.sort_unstable();
    names
}

/// The completed data of a study as the engine's model sees it (minimization oriented), with
/// the trial id of each observation. From [`MODEL_MAX_OBSERVATIONS`] completed trials on that
/// is the engine's [`Dataset::model_observations`] of them, so a 5 000-trial study costs what
/// a 300-trial one does.
pub fn dataset(space: &SearchSpace, maximize: bool, trials: &[pb::Trial]) -> (Dataset, Vec<u64>) {
    let (data, ids) = all_completed(space, maximize, trials);
    if data.observations.len() < MODEL_MAX_OBSERVATIONS {
        return (data, ids);
    }
    let keep = data.model_observations();
    let observations = keep.iter().map(|&i| data.observations[i].clone()).collect();
    (Dataset { observations }, keep.iter().map(|&i| ids[i]).collect())
}

fn all_completed(space: &SearchSpace, maximize: bool, trials: &[pb::Trial]) -> (Dataset, Vec<u64>) {
    let mut data = Dataset::default();
    let mut ids = Vec::new();
    for trial in trials {
        if trial.state != pb::TrialState::Completed as i32 {
            continue;
        }
        let (Some(value), Ok(x)) = (trial.value, user_point(space, &trial.parameters)) else { continue };
        data.observations.push(Observation {
            x: space.to_unit(&x),
            y: if maximize { -value } else { value },
            executed: executed_point(space, &x, &trial.executed_parameters),
        });
        ids.push(trial.id);
    }
    (data, ids)
}

/// The unit-cube points of the study's PENDING trials (after expiry): what a proposal must
/// stay away from.
pub fn pending_points(space: &SearchSpace, trials: &[pb::Trial]) -> Vec<UnitPoint> {
    trials
        .iter()
        .filter(|t| t.state == pb::TrialState::Pending as i32)
        .filter_map(|t| user_point(space, &t.parameters).ok())
        .map(|x| space.to_unit(&x))
        .collect()
}
