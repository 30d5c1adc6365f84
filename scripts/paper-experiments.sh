#!/usr/bin/env bash
# The full protocol of docs/design.md §6 / issue 5: 20 repetitions × 100 evaluations of BO, UBO,
# UBO-Boltz and UBO-Boltz with 4 workers, scored every 5 evaluations over 1000 perturbations,
# each problem into docs/results/PROBLEM-sigmaSIGMA/. Runs resume: rerun the same command after
# an interruption and only the missing runs are done.
#
#   scripts/paper-experiments.sh                      # every problem, one after the other
#   scripts/paper-experiments.sh rkhs:0.02 gm:0.02    # some of them
#
# ROBOPT (default target/release/robopt) picks the binary; REPS overrides the repetitions;
# SHARD=I/N runs only that shard of the repetitions (start one process per shard, e.g. 1/2
# and 2/2 on two cores or machines sharing the directory; the reports cover all of them).
# METHODS picks what runs (default: the paper's four and robopt's default, robust, with one
# and four workers); the reports then cover every method that has runs in the directory.
set -euo pipefail
cd "$(dirname "$0")/.."
ROBOPT=${ROBOPT:-target/release/robopt}
REPS=${REPS:-20}
METHODS=${METHODS:-bo,ubo,ubo-boltz,ubo-boltz-x4,robust,robust-x4}
shard=()
if [ -n "${SHARD:-}" ]; then
  shard=(--shard "$SHARD")
fi
problems=("$@")
if [ ${#problems[@]} -eq 0 ]; then
  problems=(rkhs:0.02 gm:0.02 michalewicz4:0.02 push3:0.02 push4:0.01 rover4:0.015 rover4:0.02)
fi
for entry in "${problems[@]}"; do
  problem=${entry%%:*}
  sigma=${entry#*:}
  echo "== $problem σ = $sigma ($(date -u +%FT%TZ))" >&2
  out="docs/results/$problem-sigma$sigma"
  "$ROBOPT" experiment --problem "$problem" --sigma "$sigma" --reps "$REPS" --budget 100 \
    --metric-every 5 --mc 1000 --seed 1 --methods "$METHODS" --out "$out" "${shard[@]}"
  # Report over every method with runs there (in the paper's order, then the rest).
  present=$(ls "$out/runs" | sed -E 's/-rep[0-9]+\.json$//' | sort -u)
  order=""
  for method in bo ubo ubo-boltz ubo-boltz-x4 ubo-boltz-glie ubo-boltz-glie-x4 robust robust-x4 $present; do
    if grep -qx -- "$method" <<< "$present" && ! grep -q ",$method," <<< ",$order,"; then
      order="${order:+$order,}$method"
    fi
  done
  "$ROBOPT" experiment --problem "$problem" --sigma "$sigma" --reps "$REPS" --budget 100 \
    --metric-every 5 --mc 1000 --seed 1 --methods "$order" --out "$out" --report-only > /dev/null
done
