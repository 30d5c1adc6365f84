//! Typed async client for the robopt gRPC service (`robopt.v1.Optimizer`).
//!
//! # Brief overview
//! [`ConnectOptions`] says where the server is and how to reach it (bearer token, TLS, connect
//! timeout, retries). [`Client::connect`] dials it, retrying with exponential backoff and jitter
//! ([`Backoff`]) while the server is still starting, and returns a [`Client`]: a cheap-to-clone
//! handle with one async method per RPC, taking and returning the generated
//! [`robopt_proto::v1`] types so nothing is lost in translation. Methods that list things follow
//! every page for you; the `_page` variants hand pagination back to the caller.
//!
//! [`spec`] parses the small text formats people type (`x=double:0:1:log`, `k=v,…`) and JSON
//! study specs; [`json`] converts any robopt message to and from proto3 JSON using the
//! descriptors compiled into `robopt-proto`, so JSON written by the CLI, grpcurl and the Python
//! client look the same.
//!
//! # Layout
//! - `connect`: [`ConnectOptions`], [`Backoff`], the bearer-token interceptor, TLS.
//! - `client`: [`Client`] and its RPC methods.
//! - [`spec`], [`json`]: text and JSON helpers.
//! - `error`: [`ClientError`], the one error type for everything that is not an RPC status.

mod client;
mod connect;
mod error;
pub mod json;
pub mod spec;

pub use client::Client;
pub use connect::{Backoff, BearerAuth, ConnectOptions, DEFAULT_URL};
pub use error::ClientError;

/// The generated API types, re-exported so callers need no direct `robopt-proto` dependency.
pub use robopt_proto::v1 as pb;

/// The fields an `INVALID_ARGUMENT` status names in its `google.rpc.BadRequest` details, so
/// a caller can point at what to fix; and the type they come as.
pub use robopt_proto::validate::{field_violations, FieldViolation};
