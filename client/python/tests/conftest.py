"""A real robopt-server for the tests: the release binary (ROBOPT_SERVER overrides the
path; otherwise it is looked for in Cargo's target directory, CARGO_TARGET_DIR when set), on a
free port, with a fresh data directory, stopped after the session."""

import os
import socket
import subprocess
import tempfile
import time
from pathlib import Path

import sys

import pytest

ROOT = Path(__file__).resolve().parents[3]
# The package's source, not an installed copy, is what the tests exercise.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(extra):
    target = Path(os.environ.get("CARGO_TARGET_DIR") or ROOT / "target")
    if not target.is_absolute():
        # Relative to where cargo ran: scripts/test.sh runs it from the repository root.
        target = ROOT / target
    binary = Path(os.environ.get("ROBOPT_SERVER", target / "release" / "robopt-server"))
    if not binary.is_file():
        pytest.fail(f"{binary} is missing: build it with `cargo build --release --bin robopt-server`")
    data = tempfile.TemporaryDirectory()
    port = _free_port()
    address = f"127.0.0.1:{port}"
    process = subprocess.Popen(
        [str(binary), "--listen", address, "--data-dir", data.name, *extra],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    deadline = time.time() + 60
    while True:
        try:
            with socket.create_connection(("127.0.0.1", port), 0.2):
                break
        except OSError:
            if process.poll() is not None:
                raise RuntimeError(f"robopt-server exited: {process.stderr.read().decode()}")
            if time.time() > deadline:
                process.kill()
                raise RuntimeError(f"robopt-server did not listen on {address} within 60 s")
            time.sleep(0.05)
    return process, data, address


@pytest.fixture(scope="session")
def server():
    process, data, address = _start([])
    yield address
    process.terminate()
    process.wait(timeout=30)
    data.cleanup()


@pytest.fixture(scope="session")
def secured_server():
    token_file = tempfile.NamedTemporaryFile("w", suffix=".token", delete=False)
    token_file.write("s3cret\n")
    token_file.close()
    process, data, address = _start(["--auth-token-file", token_file.name])
    yield address
    process.terminate()
    process.wait(timeout=30)
    data.cleanup()
    os.unlink(token_file.name)
