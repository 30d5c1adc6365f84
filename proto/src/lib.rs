//! The robopt gRPC API, `robopt.v1`: the `.proto` in `proto/robopt/v1/` is the manual for
//! clients in every language; this crate holds the generated tonic/prost code for Rust.
//!
//! The server implements [`v1::optimizer_server::Optimizer`]; Rust clients use
//! [`v1::optimizer_client::OptimizerClient`] (or the typed wrapper in `robopt-client`).

/// Generated messages and service stubs of package `robopt.v1`.
#[rustfmt::skip]
#[allow(missing_docs, clippy::all, clippy::pedantic)]
pub mod v1 {
    tonic::include_proto!("robopt.v1");
}

/// Encoded descriptors of every robopt service, served by gRPC reflection so `grpcurl list`
/// and `describe` work with no `.proto` at hand.
pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("robopt_descriptor");

pub use prost_types::Timestamp;

impl v1::ModelInput {
    /// The word people read for where a trial was modelled (`executed`, `intended`, or empty
    /// for UNSPECIFIED): one spelling for the CLI's table and CSV and the dashboard.
    pub fn label(self) -> &'static str {
        match self {
            v1::ModelInput::Executed => "executed",
            v1::ModelInput::Intended => "intended",
            v1::ModelInput::Unspecified => "",
        }
    }

    /// [`label`](Self::label) of a raw field value (empty when unknown).
    pub fn label_of(value: i32) -> &'static str {
        v1::ModelInput::try_from(value).map_or("", v1::ModelInput::label)
    }
}

pub mod validate;

#[cfg(test)]
mod tests {
    use super::*;
    use prost::Message;

    #[test]
    fn descriptor_set_decodes_and_names_the_optimizer_service() {
        let set = prost_types::FileDescriptorSet::decode(FILE_DESCRIPTOR_SET).expect("valid descriptor set");
        let services: Vec<_> = set
            .file
            .iter()
            .flat_map(|file| file.service.iter().map(move |s| format!("{}.{}", file.package(), s.name())))
            .collect();
        assert!(services.contains(&"robopt.v1.Optimizer".to_string()), "services: {services:?}");
    }
}
