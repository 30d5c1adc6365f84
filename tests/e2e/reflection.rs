//! Server reflection and health: `grpcurl list` and `describe` work with no `.proto` at hand,
//! over reflection v1 and v1alpha, and the real grpcurl binary drives a study by reflection.

use crate::support::*;
use prost::Message;
use tokio_stream::StreamExt;
use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;
use tonic_reflection::pb::v1::ServerReflectionRequest;

async fn ask(
    client: &mut ServerReflectionClient<tonic::transport::Channel>,
    request: MessageRequest,
) -> MessageResponse {
    let request = ServerReflectionRequest { host: String::new(), message_request: Some(request) };
    let mut responses = client
        .server_reflection_info(tokio_stream::once(request))
        .await
        .expect("reflection call")
        .into_inner();
    responses.next().await.expect("one response").expect("ok response").message_response.expect("payload")
}

#[tokio::test]
async fn reflection_lists_the_optimizer_and_describes_its_methods() {
    let (server, _dir) = start_server(&[]);
    let channel =
        tonic::transport::Endpoint::from_shared(server.url()).expect("url").connect().await.expect("connect");
    let mut client = ServerReflectionClient::new(channel);

    let MessageResponse::ListServicesResponse(list) =
        ask(&mut client, MessageRequest::ListServices(String::new())).await
    else {
        panic!("expected a service list")
    };
    let names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
    assert!(names.contains(&"robopt.v1.Optimizer".to_string()), "{names:?}");
    assert!(names.contains(&"grpc.health.v1.Health".to_string()), "{names:?}");

    let MessageResponse::FileDescriptorResponse(files) =
        ask(&mut client, MessageRequest::FileContainingSymbol("robopt.v1.Optimizer".into())).await
    else {
        panic!("expected file descriptors")
    };
    let methods: Vec<String> = files
        .file_descriptor_proto
        .iter()
        .map(|bytes| prost_types::FileDescriptorProto::decode(bytes.as_slice()).expect("descriptor"))
        .flat_map(|file| file.service.into_iter())
        .filter(|service| service.name() == "Optimizer")
        .flat_map(|service| service.method.into_iter().map(|m| m.name().to_string()))
        .collect();
    for method in [
        "CreateStudy",
        "GetStudy",
        "ListStudies",
        "DeleteStudy",
        "Suggest",
        "Heartbeat",
        "Report",
        "AddTrials",
        "ListTrials",
        "GetTrial",
        "GetRecommendation",
    ] {
        assert!(methods.contains(&method.to_string()), "{method} missing from {methods:?}");
    }
}

#[tokio::test]
async fn reflection_v1alpha_lists_the_optimizer_too() {
    use tonic_reflection::pb::v1alpha::server_reflection_client::ServerReflectionClient as AlphaClient;
    use tonic_reflection::pb::v1alpha::server_reflection_request::MessageRequest as AlphaRequest;
    use tonic_reflection::pb::v1alpha::server_reflection_response::MessageResponse as AlphaResponse;
    use tonic_reflection::pb::v1alpha::ServerReflectionRequest as AlphaReflectionRequest;
    let (server, _dir) = start_server(&[]);
    let channel =
        tonic::transport::Endpoint::from_shared(server.url()).expect("url").connect().await.expect("connect");
    let mut client = AlphaClient::new(channel);
    let request = AlphaReflectionRequest {
        host: String::new(),
        message_request: Some(AlphaRequest::ListServices(String::new())),
    };
    let mut responses =
        client.server_reflection_info(tokio_stream::once(request)).await.expect("v1alpha call").into_inner();
    let Some(AlphaResponse::ListServicesResponse(list)) =
        responses.next().await.expect("one response").expect("ok").message_response
    else {
        panic!("expected a service list")
    };
    let names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
    assert!(names.contains(&"robopt.v1.Optimizer".to_string()), "{names:?}");
}

/// Runs the real `grpcurl` (tests/requirements.txt; scripts/test.sh puts it on PATH).
fn grpcurl(args: &[&str]) -> String {
    let output = std::process::Command::new("grpcurl")
        .args(args)
        .output()
        .expect("grpcurl on PATH (pip install -r tests/requirements.txt, or run scripts/test.sh)");
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    assert!(
        output.status.success(),
        "grpcurl {args:?}: {}\n{stdout}",
        String::from_utf8_lossy(&output.stderr)
    );
    stdout
}

#[test]
fn grpcurl_lists_describes_and_runs_a_study_through_reflection_alone() {
    let (server, _dir) = start_server(&[]);
    let address = server.url().trim_start_matches("http://").to_string();
    let listed = grpcurl(&["-plaintext", &address, "list"]);
    assert!(listed.lines().any(|line| line == "robopt.v1.Optimizer"), "{listed}");
    let described = grpcurl(&["-plaintext", &address, "describe", "robopt.v1.Optimizer"]);
    assert!(described.contains("rpc Suggest") && described.contains("rpc Report"), "{described}");
    let created = grpcurl(&[
        "-plaintext",
        "-d",
        r#"{"spec":{"name":"by-grpcurl","parameters":[{"name":"x","double":{"min":0,"max":1}}],"algorithm":{"strategy":"SOBOL"}}}"#,
        &address,
        "robopt.v1.Optimizer/CreateStudy",
    ]);
    assert!(created.contains("\"by-grpcurl\""), "{created}");
    let suggested = grpcurl(&[
        "-plaintext",
        "-d",
        r#"{"study":"by-grpcurl","worker_id":"sh","count":1}"#,
        &address,
        "robopt.v1.Optimizer/Suggest",
    ]);
    assert!(suggested.contains("\"id\": \"1\""), "{suggested}");
    let reported = grpcurl(&[
        "-plaintext",
        "-d",
        r#"{"study":"by-grpcurl","trial_id":1,"value":0.42}"#,
        &address,
        "robopt.v1.Optimizer/Report",
    ]);
    assert!(reported.contains("COMPLETED"), "{reported}");
}

/// A categorical study through grpcurl alone (the JSON a shell script writes): the suggested
/// trial carries its category by name, and the report lands.
#[test]
fn grpcurl_runs_a_study_with_a_categorical_parameter() {
    let (server, _dir) = start_server(&[]);
    let address = server.url().trim_start_matches("http://").to_string();
    let call = |method: &str, body: &str| {
        grpcurl(&["-plaintext", "-d", body, &address, &format!("robopt.v1.Optimizer/{method}")])
    };
    let created = call(
        "CreateStudy",
        r#"{"spec":{"name":"colors","parameters":[{"name":"x","double":{"min":0,"max":1}},{"name":"color","categorical":{"values":["red","green","blue"]}}],"algorithm":{"strategy":"SOBOL"}}}"#,
    );
    assert!(created.contains("\"blue\""), "the stored spec keeps the values: {created}");
    let suggested = call("Suggest", r#"{"study":"colors","worker_id":"sh","count":3}"#);
    let trials: serde_json::Value = serde_json::from_str(&suggested).expect("grpcurl prints JSON");
    let trials = trials["trials"].as_array().expect("trials");
    assert_eq!(trials.len(), 3, "{suggested}");
    for trial in trials {
        let color = trial["categories"]["color"].as_str().unwrap_or_else(|| panic!("no color: {trial}"));
        assert!(["red", "green", "blue"].contains(&color), "{trial}");
        assert!(trial["parameters"].get("color").is_none(), "a category is not a number: {trial}");
    }
    let reported = call("Report", r#"{"study":"colors","trial_id":1,"value":0.5}"#);
    assert!(reported.contains("COMPLETED"), "{reported}");
    let bad = std::process::Command::new("grpcurl")
        .args([
            "-plaintext",
            "-d",
            r#"{"spec":{"name":"bad","parameters":[{"name":"c","categorical":{"values":["a","a"]}}]}}"#,
            &address,
            "robopt.v1.Optimizer/CreateStudy",
        ])
        .output()
        .expect("grpcurl");
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert!(!bad.status.success() && stderr.contains("InvalidArgument"), "{stderr}");
    assert!(stderr.contains("parameters[0]"), "the field is named: {stderr}");
}
