//! Bad input gets the right status code and a message that says what to fix, and never
//! takes the server down. Each case is a row: what is wrong, the expected code, the call.

use crate::support::*;
use robopt_proto::v1 as pb;
use robopt_proto::v1::optimizer_client::OptimizerClient;
use tonic::transport::Channel;
use tonic::Code;

type Client = OptimizerClient<Channel>;

fn with_parameters(parameters: Vec<pb::ParameterSpec>) -> pb::StudySpec {
    spec("bad", pb::Strategy::Sobol, parameters)
}

fn log_double(name: &str, min: f64, max: f64) -> pb::ParameterSpec {
    pb::ParameterSpec {
        name: name.into(),
        kind: Some(pb::parameter_spec::Kind::Double(pb::DoubleRange {
            min,
            max,
            scale: pb::Scale::Log as i32,
        })),
    }
}

fn integer(name: &str, min: f64, max: f64) -> pb::ParameterSpec {
    pb::ParameterSpec {
        name: name.into(),
        kind: Some(pb::parameter_spec::Kind::Integer(pb::IntegerRange { min, max })),
    }
}

async fn create_status(client: &mut Client, spec: pb::StudySpec) -> Result<(), tonic::Status> {
    client.create_study(pb::CreateStudyRequest { spec: Some(spec) }).await.map(|_| ())
}

async fn report_status(
    client: &mut Client,
    study: &str,
    trial_id: u64,
    value: f64,
) -> Result<(), tonic::Status> {
    report(client, study, trial_id, value).await.map(|_| ())
}

async fn suggest_status(client: &mut Client, study: &str, count: u32) -> Result<(), tonic::Status> {
    client.suggest(pb::SuggestRequest { study: study.into(), worker_id: "w".into(), count }).await.map(|_| ())
}

async fn add_status(client: &mut Client, parameters: &[(&str, f64)]) -> Result<(), tonic::Status> {
    let trial = pb::CompletedTrial {
        executed_parameters: Default::default(),
        categories: Default::default(),
        parameters: parameters.iter().map(|(k, v)| (k.to_string(), *v)).collect(),
        value: 1.0,
        metadata: Default::default(),
    };
    client.add_trials(pb::AddTrialsRequest { study: "ok".into(), trials: vec![trial] }).await.map(|_| ())
}

/// Checks one row and returns a line describing a mismatch, if any.
fn check(row: &str, expected: Code, result: Result<(), tonic::Status>) -> Option<String> {
    match result {
        Ok(()) => Some(format!("{row}: expected {expected:?}, got OK")),
        Err(status) if status.code() != expected => {
            Some(format!("{row}: expected {expected:?}, got {:?}: {}", status.code(), status.message()))
        }
        Err(status) if status.message().len() < 10 => {
            Some(format!("{row}: unhelpful message {:?}", status.message()))
        }
        Err(_) => None,
    }
}

#[tokio::test]
async fn an_invalid_spec_names_every_field_in_bad_request_details() {
    let (server, _dir) = start_server(&[]);
    let mut c = server.client().await;
    let mut bad = with_parameters(vec![double("a", 1.0, 0.0), double("a", 0.0, 1.0)]);
    bad.name = "bad name".into();
    let status = create_status(&mut c, bad).await.expect_err("invalid spec");
    assert_eq!(status.code(), Code::InvalidArgument);
    let violations = robopt_proto::validate::field_violations(&status);
    let fields: Vec<&str> = violations.iter().map(|v| v.field.as_str()).collect();
    assert_eq!(fields, ["spec.name", "spec.parameters[0].double", "spec.parameters[1].name"]);
    // The message says the same, for people and for clients that ignore details.
    assert!(
        status.message().contains("spec.parameters[1].name: parameter \"a\" is defined twice"),
        "{}",
        status.message()
    );
}

#[tokio::test]
async fn every_kind_of_bad_input_gets_its_status_code_and_the_server_survives() {
    let (server, _dir) = start_server(&["--max-suggest-count", "10"]);
    let mut c = server.client().await;
    create(&mut c, sobol_spec("ok")).await;
    let trial = suggest(&mut c, "ok", "w", 1).await.remove(0);
    let mut failures = Vec::new();
    let mut row = |name: &str, code: Code, result| failures.extend(check(name, code, result));

    row("unknown study (Suggest)", Code::NotFound, suggest_status(&mut c, "nope", 1).await);
    row(
        "unknown study (GetStudy)",
        Code::NotFound,
        c.get_study(pb::GetStudyRequest { name: "nope".into() }).await.map(|_| ()),
    );
    row(
        "duplicate parameter names",
        Code::InvalidArgument,
        create_status(&mut c, with_parameters(vec![double("a", 0.0, 1.0), double("a", 0.0, 1.0)])).await,
    );
    row(
        "invalid parameter name",
        Code::InvalidArgument,
        create_status(&mut c, with_parameters(vec![double("1a", 0.0, 1.0)])).await,
    );
    row("empty parameter list", Code::InvalidArgument, create_status(&mut c, with_parameters(vec![])).await);
    row(
        "min >= max",
        Code::InvalidArgument,
        create_status(&mut c, with_parameters(vec![double("a", 1.0, 1.0)])).await,
    );
    row(
        "non-finite bounds",
        Code::InvalidArgument,
        create_status(&mut c, with_parameters(vec![double("a", 0.0, f64::INFINITY)])).await,
    );
    row(
        "LOG scale with min <= 0",
        Code::InvalidArgument,
        create_status(&mut c, with_parameters(vec![log_double("a", 0.0, 1.0)])).await,
    );
    row(
        "integer bounds not integral",
        Code::InvalidArgument,
        create_status(&mut c, with_parameters(vec![integer("n", 0.5, 3.0)])).await,
    );
    row(
        "missing spec",
        Code::InvalidArgument,
        c.create_study(pb::CreateStudyRequest { spec: None }).await.map(|_| ()),
    );
    // The EXACT integral has a closed form for the squared-exponential kernel alone: with
    // another kernel, or mixed with the additive one, CreateStudy names what to change.
    for (what, kernel, additive, names) in [
        ("EXACT integral with the Spartan kernel", pb::Kernel::Spartan, None, "SQUARED_EXPONENTIAL_ARD"),
        (
            "EXACT integral with the additive mix",
            pb::Kernel::SquaredExponentialArd,
            Some(true),
            "additive_kernel",
        ),
    ] {
        let mut exact = spec("bad", pb::Strategy::UboBoltz, vec![double("a", 0.0, 1.0)]);
        exact.algorithm = Some(pb::AlgorithmConfig {
            strategy: pb::Strategy::UboBoltz as i32,
            input_noise: vec![0.02],
            kernel: kernel as i32,
            unscented_variant: pb::UnscentedVariant::Exact as i32,
            additive_kernel: additive,
            ..Default::default()
        });
        let status = create_status(&mut c, exact).await;
        if let Err(status) = &status {
            assert!(status.message().contains(names), "says what to fix: {}", status.message());
        }
        row(what, Code::InvalidArgument, status);
    }
    row("count = 0", Code::InvalidArgument, suggest_status(&mut c, "ok", 0).await);
    row("count above the limit", Code::InvalidArgument, suggest_status(&mut c, "ok", 11).await);
    row(
        "empty worker id",
        Code::InvalidArgument,
        c.suggest(pb::SuggestRequest { study: "ok".into(), worker_id: String::new(), count: 1 })
            .await
            .map(|_| ()),
    );
    row("Report NaN", Code::InvalidArgument, report_status(&mut c, "ok", trial.id, f64::NAN).await);
    row("Report +inf", Code::InvalidArgument, report_status(&mut c, "ok", trial.id, f64::INFINITY).await);
    row("Report -inf", Code::InvalidArgument, report_status(&mut c, "ok", trial.id, f64::NEG_INFINITY).await);
    row("Report for an unknown trial", Code::NotFound, report_status(&mut c, "ok", 999, 1.0).await);
    row(
        "Report with no outcome",
        Code::InvalidArgument,
        c.report(pb::ReportRequest { study: "ok".into(), trial_id: trial.id, ..Default::default() })
            .await
            .map(|_| ()),
    );
    row("AddTrials missing parameter", Code::InvalidArgument, add_status(&mut c, &[("x", 0.0)]).await);
    row(
        "AddTrials unknown parameter",
        Code::InvalidArgument,
        add_status(&mut c, &[("x", 0.0), ("y", 1.0), ("z", 1.0)]).await,
    );
    row("AddTrials out of range", Code::InvalidArgument, add_status(&mut c, &[("x", 5.0), ("y", 1.0)]).await);
    row(
        "garbage page token",
        Code::InvalidArgument,
        c.list_trials(pb::ListTrialsRequest {
            study: "ok".into(),
            page_token: "zz".into(),
            ..Default::default()
        })
        .await
        .map(|_| ()),
    );
    row(
        "ListTrials with 10,000 state filters",
        Code::InvalidArgument,
        c.list_trials(pb::ListTrialsRequest {
            study: "ok".into(),
            states: vec![pb::TrialState::Pending as i32; 10_000],
            ..Default::default()
        })
        .await
        .map(|_| ()),
    );
    row(
        "ListTrials with an unknown state",
        Code::InvalidArgument,
        c.list_trials(pb::ListTrialsRequest { study: "ok".into(), states: vec![9], ..Default::default() })
            .await
            .map(|_| ()),
    );
    // Multi-byte UTF-8 of even byte length: once a panic inside the handler (byte slicing).
    for token in ["éé", "日本"] {
        row(
            "multi-byte page token",
            Code::InvalidArgument,
            c.list_trials(pb::ListTrialsRequest {
                study: "ok".into(),
                page_token: token.into(),
                ..Default::default()
            })
            .await
            .map(|_| ()),
        );
        row(
            "multi-byte study page token",
            Code::InvalidArgument,
            c.list_studies(pb::ListStudiesRequest { page_token: token.into(), ..Default::default() })
                .await
                .map(|_| ()),
        );
    }
    let leased = suggest(&mut c, "ok", "w", 1).await.remove(0);
    row("huge finite value", Code::InvalidArgument, report_status(&mut c, "ok", leased.id, 1.5e308).await);
    row(
        "executed parameter far outside the box",
        Code::InvalidArgument,
        c.report(pb::ReportRequest {
            study: "ok".into(),
            trial_id: leased.id,
            outcome: Some(pb::report_request::Outcome::Value(0.5)),
            executed_parameters: [("x".to_string(), 1e300)].into(),
            ..Default::default()
        })
        .await
        .map(|_| ()),
    );
    row(
        "1001 parameters (beyond the Sobol design)",
        Code::InvalidArgument,
        create_status(
            &mut c,
            with_parameters((0..1001).map(|i| double(&format!("p{i}"), 0.0, 1.0)).collect()),
        )
        .await,
    );
    row(
        "huge failure reason",
        Code::InvalidArgument,
        c.report(pb::ReportRequest {
            study: "ok".into(),
            trial_id: leased.id,
            outcome: Some(pb::report_request::Outcome::Failure(pb::Failure { reason: "x".repeat(5000) })),
            ..Default::default()
        })
        .await
        .map(|_| ()),
    );
    row(
        "robust option out of range",
        Code::InvalidArgument,
        create_status(&mut c, {
            let mut bad = sobol_spec("bad-kappa");
            bad.algorithm.as_mut().expect("algorithm").recommendation_kappa = Some(f64::NAN);
            bad
        })
        .await,
    );
    let mut conflicting = sobol_spec("ok");
    conflicting.parameters.push(double("z", 0.0, 1.0));
    row(
        "study name conflict with a different spec",
        Code::AlreadyExists,
        create_status(&mut c, conflicting).await,
    );
    assert!(failures.is_empty(), "mismatches:\n{}", failures.join("\n"));

    // Still alive and correct after all that.
    report(&mut c, "ok", trial.id, 0.5).await.expect("the server still serves");
}

#[tokio::test]
async fn an_oversize_message_is_refused_and_the_server_keeps_serving() {
    let (server, _dir) = start_server(&["--max-message-bytes", "2048"]);
    let mut c = server.client().await;
    create(&mut c, sobol_spec("ok")).await;
    let trials: Vec<pb::CompletedTrial> = (0..200)
        .map(|_| pb::CompletedTrial {
            executed_parameters: Default::default(),
            categories: Default::default(),
            parameters: [("x".to_string(), 0.0), ("y".to_string(), 1.0)].into(),
            value: 1.0,
            metadata: Default::default(),
        })
        .collect();
    let err = c.add_trials(pb::AddTrialsRequest { study: "ok".into(), trials }).await.expect_err("too large");
    assert_eq!(err.code(), Code::ResourceExhausted, "oversize message: {}", err.message());
    assert!(err.message().contains("limit"), "{}", err.message());
    suggest(&mut c, "ok", "w", 1).await;
}

#[tokio::test]
async fn with_auth_on_a_missing_or_wrong_token_is_unauthenticated() {
    let dir = tempfile::tempdir().expect("tempdir");
    let token_file = dir.path().join("token");
    std::fs::write(&token_file, "s3cret-token\n").expect("write token");
    let data = dir.path().join("data");
    let server =
        InProcessServer::start_in(&data, &["--auth-token-file", token_file.to_str().expect("utf-8")]);
    let channel =
        tonic::transport::Endpoint::from_shared(server.url()).expect("url").connect().await.expect("connect");

    let mut anonymous = OptimizerClient::new(channel.clone());
    let err = anonymous.get_study(pb::GetStudyRequest { name: "x".into() }).await.expect_err("no token");
    assert_eq!(err.code(), Code::Unauthenticated);

    let with_token = |token: &'static str| {
        OptimizerClient::with_interceptor(channel.clone(), move |mut request: tonic::Request<()>| {
            request.metadata_mut().insert("authorization", format!("Bearer {token}").parse().expect("ascii"));
            Ok(request)
        })
    };
    let err = with_token("wrong")
        .get_study(pb::GetStudyRequest { name: "x".into() })
        .await
        .expect_err("wrong token");
    assert_eq!(err.code(), Code::Unauthenticated);
    let err = with_token("s3cret-token")
        .get_study(pb::GetStudyRequest { name: "x".into() })
        .await
        .expect_err("authenticated, but no such study");
    assert_eq!(err.code(), Code::NotFound);
}
