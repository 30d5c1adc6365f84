#!/usr/bin/env python3
"""Refreshes the tables in docs/results.md from each experiment's summary.md.

Every block between `<!-- summary DIR -->` and `<!-- /summary -->` is replaced by the body of
docs/results/DIR/summary.md (without its heading), so the prose around the tables stays
hand-written and the numbers always come from the experiment's own output.
"""
import pathlib
import re
import subprocess
import sys

root = pathlib.Path(__file__).resolve().parent.parent
results = root / "docs" / "results.md"
text = results.read_text()


def body(match):
    directory = match.group(1)
    summary = root / "docs" / "results" / directory / "summary.md"
    if not summary.exists():
        sys.exit(f"{summary} does not exist (run the experiment first)")
    table = summary.read_text().split("\n", 2)[2].strip()
    return f"<!-- summary {directory} -->\n{table}\n<!-- /summary -->"


updated = re.sub(r"<!-- summary ([\w./-]+) -->.*?<!-- /summary -->", body, text, flags=re.S)
# The robust preset's target tables, from their own script: `<!-- robust-targets -->` takes the
# `robust` runs of docs/results/*, `<!-- robust-targets DIR -->` those of docs/results/DIR/*.
def targets(match):
    directory = match.group(1)
    arguments = [str(root / "docs" / "results" / directory)] if directory else []
    table = subprocess.run(
        [sys.executable, str(root / "scripts" / "robust-targets.py"), *arguments],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    opening = f"robust-targets {directory}" if directory else "robust-targets"
    return f"<!-- {opening} -->\n{table}\n<!-- /robust-targets{' ' + directory if directory else ''} -->"


updated = re.sub(
    r"<!-- robust-targets ?([\w./-]*) -->.*?<!-- /robust-targets ?[\w./-]* -->", targets, updated, flags=re.S
)
results.write_text(updated)
print(f"refreshed {len(re.findall(r'<!-- summary ', updated))} tables in {results.relative_to(root)}")
