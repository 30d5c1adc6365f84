//! Categorical parameters end to end through gRPC: created, suggested by name, reported,
//! added, recommended; the mistakes a client can make with them are INVALID_ARGUMENT with a
//! message naming the parameter.

use crate::support::*;
use robopt_proto::v1 as pb;
use std::collections::HashMap;
use tonic::Code;

const COLORS: [&str; 3] = ["red", "green", "blue"];

fn color() -> pb::ParameterSpec {
    pb::ParameterSpec {
        name: "color".into(),
        kind: Some(pb::parameter_spec::Kind::Categorical(pb::CategoricalSpec {
            values: COLORS.iter().map(|c| c.to_string()).collect(),
        })),
    }
}

/// Lowest for green, near x = 0.3.
fn objective(trial: &pb::Trial) -> f64 {
    let x = trial.parameters["x"];
    let offset = match trial.categories["color"].as_str() {
        "green" => 0.0,
        "red" => 0.5,
        _ => 1.0,
    };
    (x - 0.3).powi(2) + offset
}

#[tokio::test]
async fn a_categorical_parameter_travels_by_name_and_the_best_value_is_recommended() {
    let (server, _dir) = start_server(&[]);
    let mut c = server.client().await;
    let mut study_spec = spec("cat", pb::Strategy::UboBoltz, vec![double("x", 0.0, 1.0), color()]);
    study_spec.algorithm.as_mut().expect("algorithm").input_noise = vec![0.02];
    let study = create(&mut c, study_spec).await;
    let algorithm = study.spec.and_then(|s| s.algorithm).expect("resolved");
    assert_eq!(algorithm.input_noise, [0.02, 0.0], "one level: numeric parameters only");
    assert_eq!(algorithm.initial_trials, Some(10), "5 per parameter, not per one-hot axis");

    // Two green points near the optimum, added as earlier results.
    let added = (0..2)
        .map(|i| pb::CompletedTrial {
            executed_parameters: Default::default(),
            parameters: HashMap::from([("x".into(), 0.28 + 0.04 * f64::from(i))]),
            categories: HashMap::from([("color".into(), "green".into())]),
            value: 0.0004,
            metadata: Default::default(),
        })
        .collect();
    c.add_trials(pb::AddTrialsRequest { study: "cat".into(), trials: added }).await.expect("add trials");
    let mut seen = std::collections::HashSet::new();
    for _ in 0..16 {
        let trial = suggest(&mut c, "cat", "w", 1).await.remove(0);
        assert_eq!(trial.parameters.keys().collect::<Vec<_>>(), ["x"], "{trial:?}");
        let value = &trial.categories["color"];
        assert!(COLORS.contains(&value.as_str()), "{value}");
        seen.insert(value.clone());
        report(&mut c, "cat", trial.id, objective(&trial)).await.expect("report");
    }
    assert_eq!(seen.len(), 3, "the initial design tries every value: {seen:?}");
    let recommendation = c
        .get_recommendation(pb::GetRecommendationRequest { study: "cat".into() })
        .await
        .expect("recommendation")
        .into_inner();
    assert_eq!(recommendation.categories["color"], "green", "{recommendation:?}");
    assert!(recommendation.parameters.contains_key("x"));
}

#[tokio::test]
async fn categorical_mistakes_are_invalid_arguments_that_name_the_parameter() {
    let (server, _dir) = start_server(&[]);
    let mut c = server.client().await;
    let mut noisy = spec("noisy", pb::Strategy::Sobol, vec![double("x", 0.0, 1.0), color()]);
    noisy.algorithm.as_mut().expect("algorithm").input_noise = vec![0.02, 0.1];
    let status =
        c.create_study(pb::CreateStudyRequest { spec: Some(noisy) }).await.expect_err("noise on a category");
    assert_eq!(status.code(), Code::InvalidArgument);
    assert!(status.message().contains("spec.algorithm.input_noise[1]"), "{}", status.message());
    let repeated = pb::ParameterSpec {
        name: "c".into(),
        kind: Some(pb::parameter_spec::Kind::Categorical(pb::CategoricalSpec {
            values: vec!["a".into(), "a".into()],
        })),
    };
    let status = c
        .create_study(pb::CreateStudyRequest { spec: Some(spec("rep", pb::Strategy::Sobol, vec![repeated])) })
        .await
        .expect_err("a value listed twice");
    assert!(status.message().contains("spec.parameters[0].categorical.values"), "{}", status.message());

    create(&mut c, spec("cat", pb::Strategy::Sobol, vec![double("x", 0.0, 1.0), color()])).await;
    let add = |parameters: &[(&str, f64)], categories: &[(&str, &str)]| pb::AddTrialsRequest {
        study: "cat".into(),
        trials: vec![pb::CompletedTrial {
            executed_parameters: Default::default(),
            parameters: parameters.iter().map(|(k, v)| (k.to_string(), *v)).collect(),
            categories: categories.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect(),
            value: 1.0,
            metadata: Default::default(),
        }],
    };
    let cases = [
        (add(&[("x", 0.5)], &[("color", "purple")]), "is not one of"),
        (add(&[("x", 0.5)], &[]), "missing categorical parameter \"color\""),
        (add(&[("x", 0.5), ("color", 1.0)], &[]), "\"color\" is categorical"),
        (add(&[("x", 0.5)], &[("color", "red"), ("x", "red")]), "not a categorical parameter"),
    ];
    for (request, needle) in cases {
        let status = c.add_trials(request).await.expect_err(needle);
        assert_eq!(status.code(), Code::InvalidArgument, "{needle}");
        assert!(status.message().contains(needle), "{} lacks {needle}", status.message());
    }
    let trial = suggest(&mut c, "cat", "w", 1).await.remove(0);
    let status = c
        .report(pb::ReportRequest {
            study: "cat".into(),
            trial_id: trial.id,
            outcome: Some(pb::report_request::Outcome::Value(1.0)),
            executed_parameters: HashMap::from([("color".into(), 0.0)]),
            ..Default::default()
        })
        .await
        .expect_err("an executed categorical");
    assert_eq!(status.code(), Code::InvalidArgument);
    assert!(status.message().contains("categorical parameter always runs"), "{}", status.message());
}
