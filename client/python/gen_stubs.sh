#!/usr/bin/env sh
# Generates Python stubs for robopt.v1 into client/python/gen/ (not committed), for use in
# your own code: `sys.path.insert(0, "client/python/gen")`, then
# `from robopt.v1 import optimizer_pb2, optimizer_pb2_grpc`. example.py does this by itself.
set -eu
here=$(cd "$(dirname "$0")" && pwd)
proto_dir=${1:-"$here/../../proto"}
python3 - "$proto_dir" "$here/gen" <<'PY'
import importlib.resources, sys
from grpc_tools import protoc
proto_dir, out_dir = sys.argv[1], sys.argv[2]
import os; os.makedirs(out_dir, exist_ok=True)
well_known = importlib.resources.files("grpc_tools") / "_proto"
sys.exit(protoc.main(["grpc_tools.protoc", f"-I{proto_dir}", f"-I{well_known}", f"--python_out={out_dir}",
                      f"--grpc_python_out={out_dir}", f"{proto_dir}/robopt/v1/optimizer.proto"]))
PY
echo "stubs written to $here/gen"
