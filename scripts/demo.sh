#!/usr/bin/env bash
# The demo (README's first command): builds robopt, then `robopt demo` starts an embedded
# server on a free port with a temporary data directory and optimizes the paper's 4-D rover
# path (rover4) under input noise σ = 0.02 twice — with robopt's default (robust UBO-Boltz) and with plain BO — each
# with four concurrent workers pulling suggestions over gRPC. It prints both recommendations
# side by side with their integrated outcomes and writes robopt-demo/rover4.png.
#
# Flags go to `robopt demo` (--budget, --sigma, --seed, --out); see `robopt demo --help`.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --locked -q -p robopt-cli --features lab
exec target/release/robopt demo "$@"
