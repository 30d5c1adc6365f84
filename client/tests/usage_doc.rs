//! Every grpcurl example in `docs/usage.md` sends a body that parses, under the proto3 JSON
//! mapping with unknown fields rejected, as the request message of the RPC it calls. A doc
//! example with a misspelt field would otherwise only fail in a reader's terminal.

use robopt_client::json;
use robopt_client::pb;

const USAGE: &str = include_str!("../../docs/usage.md");

/// `(method, body)` of each `grpcurl ... -d '<body>' ... robopt.v1.Optimizer/<method>` line.
fn grpcurl_examples() -> Vec<(String, String)> {
    USAGE
        .lines()
        .filter(|line| line.trim_start().starts_with("grpcurl") && line.contains("-d '"))
        .map(|line| {
            let (_, after) = line.split_once("-d '").expect("filtered on -d");
            let (body, rest) =
                after.split_once('\'').unwrap_or_else(|| panic!("unterminated body in {line}"));
            let method = rest
                .split_whitespace()
                .find_map(|word| word.strip_prefix("robopt.v1.Optimizer/"))
                .unwrap_or_else(|| panic!("no robopt.v1.Optimizer/METHOD in {line}"));
            (method.to_string(), body.to_string())
        })
        .collect()
}

fn check(method: &str, body: &str) -> Result<(), json::JsonError> {
    match method {
        "CreateStudy" => json::from_str::<pb::CreateStudyRequest>(body).map(drop),
        "GetStudy" => json::from_str::<pb::GetStudyRequest>(body).map(drop),
        "ListStudies" => json::from_str::<pb::ListStudiesRequest>(body).map(drop),
        "DeleteStudy" => json::from_str::<pb::DeleteStudyRequest>(body).map(drop),
        "Suggest" => json::from_str::<pb::SuggestRequest>(body).map(drop),
        "Heartbeat" => json::from_str::<pb::HeartbeatRequest>(body).map(drop),
        "Report" => json::from_str::<pb::ReportRequest>(body).map(drop),
        "AddTrials" => json::from_str::<pb::AddTrialsRequest>(body).map(drop),
        "ListTrials" => json::from_str::<pb::ListTrialsRequest>(body).map(drop),
        "GetTrial" => json::from_str::<pb::GetTrialRequest>(body).map(drop),
        "GetRecommendation" => json::from_str::<pb::GetRecommendationRequest>(body).map(drop),
        "ListRecommendations" => json::from_str::<pb::ListRecommendationsRequest>(body).map(drop),
        other => panic!("docs/usage.md calls unknown RPC {other}"),
    }
}

#[test]
fn every_grpcurl_body_in_the_usage_doc_is_a_valid_request() {
    let examples = grpcurl_examples();
    for required in ["CreateStudy", "Suggest", "Report", "GetRecommendation"] {
        assert!(
            examples.iter().any(|(method, _)| method == required),
            "docs/usage.md has no {required} example"
        );
    }
    for (method, body) in &examples {
        if let Err(error) = check(method, body) {
            panic!("docs/usage.md: {method} body {body} does not parse: {error}");
        }
    }
}

#[test]
fn the_usage_doc_report_examples_mean_what_they_say() {
    let reports: Vec<pb::ReportRequest> = grpcurl_examples()
        .iter()
        .filter(|(method, _)| method == "Report")
        .map(|(_, body)| json::from_str(body).unwrap())
        .collect();
    assert!(reports
        .iter()
        .any(|r| r.outcome == Some(pb::report_request::Outcome::Value(0.42)) && r.trial_id == 1));
    assert!(reports.iter().any(
        |r| matches!(&r.outcome, Some(pb::report_request::Outcome::Failure(f)) if !f.reason.is_empty())
    ));
}

#[test]
fn the_json_spec_file_in_the_usage_doc_parses_and_validates() {
    let start = USAGE.find("```json\n").expect("a json block") + "```json\n".len();
    let end = start + USAGE[start..].find("```").expect("closed json block");
    let spec = robopt_client::spec::study_spec_from_json(&USAGE[start..end]).unwrap();
    robopt_client::spec::validate(&spec).unwrap();
    assert_eq!(spec.parameters.len(), 3);
    assert_eq!(spec.goal, pb::Goal::Maximize as i32);
}
