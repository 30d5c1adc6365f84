#!/usr/bin/env python3
"""How far the MuJoCo pusher is from the Box2D original, and what one evaluation costs.

For every sample of the Box2D reference files (``reference/push3.json``, ``push4.json``,
computed by the original pybox2d code), evaluate x in MuJoCo and report the median, p90 and max
of |f_MuJoCo - f_Box2D|, over all samples and over the starts that do not overlap the object
(|r| >= 1.4, docs/design.md §5.11), noise-free and with the recorded velocity noise. Then time
an evaluation directly (`PushSimulator.episode`), through the socket one request per round
trip, and through the socket as one batch, with one thread and with ``--workers`` processes.

Usage: ``python3 evaluators/mujoco/compare_box2d.py [--substeps 1 5] [--repeats 3]``.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import socket
import statistics
import subprocess
import sys
import time
from collections.abc import Sequence
from typing import Any

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import pusher  # noqa: E402

#: Starts closer than this put the hand inside the object, which each engine resolves its own way.
OVERLAP_RADIUS = 1.4


def load_samples(variant: str) -> list[dict[str, Any]]:
    """The reference samples of one variant."""
    with open(HERE / "reference" / f"{variant}.json", encoding="utf-8") as file:
        return json.load(file)["samples"]


def percentile(values: Sequence[float], fraction: float) -> float:
    """Linear-interpolated percentile (numpy's default rule), without needing numpy here."""
    ordered = sorted(values)
    position = fraction * (len(ordered) - 1)
    low = math.floor(position)
    high = min(low + 1, len(ordered) - 1)
    return ordered[low] + (ordered[high] - ordered[low]) * (position - low)


def summary(errors: Sequence[float]) -> str:
    """'median / p90 / max (n)' of absolute differences."""
    if not errors:
        return "no samples"
    return (
        f"median {statistics.median(errors):.4f}  p90 {percentile(errors, 0.9):.4f}  "
        f"max {max(errors):.4f}  (n = {len(errors)})"
    )


def correlation(first: Sequence[float], second: Sequence[float]) -> float:
    """Pearson correlation of two equally long value lists."""
    mean_first, mean_second = statistics.fmean(first), statistics.fmean(second)
    covariance = sum(
        (a - mean_first) * (b - mean_second) for a, b in zip(first, second, strict=True)
    )
    spread_first = math.sqrt(sum((a - mean_first) ** 2 for a in first))
    spread_second = math.sqrt(sum((b - mean_second) ** 2 for b in second))
    return covariance / (spread_first * spread_second)


def compare_values(variant: str, substeps: int) -> None:
    """Print the |Δf| statistics of one variant at one time step."""
    simulator = pusher.PushSimulator(pusher.VARIANTS[variant], substeps)
    samples = load_samples(variant)
    clean, noisy, clean_far, noisy_far, mujoco_values, box2d_values = [], [], [], [], [], []
    for sample in samples:
        value = simulator.episode(sample["x"]).distance_to_goal
        noisy_value = simulator.episode(sample["x"], sample["noise"]).distance_to_goal
        clean.append(abs(value - sample["f"]))
        noisy.append(abs(noisy_value - sample["f_noisy"]))
        mujoco_values.append(value)
        box2d_values.append(sample["f"])
        if math.hypot(*sample["x"][:2]) >= OVERLAP_RADIUS:
            clean_far.append(clean[-1])
            noisy_far.append(noisy[-1])
    print(f"{variant}, substeps {substeps} (dt = {pusher.CONTROL_DT / substeps:g} s):")
    print(f"  |Δf| all samples, noise-free:       {summary(clean)}")
    print(f"  |Δf| |r| >= {OVERLAP_RADIUS}, noise-free:       {summary(clean_far)}")
    print(f"  |Δf| all samples, recorded noise:   {summary(noisy)}")
    print(f"  |Δf| |r| >= {OVERLAP_RADIUS}, recorded noise:   {summary(noisy_far)}")
    print(f"  correlation of f (all, noise-free): {correlation(mujoco_values, box2d_values):.5f}")


class Server:
    """A pusher.py subprocess on an ephemeral port."""

    def __init__(self, variant: str, substeps: int, workers: int) -> None:
        self.process = subprocess.Popen(
            [
                sys.executable,
                str(HERE / "pusher.py"),
                "--variant",
                variant,
                "--port",
                "0",
                "--substeps",
                str(substeps),
                "--workers",
                str(workers),
            ],
            stdout=subprocess.PIPE,
            text=True,
        )
        assert self.process.stdout is not None
        first_line = self.process.stdout.readline()
        if not first_line.startswith("listening on "):
            self.process.kill()
            raise RuntimeError(f"server did not start: {first_line!r}")
        host, port = first_line.removeprefix("listening on ").strip().rsplit(":", 1)
        self.socket = socket.create_connection((host, int(port)), timeout=600)
        self.stream = self.socket.makefile("rwb")

    def ask(self, request: Any) -> Any:
        """One request line and its reply."""
        self.stream.write(json.dumps(request).encode() + b"\n")
        self.stream.flush()
        return json.loads(self.stream.readline())

    def stop(self) -> None:
        """Close the connection and end the subprocess."""
        self.stream.close()
        self.socket.close()
        self.process.terminate()
        self.process.wait(timeout=30)


def time_evaluations(variant: str, substeps: int, repeats: int, workers: int) -> None:
    """Print milliseconds per evaluation: direct, socket one by one, socket batched."""
    points = [sample["x"] for sample in load_samples(variant)] * repeats
    simulator = pusher.PushSimulator(pusher.VARIANTS[variant], substeps)
    started = time.perf_counter()
    direct = [simulator.episode(x).distance_to_goal for x in points]
    direct_ms = 1e3 * (time.perf_counter() - started) / len(points)

    server = Server(variant, substeps, 1)
    try:
        started = time.perf_counter()
        single = [server.ask({"id": i, "x": x})["value"] for i, x in enumerate(points)]
        single_ms = 1e3 * (time.perf_counter() - started) / len(points)
        started = time.perf_counter()
        batched = [
            r["value"] for r in server.ask([{"id": i, "x": x} for i, x in enumerate(points)])
        ]
        batch_ms = 1e3 * (time.perf_counter() - started) / len(points)
    finally:
        server.stop()
    parallel = Server(variant, substeps, workers)
    try:
        started = time.perf_counter()
        batch = [{"id": i, "x": x} for i, x in enumerate(points)]
        parallel_values = [r["value"] for r in parallel.ask(batch)]
        parallel_ms = 1e3 * (time.perf_counter() - started) / len(points)
    finally:
        parallel.stop()
    if not direct == single == batched == parallel_values:
        raise SystemExit("socket values differ from direct values: the server is not deterministic")
    print(
        f"{variant}, substeps {substeps}: ms per evaluation over {len(points)}: "
        f"direct {direct_ms:.2f}, socket one by one {single_ms:.2f}, "
        f"socket batch {batch_ms:.2f}, socket batch with {workers} workers {parallel_ms:.2f} "
        f"(all values identical)"
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Print the comparison and the timings."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--substeps", type=int, nargs="+", default=[1, 5])
    parser.add_argument(
        "--repeats", type=int, default=3, help="passes over the samples when timing"
    )
    parser.add_argument("--workers", type=int, default=2, help="processes for the parallel timing")
    args = parser.parse_args(argv)
    print(f"MuJoCo {pusher.mujoco.__version__}, goal {pusher.GOAL}; Box2D f from reference/*.json")
    for substeps in args.substeps:
        for variant in ("push3", "push4"):
            compare_values(variant, substeps)
    print()
    for substeps in args.substeps:
        for variant in ("push3", "push4"):
            time_evaluations(variant, substeps, args.repeats, args.workers)
    return 0


if __name__ == "__main__":
    sys.exit(main())
