#!/usr/bin/env bash
# The quick quality suite, for iterating on the optimizer: 10 repetitions of rkhs σ 0.02,
# michalewicz4 σ 0.02, push4 σ 0.01 and rover4 σ 0.02 for robopt's default (robust), the
# paper's UBO-Boltz and plain BO, 100 evaluations after each problem's initial design, scored
# every 5 evaluations over 1000 perturbations, seed 1 — the protocol of docs/results.md with
# half its repetitions. Sharded over two processes (one per core); resumable like any
# experiment. About an hour on two cores.
#
#   scripts/quality-suite.sh [OUT]           # default OUT: quality-suite/
#   ALGORITHM='{"recommendationKappa": 0}' scripts/quality-suite.sh ablation-kappa0
#
# METHODS, REPS and PROBLEMS override the defaults; ALGORITHM lays AlgorithmConfig fields
# (proto3 JSON) over every method's. Each problem's summary.md in OUT has the paired
# comparisons (robust vs bo, robust vs ubo-boltz).
set -euo pipefail
cd "$(dirname "$0")/.."
ROBOPT=${ROBOPT:-target/release/robopt}
OUT=${1:-quality-suite}
REPS=${REPS:-10}
METHODS=${METHODS:-robust,ubo-boltz,bo}
read -r -a problems <<< "${PROBLEMS:-rkhs:0.02 michalewicz4:0.02 push4:0.01 rover4:0.02}"
extra=()
if [ -n "${ALGORITHM:-}" ]; then
  extra=(--algorithm "$ALGORITHM")
fi
[ -x "$ROBOPT" ] || cargo build --release --locked -p robopt-cli --features lab
run_shard() {
  local shard=$1
  for entry in "${problems[@]}"; do
    local problem=${entry%%:*} sigma=${entry#*:}
    echo "== shard $shard: $problem σ = $sigma ($(date -u +%FT%TZ))" >&2
    "$ROBOPT" experiment --problem "$problem" --sigma "$sigma" --reps "$REPS" --budget 100 \
      --metric-every 5 --mc 1000 --seed 1 --methods "$METHODS" --shard "$shard/2" \
      --out "$OUT/$problem-sigma$sigma" "${extra[@]}"
  done
}
run_shard 1 &
first=$!
run_shard 2
wait "$first"
for entry in "${problems[@]}"; do
  problem=${entry%%:*} sigma=${entry#*:}
  # Rewrite the reports over both shards' runs.
  "$ROBOPT" experiment --problem "$problem" --sigma "$sigma" --reps "$REPS" --budget 100 \
    --metric-every 5 --mc 1000 --seed 1 --methods "$METHODS" --out "$OUT/$problem-sigma$sigma" \
    "${extra[@]}" --report-only > /dev/null
  sed -n '/| claim |/,/^$/p' "$OUT/$problem-sigma$sigma/summary.md"
done
