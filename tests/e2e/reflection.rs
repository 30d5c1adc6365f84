//! Server reflection and health: `grpcurl list` and `describe` work with no `.proto` at hand.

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
