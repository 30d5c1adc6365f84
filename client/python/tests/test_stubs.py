"""The committed stubs are what generate_stubs.py makes from the .proto today."""

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(HERE))

import generate_stubs  # noqa: E402


def test_the_committed_stubs_match_the_proto(tmp_path):
    generate_stubs.generate(tmp_path)
    for name in ["optimizer_pb2.py", "optimizer_pb2_grpc.py"]:
        fresh = (tmp_path / "robopt" / "v1" / name).read_text()
        committed = (HERE / "robopt" / "v1" / name).read_text()
        assert fresh == committed, f"robopt/v1/{name} is stale: run python3 client/python/generate_stubs.py"
