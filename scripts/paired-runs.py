#!/usr/bin/env python3
"""Paired comparison of one method's final g between two experiment directories (same
problem, same seeds, e.g. BACKGROUND vs SYNCHRONOUS refits): mean of each, the paired
difference B − A with its Student-t 95% interval over the repetitions both have.

    scripts/paired-runs.py METHOD DIR_A DIR_B [--method-b NAME]

A difference is "resolved" when its interval excludes 0; lower g is better for minimized
problems, higher for rkhs/gm (the sign is reported as is).
"""
import argparse
import json
import math
import pathlib
import statistics

# Two-sided 97.5% quantiles of Student's t for 1..30 degrees of freedom.
T975 = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
        2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
        2.052, 2.048, 2.045, 2.042]


def finals(directory: pathlib.Path, method: str) -> dict:
    out = {}
    for path in sorted((directory / "runs").glob(f"{method}-rep*.json")):
        run = json.loads(path.read_text())
        out[run["rep"]] = run["checkpoints"][-1]["g"]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("method")
    parser.add_argument("a", type=pathlib.Path)
    parser.add_argument("b", type=pathlib.Path)
    parser.add_argument("--method-b")
    args = parser.parse_args()
    a = finals(args.a, args.method)
    b = finals(args.b, args.method_b or args.method)
    reps = sorted(set(a) & set(b))
    if len(reps) < 2:
        raise SystemExit(f"need at least two common repetitions, found {len(reps)}")
    diffs = [b[r] - a[r] for r in reps]
    mean = statistics.fmean(diffs)
    half = T975[min(len(diffs) - 1, len(T975)) - 1] * statistics.stdev(diffs) / math.sqrt(len(diffs))
    verdict = "resolved" if abs(mean) > half else "not resolved"
    print(f"{args.b.name}: {len(reps)} reps · A {statistics.fmean(a[r] for r in reps):.4f} · "
          f"B {statistics.fmean(b[r] for r in reps):.4f} · B − A {mean:+.4f} ± {half:.4f} ({verdict})")


if __name__ == "__main__":
    main()
