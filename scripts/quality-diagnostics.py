#!/usr/bin/env python3
"""Diagnostics of the recommendations in experiment run files (docs/quality.md).

For each experiment directory given (default: every docs/results/*/), per method:
how often the final recommendation is the best observed trial, and how well the model's
robust estimate ĝ (and, where recorded, its standard deviation s_g) predicts the true
integrated outcome g of the recommendation at the last checkpoint.

    scripts/quality-diagnostics.py [DIR ...]
"""
import glob
import json
import pathlib
import statistics
import sys

root = pathlib.Path(__file__).resolve().parent.parent
dirs = sys.argv[1:] or sorted(glob.glob(str(root / "docs" / "results" / "*")))
print("| setting | method | reps | recommendation = best observed | median abs(g − ĝ) | median z = (g − ĝ)/s_g | abs(z) < 2 |")
print("|---|---|---|---|---|---|---|")
for directory in dirs:
    settings = json.loads(pathlib.Path(directory, "experiment.json").read_text())
    maximize = settings["goal"] == "maximize"
    methods = sorted({path.name.rsplit("-rep", 1)[0] for path in pathlib.Path(directory, "runs").glob("*.json")})
    for method in methods:
        runs = [json.loads(p.read_text()) for p in sorted(pathlib.Path(directory, "runs").glob(f"{method}-rep*.json"))]
        best_observed, errors, zs = 0, [], []
        for run in runs:
            last = run["checkpoints"][-1]
            values = run["values"]
            best = max(values) if maximize else min(values)
            best_observed += last["observed_value"] == best
            if last.get("robust_value") is not None:
                errors.append(abs(last["g"] - last["robust_value"]))
            if last.get("robust_std_dev"):
                zs.append((last["g"] - last["robust_value"]) / last["robust_std_dev"])
        error = f"{statistics.median(errors):.3g}" if errors else "—"
        z = f"{statistics.median(zs):.2f}" if zs else "—"
        calibrated = f"{sum(abs(v) < 2 for v in zs)}/{len(zs)}" if zs else "—"
        name = pathlib.Path(directory).name
        print(f"| {name} | {method} | {len(runs)} | {best_observed}/{len(runs)} | {error} | {z} | {calibrated} |")
