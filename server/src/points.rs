//! Between the wire and the engine: parameter maps ↔ points, and a study's completed trials
//! as the engine's [`Dataset`].

use robopt_engine::space::{ParameterKind, SearchSpace, UnitPoint, UserPoint};
use robopt_engine::strategy::{Dataset, Observation, MODEL_MAX_OBSERVATIONS};
use robopt_proto::v1 as pb;
use std::collections::{HashMap, HashSet};

/// A point as a trial carries it on the wire: numeric parameters in `parameters`, the
/// categorical ones by value name in `categories`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrialValues {
    /// Doubles and integers, in user units.
    pub parameters: HashMap<String, f64>,
    /// Categorical parameters' values.
    pub categories: HashMap<String, String>,
}

/// The wire form of a user point (a categorical's coordinate is its value's index).
pub fn trial_values(space: &SearchSpace, x: &UserPoint) -> TrialValues {
    let mut values = TrialValues::default();
    for (parameter, &v) in space.parameters().iter().zip(&x.0) {
        match &parameter.kind {
            ParameterKind::Categorical { values: names } => {
                let name = names.get(v as usize).or(names.last()).cloned().unwrap_or_default();
                values.categories.insert(parameter.name.clone(), name);
            }
            _ => {
                values.parameters.insert(parameter.name.clone(), v);
            }
        }
    }
    values
}

/// The user point of a trial's `parameters` and `categories`, or what is missing, unknown or
/// not one of a categorical's values.
pub fn user_point(
    space: &SearchSpace,
    parameters: &HashMap<String, f64>,
    categories: &HashMap<String, String>,
) -> Result<UserPoint, String> {
    // Every stored trial takes this path when a dataset is read, so the name sets below
    // are built only to explain a mismatch.
    if let Some(point) = exact_point(space, parameters, categories) {
        return Ok(point);
    }
    let numeric: HashSet<&str> = space
        .parameters()
        .iter()
        .filter(|p| !matches!(p.kind, ParameterKind::Categorical { .. }))
        .map(|p| p.name.as_str())
        .collect();
    let categorical: HashSet<&str> = space
        .parameters()
        .iter()
        .filter(|p| matches!(p.kind, ParameterKind::Categorical { .. }))
        .map(|p| p.name.as_str())
        .collect();
    if let Some(unknown) = parameters.keys().find(|k| !numeric.contains(k.as_str())) {
        let hint = if categorical.contains(unknown.as_str()) {
            format!("{unknown:?} is categorical: give its value by name in `categories`")
        } else {
            format!(
                "unknown parameter {unknown:?}; the study's numeric parameters are {:?}",
                sorted(&numeric)
            )
        };
        return Err(hint);
    }
    if let Some(unknown) = categories.keys().find(|k| !categorical.contains(k.as_str())) {
        return Err(format!(
            "categories: {unknown:?} is not a categorical parameter; the study's are {:?}",
            sorted(&categorical)
        ));
    }
    let mut point = Vec::with_capacity(space.parameters().len());
    for parameter in space.parameters() {
        match &parameter.kind {
            ParameterKind::Categorical { values } => {
                let Some(value) = categories.get(&parameter.name) else {
                    return Err(format!(
                        "missing categorical parameter {:?} (in `categories`)",
                        parameter.name
                    ));
                };
                let Some(index) = values.iter().position(|v| v == value) else {
                    return Err(format!(
                        "categories[{:?}] = {value:?} is not one of {values:?}",
                        parameter.name
                    ));
                };
                point.push(index as f64);
            }
            _ => match parameters.get(&parameter.name) {
                Some(&v) => point.push(v),
                None => return Err(format!("missing parameter {:?}", parameter.name)),
            },
        }
    }
    Ok(UserPoint(point))
}

/// The point when the maps hold exactly the space's parameters, each in its own map (and
/// every categorical value one of its values); `None` otherwise.
fn exact_point(
    space: &SearchSpace,
    parameters: &HashMap<String, f64>,
    categories: &HashMap<String, String>,
) -> Option<UserPoint> {
    if parameters.len() + categories.len() != space.parameters().len() {
        return None;
    }
    let point = space.parameters().iter().map(|parameter| match &parameter.kind {
        ParameterKind::Categorical { values } => {
            let value = categories.get(&parameter.name)?;
            values.iter().position(|v| v == value).map(|index| index as f64)
        }
        _ => parameters.get(&parameter.name).copied(),
    });
    point.collect::<Option<Vec<f64>>>().map(UserPoint)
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
        // Categoricals never run perturbed: theirs is the intended value.
        .map(|(parameter, &value)| match parameter.kind {
            ParameterKind::Categorical { .. } => value,
            _ => executed.get(&parameter.name).copied().unwrap_or(value),
        })
        .collect();
    let unit = space.to_unit(&UserPoint(values));
    unit.0.iter().all(|v| v.is_finite()).then_some(unit)
}

/// Where a study's model places `trial` ([`pb::ModelInput`]), by the rule the data the engine
/// gets follows ([`dataset`]): at the executed point when the study models executed points
/// and the report gave one that has a place in the cube, at the parameters otherwise.
/// UNSPECIFIED for trials that are not COMPLETED and for model-free studies.
pub fn model_input(
    space: &SearchSpace,
    models_executed_points: bool,
    model_free: bool,
    trial: &pb::Trial,
) -> pb::ModelInput {
    if model_free || trial.state != pb::TrialState::Completed as i32 {
        return pb::ModelInput::Unspecified;
    }
    let Ok(x) = user_point(space, &trial.parameters, &trial.categories) else {
        return pb::ModelInput::Unspecified;
    };
    if models_executed_points && executed_point(space, &x, &trial.executed_parameters).is_some() {
        pb::ModelInput::Executed
    } else {
        pb::ModelInput::Intended
    }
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
        let (Some(value), Ok(x)) = (trial.value, user_point(space, &trial.parameters, &trial.categories))
        else {
            continue;
        };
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
        .filter_map(|t| user_point(space, &t.parameters, &t.categories).ok())
        .map(|x| space.to_unit(&x))
        .collect()
}
