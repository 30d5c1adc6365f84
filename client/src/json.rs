//! Proto3 JSON for robopt messages, driven by the descriptors compiled into `robopt-proto`.
//!
//! prost's generated types have no serde support, and a hand-written mapping would drift
//! from the `.proto`. Instead each message is transcoded through a `prost_reflect`
//! `DynamicMessage`, which implements the proto3 JSON mapping: lowerCamelCase field names
//! (the original snake_case names are accepted too), enum values by name, timestamps as
//! RFC 3339 strings, unknown fields rejected. So a spec file for `robopt study create
//! --spec`, a grpcurl `-d` body and Python's `json_format` agree.
//!
//! One deliberate departure on output: 64-bit integers (trial ids, counts, seeds) are
//! written as JSON numbers, not strings, so `jq '.id'` gives a number. Every proto3 JSON
//! parser accepts both forms, and no robopt id comes near 2⁵³.

use std::sync::LazyLock;

use prost_reflect::{
    DescriptorPool, DeserializeOptions, DynamicMessage, Kind, MessageDescriptor, SerializeOptions,
};
use robopt_proto::v1;

/// A generated robopt message with its fully qualified protobuf name, which the descriptor
/// pool needs to find its fields (prost does not generate `prost::Name` for us).
pub trait ProtoMessage: prost::Message + Default {
    /// Fully qualified name, e.g. `robopt.v1.Trial`.
    const FULL_NAME: &'static str;
}

macro_rules! proto_messages {
    ($($type:ident),* $(,)?) => {
        $(impl ProtoMessage for v1::$type { const FULL_NAME: &'static str = concat!("robopt.v1.", stringify!($type)); })*
        /// Every message given a [`ProtoMessage`] impl, so a test can check each name resolves.
        #[cfg(test)]
        const REGISTERED: &[&str] = &[$(<v1::$type as ProtoMessage>::FULL_NAME),*];
    };
}

proto_messages!(
    StudySpec,
    ParameterSpec,
    AlgorithmConfig,
    Study,
    CreateStudyRequest,
    GetStudyRequest,
    ListStudiesRequest,
    ListStudiesResponse,
    DeleteStudyRequest,
    DeleteStudyResponse,
    Trial,
    SuggestRequest,
    SuggestResponse,
    HeartbeatRequest,
    ReportRequest,
    CompletedTrial,
    AddTrialsRequest,
    AddTrialsResponse,
    ListTrialsRequest,
    ListTrialsResponse,
    GetTrialRequest,
    GetRecommendationRequest,
    Recommendation,
    ListRecommendationsRequest,
    ListRecommendationsResponse,
    RecommendationSnapshot,
);

/// Why a message could not be converted.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum JsonError {
    /// The text is not valid JSON for the message (syntax, unknown field, wrong type); the
    /// serde message gives the line and column.
    #[error("{0}")]
    Parse(#[from] serde_json::Error),
    /// The descriptors built into this binary are unusable. A build problem, not bad input.
    #[error("protobuf descriptors unavailable: {0}")]
    Descriptors(String),
}

static POOL: LazyLock<Result<DescriptorPool, String>> = LazyLock::new(|| {
    DescriptorPool::decode(robopt_proto::FILE_DESCRIPTOR_SET).map_err(|error| error.to_string())
});

fn descriptor(full_name: &str) -> Result<MessageDescriptor, JsonError> {
    let pool = POOL.as_ref().map_err(|error| JsonError::Descriptors(error.clone()))?;
    pool.get_message_by_name(full_name)
        .ok_or_else(|| JsonError::Descriptors(format!("message {full_name} is not in the descriptor set")))
}

fn dynamic<M: ProtoMessage>(message: &M) -> Result<DynamicMessage, JsonError> {
    let mut dynamic = DynamicMessage::new(descriptor(M::FULL_NAME)?);
    // Cannot fail for a message of the same schema; an error would mean mismatched descriptors.
    dynamic.transcode_from(message).map_err(|error| JsonError::Descriptors(error.to_string()))?;
    Ok(dynamic)
}

/// Output options: the standard mapping (camelCase names, enum names) with two choices made
/// for readers and scripts: 64-bit integers are numbers (see the module doc), and fields
/// without presence are written even when they hold their default, so a bound of `0` reads
/// `"min": 0.0` instead of vanishing and every trial has the same keys. Fields with presence
/// (`optional`, oneofs, messages) still appear only when set: a PENDING trial has no `value`.
fn output_options() -> SerializeOptions {
    SerializeOptions::new().stringify_64_bit_integers(false).skip_default_fields(false)
}

/// A message that serializes with [`output_options`], in the `.proto`'s field order.
struct Output(DynamicMessage);

impl serde::Serialize for Output {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        self.0.serialize_with_options(serializer, &output_options())
    }
}

/// `message` as a proto3 JSON value (object keys in `serde_json::Value`'s own order).
pub fn to_value<M: ProtoMessage>(message: &M) -> Result<serde_json::Value, JsonError> {
    Ok(serde_json::to_value(Output(dynamic(message)?))?)
}

/// `message` as pretty-printed proto3 JSON: fields in `.proto` order, map entries sorted by
/// key, so the same message always prints the same text.
pub fn to_string_pretty<M: ProtoMessage>(message: &M) -> Result<String, JsonError> {
    let ordered = in_proto_order(to_value(message)?, &descriptor(M::FULL_NAME)?);
    Ok(serde_json::to_string_pretty(&ordered)?)
}

/// `messages` as a pretty-printed JSON array, each element as in [`to_string_pretty`].
pub fn list_to_string_pretty<M: ProtoMessage>(messages: &[M]) -> Result<String, JsonError> {
    let descriptor = descriptor(M::FULL_NAME)?;
    let ordered = messages
        .iter()
        .map(|message| Ok(in_proto_order(to_value(message)?, &descriptor)))
        .collect::<Result<Vec<_>, JsonError>>()?;
    Ok(serde_json::to_string_pretty(&Ordered::Array(ordered))?)
}

/// A JSON value whose object keys keep the order they were put in (`serde_json::Value`
/// sorts them, and `DynamicMessage` writes map entries in hash order).
enum Ordered {
    Plain(serde_json::Value),
    Object(Vec<(String, Ordered)>),
    Array(Vec<Ordered>),
}

impl serde::Serialize for Ordered {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        use serde::ser::{SerializeMap, SerializeSeq};
        match self {
            Ordered::Plain(value) => value.serialize(serializer),
            Ordered::Object(entries) => {
                let mut map = serializer.serialize_map(Some(entries.len()))?;
                for (key, value) in entries {
                    map.serialize_entry(key, value)?;
                }
                map.end()
            }
            Ordered::Array(items) => {
                let mut seq = serializer.serialize_seq(Some(items.len()))?;
                for item in items {
                    seq.serialize_element(item)?;
                }
                seq.end()
            }
        }
    }
}

/// Puts the fields of `value` (proto3 JSON of a `message`) in the order the `.proto`
/// declares them, recursively, and map entries in key order. Well-known types that are not
/// JSON objects (timestamps are strings) pass through unchanged.
fn in_proto_order(value: serde_json::Value, message: &MessageDescriptor) -> Ordered {
    let serde_json::Value::Object(mut object) = value else { return Ordered::Plain(value) };
    let mut entries = Vec::with_capacity(object.len());
    for field in message.fields() {
        let Some(field_value) = object.remove(field.json_name()) else { continue };
        let ordered = match (field.kind(), field_value) {
            (Kind::Message(entry), serde_json::Value::Object(map)) if field.is_map() => {
                let value_kind = entry.map_entry_value_field().kind();
                let mut pairs: Vec<(String, serde_json::Value)> = map.into_iter().collect();
                pairs.sort_by(|a, b| a.0.cmp(&b.0));
                Ordered::Object(
                    pairs
                        .into_iter()
                        .map(|(key, item)| match &value_kind {
                            Kind::Message(item_message) => (key, in_proto_order(item, item_message)),
                            _ => (key, Ordered::Plain(item)),
                        })
                        .collect(),
                )
            }
            (Kind::Message(item_message), serde_json::Value::Array(items)) if field.is_list() => {
                Ordered::Array(items.into_iter().map(|item| in_proto_order(item, &item_message)).collect())
            }
            (Kind::Message(field_message), field_value) => in_proto_order(field_value, &field_message),
            (_, field_value) => Ordered::Plain(field_value),
        };
        entries.push((field.json_name().to_string(), ordered));
    }
    // Nothing should be left; if the mapping ever adds keys, keep them rather than drop them.
    entries.extend(object.into_iter().map(|(key, item)| (key, Ordered::Plain(item))));
    Ordered::Object(entries)
}

/// Parses proto3 JSON text into `M`. Unknown fields are an error, so a typo in a spec file
/// (`"lease_second"`) is caught instead of silently ignored.
pub fn from_str<M: ProtoMessage>(text: &str) -> Result<M, JsonError> {
    let mut deserializer = serde_json::Deserializer::from_str(text);
    let dynamic = DynamicMessage::deserialize_with_options(
        descriptor(M::FULL_NAME)?,
        &mut deserializer,
        &DeserializeOptions::new(),
    )?;
    deserializer.end()?;
    dynamic.transcode_to::<M>().map_err(|error| JsonError::Descriptors(error.to_string()))
}

/// Converts a JSON value (already parsed) into `M`, with the same rules as [`from_str`].
pub fn from_value<M: ProtoMessage>(value: serde_json::Value) -> Result<M, JsonError> {
    let dynamic = DynamicMessage::deserialize_with_options(
        descriptor(M::FULL_NAME)?,
        value,
        &DeserializeOptions::new(),
    )?;
    dynamic.transcode_to::<M>().map_err(|error| JsonError::Descriptors(error.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;
    use std::collections::HashMap;

    #[test]
    fn trial_serializes_with_camel_case_names_enum_names_and_numeric_ids() {
        let trial = v1::Trial {
            id: 7,
            study: "demo".into(),
            state: v1::TrialState::Completed as i32,
            parameters: HashMap::from([("x".to_string(), 0.25)]),
            value: Some(1.5),
            worker_id: "w1".into(),
            complete_time: Some(robopt_proto::Timestamp { seconds: 1_700_000_000, nanos: 0 }),
            executed_parameters: HashMap::from([("x".to_string(), 0.26)]),
            model_input: v1::ModelInput::Executed as i32,
            ..Default::default()
        };
        assert_eq!(
            to_value(&trial).unwrap(),
            json!({
                "id": 7,
                "study": "demo",
                "state": "COMPLETED",
                "parameters": {"x": 0.25},
                "value": 1.5,
                "failureReason": "",
                "workerId": "w1",
                "completeTime": "2023-11-14T22:13:20Z",
                "executedParameters": {"x": 0.26},
                "metadata": {},
                "categories": {},
                "modelInput": "MODEL_INPUT_EXECUTED",
            })
        );
    }

    #[test]
    fn pretty_output_keeps_proto_field_order_and_zero_bounds() {
        let parameter = v1::ParameterSpec {
            name: "ki".into(),
            kind: Some(v1::parameter_spec::Kind::Double(v1::DoubleRange { min: 0.0, max: 1.0, scale: 0 })),
        };
        let text = to_string_pretty(&parameter).unwrap();
        let compact: String = text.split_whitespace().collect();
        assert_eq!(compact, r#"{"name":"ki","double":{"min":0.0,"max":1.0,"scale":"SCALE_UNSPECIFIED"}}"#);
        let trial = v1::Trial {
            id: 2,
            parameters: (0..20).map(|i| (format!("p{i:02}"), f64::from(i))).collect(),
            ..Default::default()
        };
        let text = to_string_pretty(&trial).unwrap();
        let keys: Vec<usize> = (0..20).map(|i| text.find(&format!("\"p{i:02}\"")).unwrap()).collect();
        assert!(keys.windows(2).all(|pair| pair[0] < pair[1]), "map keys out of order:\n{text}");
        assert!(text.find("\"id\"").unwrap() < text.find("\"parameters\"").unwrap());
        assert!(text.find("\"parameters\"").unwrap() < text.find("\"metadata\"").unwrap());
        let list = list_to_string_pretty(&[v1::Trial { id: 2, ..Default::default() }]).unwrap();
        let compact: String = list.split_whitespace().collect();
        assert!(
            compact.starts_with(r#"[{"id":2,"study":"","state":"TRIAL_STATE_UNSPECIFIED","#),
            "{compact}"
        );
    }

    #[test]
    fn an_explicit_zero_value_is_kept_because_the_field_is_optional() {
        let trial = v1::Trial { id: 1, value: Some(0.0), ..Default::default() };
        assert_eq!(to_value(&trial).unwrap()["value"], json!(0.0));
        let pending = v1::Trial { id: 1, ..Default::default() };
        assert!(to_value(&pending).unwrap().get("value").is_none());
    }

    #[test]
    fn study_spec_round_trips_through_json() {
        let spec = v1::StudySpec {
            name: "round".into(),
            parameters: vec![v1::ParameterSpec {
                name: "gain".into(),
                kind: Some(v1::parameter_spec::Kind::Double(v1::DoubleRange {
                    min: 0.01,
                    max: 10.0,
                    scale: v1::Scale::Log as i32,
                })),
            }],
            goal: v1::Goal::Maximize as i32,
            algorithm: Some(v1::AlgorithmConfig {
                strategy: v1::Strategy::Sobol as i32,
                input_noise: vec![0.02],
                seed: Some(u64::MAX),
                ..Default::default()
            }),
            lease_seconds: Some(60),
        };
        let text = to_string_pretty(&spec).unwrap();
        assert_eq!(from_str::<v1::StudySpec>(&text).unwrap(), spec);
    }

    #[test]
    fn snake_case_names_string_integers_and_enum_numbers_are_accepted_on_input() {
        let spec: v1::StudySpec = from_str(
            r#"{"name": "s", "goal": 2, "lease_seconds": 30,
                "algorithm": {"seed": "42", "initialTrials": 3, "strategy": "BO"}}"#,
        )
        .unwrap();
        assert_eq!(spec.goal, v1::Goal::Maximize as i32);
        assert_eq!(spec.lease_seconds, Some(30));
        let algorithm = spec.algorithm.unwrap();
        assert_eq!(algorithm.seed, Some(42));
        assert_eq!(algorithm.initial_trials, Some(3));
        assert_eq!(algorithm.strategy, v1::Strategy::Bo as i32);
    }

    #[test]
    fn unknown_fields_are_rejected_with_their_name() {
        let error = from_str::<v1::StudySpec>(r#"{"name": "s", "leaseSecond": 30}"#).unwrap_err();
        assert!(error.to_string().contains("leaseSecond"), "{error}");
    }

    #[test]
    fn unknown_enum_names_are_rejected() {
        let error = from_str::<v1::StudySpec>(r#"{"name": "s", "goal": "MAXIMISE"}"#).unwrap_err();
        assert!(error.to_string().contains("MAXIMISE"), "{error}");
    }

    #[test]
    fn trailing_garbage_after_the_object_is_rejected() {
        assert!(from_str::<v1::StudySpec>(r#"{"name": "s"} {"#).is_err());
    }

    #[test]
    fn every_registered_message_name_is_in_the_descriptor_set() {
        assert!(REGISTERED.len() >= 10, "the registration macro produced only {REGISTERED:?}");
        for name in REGISTERED {
            descriptor(name).unwrap();
        }
    }
}
