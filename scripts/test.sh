#!/usr/bin/env bash
# The project's test command (README), self-sufficient on a fresh machine: it creates a
# git-ignored virtual environment (.venv, or $ROBOPT_VENV) with the Python packages the tests
# need (the MuJoCo pusher, the Python gRPC client, pytest, grpcurl), adds rustfmt and clippy if they
# are missing, builds once in release mode (the numeric tests are heavy and the end-to-end
# tests run the optimizer for real), then runs every Rust test — the end-to-end tests start
# real robopt-server, robopt-worker and pusher.py processes and the Python gRPC client, with
# the environment's python3 first on PATH — and the Python tests: the MuJoCo pusher, and the
# robopt Python package (installed with pip like a user would) against a real server.
# The PostgreSQL backend is tested against a real PostgreSQL: a throwaway cluster in a
# temporary directory (scripts/postgres.sh, installing Debian's postgresql if missing); the
# store's contract tests and the replica tests use it, and the end-to-end suite runs a
# second time with every server on it.
set -euo pipefail
cd "$(dirname "$0")/.."

venv=${ROBOPT_VENV:-.venv}
if [ ! -x "$venv/bin/python3" ]; then
  echo "== creating the Python environment $venv"
  python3 -m venv "$venv"
fi
echo "== Python packages (MuJoCo pusher, Python gRPC client, pytest)"
"$venv/bin/python3" -m pip install --quiet --disable-pip-version-check \
  -r evaluators/mujoco/requirements.txt \
  -r client/python/requirements.txt \
  -r tests/requirements.txt \
  ./client/python
export PATH="$(cd "$venv/bin" && pwd):$PATH"

# The dashboard's test renders the page in a real browser: Debian's chromium.
if ! command -v chromium >/dev/null 2>&1; then
  echo "== installing chromium (the dashboard's browser test)"
  sudo_cmd=""
  [ "$(id -u)" = 0 ] || sudo_cmd=sudo
  $sudo_cmd apt-get install -y -qq --no-install-recommends chromium \
    || { $sudo_cmd apt-get update -qq && $sudo_cmd apt-get install -y -qq --no-install-recommends chromium; }
fi

if ! cargo fmt --version >/dev/null 2>&1 || ! cargo clippy --version >/dev/null 2>&1; then
  echo "== adding rustfmt and clippy"
  rustup component add rustfmt clippy
fi

# shellcheck source=scripts/postgres.sh
source scripts/postgres.sh
start_test_postgres

cargo fmt --all -- --check
# Every feature (the CLI's `lab`: demo and experiments), then the client-only CLI alone.
cargo clippy --workspace --all-targets --all-features --locked -- -D warnings
cargo clippy -p robopt-cli --all-targets --locked -- -D warnings
# The client-only CLI's own tests first: a later build with `lab` replaces its binary.
cargo test -p robopt-cli --release --locked
cargo build --workspace --release --bins --all-features --locked
cargo test --workspace --release --all-features --locked
echo "== the end-to-end suite again, every server on PostgreSQL (the replica tests ran above)"
# --workspace, not -p robopt-tests: the same feature set as the run above, so the suite's
# binary is reused instead of rebuilding 21 crates with the package's own features.
ROBOPT_E2E_BACKEND=postgres cargo test --workspace --release --all-features --locked --test e2e -- --skip replicas::
python3 -m pytest evaluators/mujoco client/python -q
