//! Every error becomes one line, `CODE: message (hint)`, where CODE is a gRPC status name —
//! the server's own code for RPC failures, `INVALID_ARGUMENT` for bad input caught here,
//! `UNAVAILABLE` for a server that cannot be reached — so scripts can grep one format and
//! people get one sentence that says what to do next.

use std::fmt;

use robopt_client::spec::SpecError;
use robopt_client::ClientError;
use tonic::{Code, Status};

/// Bad input noticed by the CLI itself (a flag value, a file), reported as `INVALID_ARGUMENT`.
#[derive(Debug)]
pub struct UsageError(pub String);

impl fmt::Display for UsageError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for UsageError {}

/// An `anyhow` error carrying a [`UsageError`], for `return Err(usage(...))`.
pub fn usage(message: impl Into<String>) -> anyhow::Error {
    UsageError(message.into()).into()
}

/// The canonical upper-case name of a gRPC code, as the gRPC spec and grpcurl write it.
pub fn code_name(code: Code) -> &'static str {
    match code {
        Code::Ok => "OK",
        Code::Cancelled => "CANCELLED",
        Code::Unknown => "UNKNOWN",
        Code::InvalidArgument => "INVALID_ARGUMENT",
        Code::DeadlineExceeded => "DEADLINE_EXCEEDED",
        Code::NotFound => "NOT_FOUND",
        Code::AlreadyExists => "ALREADY_EXISTS",
        Code::PermissionDenied => "PERMISSION_DENIED",
        Code::ResourceExhausted => "RESOURCE_EXHAUSTED",
        Code::FailedPrecondition => "FAILED_PRECONDITION",
        Code::Aborted => "ABORTED",
        Code::OutOfRange => "OUT_OF_RANGE",
        Code::Unimplemented => "UNIMPLEMENTED",
        Code::Internal => "INTERNAL",
        Code::Unavailable => "UNAVAILABLE",
        Code::DataLoss => "DATA_LOSS",
        Code::Unauthenticated => "UNAUTHENTICATED",
    }
}

/// The code that describes `error`: that of the first status or typed error in its chain.
/// Errors of unknown kind (I/O on a local file, say) are `UNKNOWN`.
pub fn code_of(error: &anyhow::Error) -> Code {
    for cause in error.chain() {
        if let Some(status) = cause.downcast_ref::<Status>() {
            return status.code();
        }
        if let Some(client_error) = cause.downcast_ref::<ClientError>() {
            return client_error.code();
        }
        if cause.is::<SpecError>() || cause.is::<UsageError>() {
            return Code::InvalidArgument;
        }
    }
    Code::Unknown
}

/// `CODE: message (hint)` on one line. A `tonic::Status` contributes its message (its
/// `Display` is a debug dump), other causes their `Display`; causes are joined with `: `.
/// `server` is named in the hint for connection problems.
pub fn one_line(error: &anyhow::Error, server: &str) -> String {
    let code = code_of(error);
    let mut parts: Vec<String> = Vec::new();
    for cause in error.chain() {
        let text = match cause.downcast_ref::<Status>() {
            Some(status) if status.message().is_empty() => continue,
            Some(status) => status.message().to_string(),
            None => cause.to_string(),
        };
        // tonic repeats a transport cause inside the status message; say each thing once.
        if !parts.iter().any(|part| part.contains(&text)) {
            parts.push(text);
        }
    }
    let mut line = format!("{}: {}", code_name(code), parts.join(": "));
    if let Some(hint) = hint(code, &line, server) {
        line.push_str(&format!(" ({hint})"));
    }
    line.replace(['\n', '\r'], " ")
}

/// What to do next, for the codes where the fix is usually the same.
fn hint(code: Code, line: &str, server: &str) -> Option<String> {
    match code {
        // The server may give this hint itself; say it once.
        Code::NotFound if line.contains("no study") && !line.contains("robopt study list") => {
            Some("list studies with `robopt study list`".to_string())
        }
        // What a plaintext client sees when it talks to a TLS server.
        _ if line.contains("h2 protocol error") || line.contains("frame with invalid size") => {
            Some("does the server use TLS? then use an https:// URL with --tls-ca".to_string())
        }
        Code::Unauthenticated => {
            Some("pass the server's token with --token-file or ROBOPT_TOKEN_FILE".to_string())
        }
        Code::Unavailable if !line.contains("robopt-server running") && !line.contains("TLS handshake") => {
            Some(format!("is robopt-server running at {server}? set --server or ROBOPT_SERVER"))
        }
        _ => None,
    }
}

/// True if the error is a write to a closed stdout pipe.
pub fn is_broken_pipe(error: &anyhow::Error) -> bool {
    error.chain().any(|cause| {
        cause.downcast_ref::<std::io::Error>().is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
            || cause
                .downcast_ref::<csv::Error>()
                .is_some_and(|csv| matches!(csv.kind(), csv::ErrorKind::Io(io) if io.kind() == std::io::ErrorKind::BrokenPipe))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use anyhow::Context;

    const SERVER: &str = "http://127.0.0.1:50051";

    #[test]
    fn a_server_status_prints_its_code_and_message_with_a_hint() {
        let error = anyhow::Error::new(Status::not_found("no study 'push4'"));
        assert_eq!(
            one_line(&error, SERVER),
            "NOT_FOUND: no study 'push4' (list studies with `robopt study list`)"
        );
    }

    #[test]
    fn hints_are_not_repeated_or_given_where_they_do_not_fit() {
        let server_hinted = anyhow::Error::new(Status::not_found(
            "no study named \"x\" (list studies with `robopt study list`)",
        ));
        assert_eq!(
            one_line(&server_hinted, SERVER),
            "NOT_FOUND: no study named \"x\" (list studies with `robopt study list`)"
        );
        let missing_trial = anyhow::Error::new(Status::not_found("study \"arm\" has no trial 99"));
        assert_eq!(one_line(&missing_trial, SERVER), "NOT_FOUND: study \"arm\" has no trial 99");
    }

    #[test]
    fn context_added_to_a_status_comes_first_and_keeps_the_status_code() {
        let error = Err::<(), _>(Status::already_exists("trial 3 was already reported with value 1.5"))
            .context("reporting trial 3 of study demo")
            .unwrap_err();
        assert_eq!(code_of(&error), Code::AlreadyExists);
        assert_eq!(
            one_line(&error, SERVER),
            "ALREADY_EXISTS: reporting trial 3 of study demo: trial 3 was already reported with value 1.5"
        );
    }

    #[test]
    fn bad_input_is_invalid_argument() {
        let spec_error = robopt_client::spec::parse_parameter("x=double:1:0").unwrap_err();
        assert_eq!(
            one_line(&anyhow::Error::new(spec_error), SERVER),
            "INVALID_ARGUMENT: parameter \"x=double:1:0\": min must be less than max, got [1, 0]"
        );
        assert_eq!(
            one_line(&usage("--value must be finite"), SERVER),
            "INVALID_ARGUMENT: --value must be finite"
        );
    }

    #[test]
    fn unauthenticated_and_unavailable_get_hints_naming_the_fix() {
        let line = one_line(&anyhow::Error::new(Status::unauthenticated("missing bearer token")), SERVER);
        assert!(line
            .starts_with("UNAUTHENTICATED: missing bearer token (pass the server's token with --token-file"));
        let line = one_line(&anyhow::Error::new(Status::unavailable("server is shutting down")), SERVER);
        assert!(line.ends_with(
            "(is robopt-server running at http://127.0.0.1:50051? set --server or ROBOPT_SERVER)"
        ));
    }

    #[test]
    fn a_plaintext_client_talking_to_a_tls_server_is_told_so() {
        let status = Status::internal(
            "h2 protocol error: http2 error: connection error detected: frame with invalid size",
        );
        assert!(one_line(&anyhow::Error::new(status), SERVER)
            .ends_with("(does the server use TLS? then use an https:// URL with --tls-ca)"));
    }

    #[test]
    fn messages_are_flattened_to_one_line() {
        let line = one_line(&usage("first\nsecond"), SERVER);
        assert_eq!(line, "INVALID_ARGUMENT: first second");
    }

    #[test]
    fn unknown_errors_are_unknown() {
        let error = anyhow::Error::new(std::io::Error::other("disk on fire"));
        assert_eq!(one_line(&error, SERVER), "UNKNOWN: disk on fire");
    }

    #[test]
    fn broken_pipes_are_recognised_through_context() {
        let error = Err::<(), _>(std::io::Error::from(std::io::ErrorKind::BrokenPipe))
            .context("writing")
            .unwrap_err();
        assert!(is_broken_pipe(&error));
        assert!(!is_broken_pipe(&usage("x")));
    }

    #[test]
    fn every_code_has_a_distinct_name() {
        let codes = (0..=16).map(Code::from_i32).map(code_name).collect::<std::collections::HashSet<_>>();
        assert_eq!(codes.len(), 17);
    }
}
