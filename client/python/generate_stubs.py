#!/usr/bin/env python3
"""Regenerates the gRPC stubs the robopt package ships (robopt/v1/optimizer_pb2*.py) from
proto/robopt/v1/optimizer.proto, with grpcio-tools. The stubs are committed so that
`pip install ./client/python` needs no code generator; tests/test_stubs.py fails when they
are older than the .proto (run this script, then commit).

    python3 client/python/generate_stubs.py            # rewrite robopt/v1/ in place
    python3 client/python/generate_stubs.py OUT_DIR    # write elsewhere (the freshness test)
"""

import importlib.resources
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
PROTO_DIR = HERE.parent.parent / "proto"
PROTO_FILE = "robopt/v1/optimizer.proto"


def generate(out_dir: Path) -> None:
    """Writes robopt/v1/optimizer_pb2.py and optimizer_pb2_grpc.py under `out_dir`."""
    from grpc_tools import protoc

    well_known = importlib.resources.files("grpc_tools") / "_proto"
    status = protoc.main([
        "grpc_tools.protoc",
        f"-I{PROTO_DIR}",
        f"-I{well_known}",
        f"--python_out={out_dir}",
        f"--grpc_python_out={out_dir}",
        str(PROTO_DIR / PROTO_FILE),
    ])
    if status != 0:
        raise SystemExit(f"generate_stubs.py: protoc failed with status {status}")


if __name__ == "__main__":
    generate(Path(sys.argv[1]) if len(sys.argv) > 1 else HERE)
