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


updated = re.sub(r"<!-- summary ([\w.-]+) -->.*?<!-- /summary -->", body, text, flags=re.S)
# The robust preset's target table, from its own script.
targets = subprocess.run(
    [sys.executable, str(root / "scripts" / "robust-targets.py")], check=True, capture_output=True, text=True
).stdout.strip()
updated = re.sub(
    r"<!-- robust-targets -->.*?<!-- /robust-targets -->",
    lambda _: f"<!-- robust-targets -->\n{targets}\n<!-- /robust-targets -->",
    updated,
    flags=re.S,
)
results.write_text(updated)
print(f"refreshed {len(re.findall(r'<!-- summary ', updated))} tables in {results.relative_to(root)}")
