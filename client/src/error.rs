//! [`ClientError`]: everything that can go wrong before an RPC is sent. RPCs themselves return
//! `tonic::Status`, because its code (NOT_FOUND, ALREADY_EXISTS, UNAVAILABLE, …) is what a
//! caller branches on and wrapping it would only hide it.

use std::path::PathBuf;

/// Why a [`Client`](crate::Client) could not be built. Each variant keeps the bad input so the
/// message tells the user what to fix; [`ClientError::code`] gives the gRPC code a CLI prints.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ClientError {
    /// The server URL does not parse as a URI.
    #[error("invalid server URL {url:?} (expected e.g. http://127.0.0.1:50051)")]
    InvalidUrl {
        /// The URL as given.
        url: String,
        /// What tonic said about it.
        #[source]
        source: tonic::transport::Error,
    },
    /// The options contradict each other or a value is unusable (e.g. TLS CA with `http://`).
    #[error("{0}")]
    InvalidOptions(String),
    /// The CA certificate file could not be read.
    #[error("cannot read TLS CA certificate {}", path.display())]
    ReadCa {
        /// The file given as CA.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// tonic rejected the TLS configuration (e.g. a CA file that is not PEM).
    #[error("invalid TLS configuration")]
    Tls(#[source] tonic::transport::Error),
    /// The bearer token cannot be sent as an HTTP header value (empty, or not visible ASCII).
    #[error("invalid bearer token: {0}")]
    InvalidToken(&'static str),
    /// Every connection attempt failed.
    #[error("cannot connect to {url} after {attempts} attempt(s) (is robopt-server running there?)")]
    Unreachable {
        /// The server URL.
        url: String,
        /// How many times we dialled.
        attempts: u32,
        /// The last attempt's error.
        #[source]
        source: tonic::transport::Error,
    },
    /// The server answered but the TLS handshake failed (an untrusted or malformed
    /// certificate). Not retried: waiting does not fix a certificate.
    #[error(
        "TLS handshake with {url} failed (is the CA file the one that signed the server's certificate, \
         and the TLS domain the name in it?)"
    )]
    TlsHandshake {
        /// The server URL.
        url: String,
        /// The handshake error.
        #[source]
        source: tonic::transport::Error,
    },
}

impl ClientError {
    /// The gRPC code that best describes the error, so tools can report client-side and
    /// server-side failures in one format: a bad option is `InvalidArgument`, an unreachable
    /// server is `Unavailable` (worth retrying later).
    pub fn code(&self) -> tonic::Code {
        match self {
            ClientError::Unreachable { .. } | ClientError::TlsHandshake { .. } => tonic::Code::Unavailable,
            ClientError::InvalidUrl { .. }
            | ClientError::InvalidOptions(_)
            | ClientError::ReadCa { .. }
            | ClientError::Tls(_)
            | ClientError::InvalidToken(_) => tonic::Code::InvalidArgument,
        }
    }
}
