#!/usr/bin/env bash
# How many model fits two replicas on one PostgreSQL database sample between them for one
# study, and what CPU they use: the measurement behind docs/performance.md, "Replicas sample a
# study once per data version". Two robopt-server processes share a fresh database; two
# robopt-worker processes of LOOPS loops each know both (calls are balanced over them) and run
# TRIALS trials of michalewicz4 (4-D, σ = 0.02, the default robust preset). Prints one line:
# sampled fits and CPU seconds per replica, and the wall time.
#
#   scripts/replica-fits.sh [SERVER_BINARY] [background|synchronous]
#
# SERVER_BINARY defaults to target/release/robopt-server (build it, robopt and robopt-worker
# with `cargo build --release --all-features`); pass an older build's binary to compare. Uses
# ROBOPT_TEST_POSTGRES (a superuser URL) when set, else starts a throwaway cluster
# (scripts/postgres.sh). TRIALS (default 120) and LOOPS (default 4) come from the environment.
set -euo pipefail
cd "$(dirname "$0")/.."
server=${1:-target/release/robopt-server}
refit=${2:-background}
trials=${TRIALS:-120}
loops=${LOOPS:-4}
# shellcheck source=scripts/postgres.sh
source scripts/postgres.sh
start_test_postgres >/dev/null
psql=$(ls /usr/lib/postgresql/*/bin/psql 2>/dev/null | sort -V | tail -n 1)
db="replica_fits_$(date +%s%N)"
"${psql:-psql}" "$ROBOPT_TEST_POSTGRES" -qc "CREATE DATABASE $db" >/dev/null
url="${ROBOPT_TEST_POSTGRES%/*}/$db"
port() { python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
logs=$(mktemp -d)
pids=()
metrics=()
servers=()
for name in a b; do
  grpc=$(port)
  metrics_port=$(port)
  "$server" --database "$url" --database-connections 16 --listen "127.0.0.1:$grpc" \
    --metrics-listen "127.0.0.1:$metrics_port" >"$logs/$name.log" 2>&1 &
  pids+=($!)
  metrics+=("$metrics_port")
  servers+=("http://127.0.0.1:$grpc")
done
trap 'kill "${pids[@]}" 2>/dev/null || true' EXIT
# Both must listen before the first call: the client balances calls over the two.
for address in "${servers[@]}"; do
  hostport=${address#http://}
  for _ in $(seq 1 600); do
    (exec 3<>"/dev/tcp/${hostport%:*}/${hostport#*:}") 2>/dev/null && break
    sleep 0.1
  done
done
both=$(IFS=,; echo "${servers[*]}")
target/release/robopt --server "$both" study create --from-evaluator michalewicz4 \
  --name m4 --input-noise 0.02 --refit "$refit" >/dev/null
echo "== $server, $refit: $trials trials, 2 workers × $loops loops over both replicas" >&2
start=$(date +%s.%N)
workers=()
for seed in 1 2; do
  target/release/robopt-worker run --server "$both" --study m4 --evaluator michalewicz4 \
    --concurrency "$loops" --max-trials "$trials" --seed "$seed" --worker-id "w$seed" 2>>"$logs/workers.log" &
  workers+=($!)
done
wait "${workers[@]}"
end=$(date +%s.%N)
fits() { curl -s "http://127.0.0.1:$1/metrics" | awk '/^robopt_fits_total/ {s += $2} END {print s + 0}'; }
cpu() { awk '{printf "%.2f", ($14 + $15) / 100}' "/proc/$1/stat"; }
echo "sampled fits a=$(fits "${metrics[0]}") b=$(fits "${metrics[1]}"); server CPU s a=$(cpu "${pids[0]}") b=$(cpu "${pids[1]}"); wall $(python3 -c "print(f'{$end - $start:.2f}')") s"
