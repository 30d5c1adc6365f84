#!/usr/bin/env bash
# The project's test command (README). Builds once in release mode (the numeric tests are
# heavy and the end-to-end tests run the optimizer for real), then runs every Rust test —
# the end-to-end tests start real robopt-server, robopt-worker and pusher.py processes and
# the Python gRPC client — and the Python tests of the MuJoCo pusher.
set -euo pipefail
cd "$(dirname "$0")/.."

cargo fmt --all -- --check
cargo clippy --workspace --all-targets --locked -- -D warnings
cargo build --workspace --release --bins --locked
cargo test --workspace --release --locked
python3 -m pytest evaluators/mujoco -q
