#!/usr/bin/env python3
"""The robust-quality target table (docs/quality.md, docs/results.md): for every setting of
the paper's protocol, robopt's default (`robust`) against plain BO and the paper's UBO-Boltz
at 100 evaluations, paired by repetition (mean difference ± 95% half-width, Student t), and
the mean g of `robust` against its target.

    scripts/robust-targets.py            # markdown table from docs/results/*/runs
    scripts/robust-targets.py docs/results/slice-brackets   # `robust` runs from there instead
"""
import json
import math
import pathlib
import statistics
import sys

root = pathlib.Path(__file__).resolve().parent.parent / "docs" / "results"
# (directory, target on robust's mean g: (comparison, threshold), extra check)
SETTINGS = [
    ("rkhs-sigma0.02", (">=", 4.80)),
    ("gm-sigma0.02", (">=", 0.0619)),
    ("michalewicz4-sigma0.02", ("<=", -2.7)),
    ("push3-sigma0.02", ("<=", 0.30)),
    ("push4-sigma0.01", ("<=", 0.45)),
    ("rover4-sigma0.015", ("<=", 0.45)),
    ("rover4-sigma0.02", ("<=", 0.45)),
]
T95 = {n: t for n, t in zip(range(1, 31), [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262,
                                            2.228, 2.201, 2.179, 2.160, 2.145, 2.131, 2.120, 2.110, 2.101,
                                            2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052,
                                            2.048, 2.045, 2.042])}


# Where the `robust` runs come from (the baselines always come from docs/results).
robust_root = pathlib.Path(sys.argv[1]).resolve() if len(sys.argv) > 1 else root


def final_g(directory, method, base=None):
    runs = {}
    for path in ((base or root) / directory / "runs").glob(f"{method}-rep*.json"):
        run = json.loads(path.read_text())
        runs[run["rep"]] = run["checkpoints"][-1]["g"]
    return runs


def paired(a, b, sign):
    reps = sorted(set(a) & set(b))
    diffs = [sign * (a[r] - b[r]) for r in reps]
    if len(diffs) < 2:
        return "—"
    mean = statistics.fmean(diffs)
    half = T95[len(diffs) - 1] * statistics.stdev(diffs) / math.sqrt(len(diffs))
    verdict = "better" if mean - half > 0 else "worse" if mean + half < 0 else "level"
    return f"{mean:+.3g} ± {half:.2g} ({verdict})"


print("| setting | reps | robust mean g | target | met | BO mean g (all its reps) | robust vs BO (paired) | UBO-Boltz mean g (all its reps) | robust vs UBO-Boltz (paired) | robust runs < 0.6 |")
print("|---|---|---|---|---|---|---|---|---|---|")
for directory, (op, threshold) in SETTINGS:
    settings = json.loads((root / directory / "experiment.json").read_text())
    sign = 1.0 if settings["goal"] == "maximize" else -1.0
    robust = final_g(directory, "robust", robust_root)
    bo, paper = (final_g(directory, m) for m in ("bo", "ubo-boltz"))
    if not robust:
        continue
    mean = statistics.fmean(robust.values())
    met = mean >= threshold if op == ">=" else mean <= threshold
    below = f"{sum(v < 0.6 for v in robust.values())}/{len(robust)}" if directory.startswith("rover4") else ""
    print(
        f"| {directory} | {len(robust)} | {mean:.4g} | {op} {threshold} | {'yes' if met else 'no'} "
        f"| {statistics.fmean(bo.values()):.4g} | {paired(robust, bo, sign)} "
        f"| {statistics.fmean(paper.values()):.4g} | {paired(robust, paper, sign)} | {below} |"
    )
