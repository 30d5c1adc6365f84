#!/usr/bin/env bash
# The demo (README's first command), on an embedded default: starts a robopt server on a
# free port with a temporary data directory, then optimizes the paper's 4-D rover path
# (rover4, hill map) under input noise σ = 0.02 twice — with UBO-Boltz and with plain BO —
# each with four concurrent workers pulling suggestions over gRPC, and prints both
# recommendations side by side with their integrated outcomes under the noise.
#
# Options through the environment: BUDGET (trials per study, default 60), SIGMA (0.02).
set -euo pipefail
cd "$(dirname "$0")/.."
BUDGET=${BUDGET:-60}
SIGMA=${SIGMA:-0.02}

cargo build --release --bins --locked -q
bin=target/release
data=$(mktemp -d)
log=$(mktemp)
cleanup() { [ -n "${server_pid:-}" ] && kill "$server_pid" 2>/dev/null; wait 2>/dev/null; rm -rf "$data" "$log"; }
trap cleanup EXIT

coproc SERVER { exec "$bin/robopt-server" --listen 127.0.0.1:0 --data-dir "$data" 2>"$log"; }
server_pid=$SERVER_PID
read -r line <&"${SERVER[0]}"
addr=${line#listening on }
export ROBOPT_SERVER="http://$addr"
echo "robopt-server on $addr (data in $data)"

for strategy in ubo-boltz bo; do
  "$bin/robopt" study create --name "rover4-$strategy" --from-evaluator rover4 \
    --strategy "$strategy" --input-noise "$SIGMA" --seed 1 >/dev/null
  echo "== $strategy: $BUDGET trials of rover4 with input noise σ = $SIGMA, 4 workers"
  "$bin/robopt-worker" run --study "rover4-$strategy" --evaluator rover4 --concurrency 4 \
    --max-trials "$BUDGET" --input-noise "$SIGMA" --seed 1
done

# The integrated outcome g(x) = E[f(x + ε)] over 1000 perturbations shared by both answers
# (common random numbers): the cost the rover really pays on average when it executes the
# recommended path under the input noise.
for strategy in ubo-boltz bo; do
  echo "== recommendation of $strategy (rover4 cost, lower is better)"
  "$bin/robopt" best --study "rover4-$strategy"
  "$bin/robopt" best --study "rover4-$strategy" --json |
    python3 -c 'import json,sys; p=json.load(sys.stdin)["parameters"]; print(json.dumps([p[k] for k in ("p1_x","p1_y","p2_x","p2_y")]))' |
    "$bin/robopt-worker" integrate --evaluator rover4 --sigma "$SIGMA" --samples 1000 --seed 42 |
    python3 -c 'import json,sys; g=json.load(sys.stdin); print("integrated outcome g = %.4f (std over the noise %.4f)" % (g["mean"], g["std_dev"]))'
done
