//! End-to-end tests: every test talks to a real server (in this process, or the
//! `robopt-server` binary; see `support`) over a real socket.

mod support;

mod bad_input;
mod categorical;
mod concurrency;
mod crash;
mod dashboard;
mod experiment;
mod lifecycle;
mod metrics;
mod python_client;
mod reflection;
mod replicas;
mod transfer;
mod workers;
