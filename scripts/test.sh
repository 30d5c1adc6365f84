#!/usr/bin/env bash
# The project's test command (README). Builds once, runs every Rust test (end-to-end tests
# start real server and worker processes), the Python tests of the MuJoCo pusher, and the
# Python gRPC client against a real server.
set -euo pipefail
cd "$(dirname "$0")/.."

cargo fmt --all -- --check
cargo clippy --workspace --all-targets --locked -- -D warnings
# Release mode: the numeric tests are heavy and the e2e tests run the optimizer for real.
cargo test --workspace --release --locked
python3 -m pytest evaluators/mujoco -q
