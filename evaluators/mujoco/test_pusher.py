"""Tests of the MuJoCo pusher: its physics through `PushSimulator`, and its protocol through a
real server started as a subprocess on an ephemeral port (as a worker would use it).

Run from the repository root: ``python3 -m pytest evaluators/mujoco -q``.
"""

from __future__ import annotations

import json
import math
import pathlib
import socket
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from typing import Any

import pytest

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import pusher  # noqa: E402  (after the path fix, so pytest can run from any directory)

#: Seconds any single reply may take before a test fails instead of hanging.
REPLY_TIMEOUT = 60.0
#: A push3 start from the reference file: hand at (-4.38, 3.86) pushing for 1.77 s.
REFERENCE_PUSH3_X = [-4.377313999106695, 3.864770417766195, 17.685996083279758]


# --- Server fixtures ---------------------------------------------------------------------------


class RunningServer:
    """A pusher.py subprocess and the address it announced on its first stdout line."""

    def __init__(self, *flags: str, cwd: pathlib.Path | None = None) -> None:
        # stderr goes to a file, not a pipe: nobody reads a pipe while tests run, and MuJoCo's
        # warnings could fill it and block the server.
        self.stderr = tempfile.TemporaryFile(mode="w+")
        self.process = subprocess.Popen(
            [sys.executable, str(HERE / "pusher.py"), "--port", "0", *flags],
            stdout=subprocess.PIPE,
            stderr=self.stderr,
            text=True,
            cwd=cwd,
        )
        assert self.process.stdout is not None
        first_line = self.process.stdout.readline()
        if not first_line.startswith("listening on "):
            self.process.kill()
            self.process.wait()
            self.stderr.seek(0)
            raise RuntimeError(f"server did not start: {first_line!r} {self.stderr.read()}")
        host, port = first_line.removeprefix("listening on ").strip().rsplit(":", 1)
        self.address = (host, int(port))

    def connect(self) -> Connection:
        """A fresh client connection."""
        return Connection(self.address)

    def stop(self) -> None:
        """SIGTERM, then wait: the server must exit by itself."""
        self.process.terminate()
        self.process.communicate(timeout=30)
        assert self.process.returncode == 0

    def stderr_text(self) -> str:
        """Everything the server wrote to stderr so far."""
        self.stderr.flush()
        self.stderr.seek(0)
        return self.stderr.read()


class Connection:
    """One client connection speaking the line protocol."""

    def __init__(self, address: tuple[str, int]) -> None:
        self.socket = socket.create_connection(address, timeout=REPLY_TIMEOUT)
        self.stream = self.socket.makefile("rwb")

    def send_line(self, line: bytes) -> None:
        self.stream.write(line + b"\n")
        self.stream.flush()

    def read_reply(self) -> Any:
        line = self.stream.readline()
        assert line.endswith(b"\n"), f"connection closed instead of replying: {line!r}"
        return json.loads(line)

    def ask(self, request: Any) -> Any:
        """Send one JSON request (or batch) and return the decoded reply."""
        self.send_line(json.dumps(request).encode())
        return self.read_reply()

    def ask_raw(self, line: bytes) -> Any:
        self.send_line(line)
        return self.read_reply()

    def close(self) -> None:
        self.stream.close()
        self.socket.close()


@pytest.fixture(scope="module")
def push3_server() -> Iterator[RunningServer]:
    server = RunningServer("--variant", "push3")
    yield server
    server.stop()


@pytest.fixture(scope="module")
def push4_server() -> Iterator[RunningServer]:
    server = RunningServer("--variant", "push4")
    yield server
    server.stop()


@pytest.fixture()
def push3(push3_server: RunningServer) -> Iterator[Connection]:
    connection = push3_server.connect()
    yield connection
    connection.close()


def load_reference(variant: str) -> list[dict[str, Any]]:
    """The Box2D reference samples kept in the repository (reference/push*.json).

    See docs/design.md §0.
    """
    with open(HERE / "reference" / f"{variant}.json", encoding="utf-8") as file:
        return json.load(file)["samples"]


# --- Physics, on the simulator directly --------------------------------------------------------


def hand_alone_final_position(start: tuple[float, float], speed: float, n_push_steps: int):
    """Where the hand ends when it never touches the object, written as a 1-D recurrence
    along its straight path: the servo adds 0.3 (v_cmd - v) per 0.01 s, the friction joint
    removes up to 2 N (or stops the hand), and MuJoCo's semi-implicit Euler moves the
    position with the new velocity. The path is diagonal, so a per-axis friction cap (the
    law MuJoCo's frictionloss would give) would end elsewhere.
    """
    step, mass, max_force = 0.01, pusher.HAND_MASS, pusher.HAND_MAX_FRICTION_FORCE
    velocity, travelled = 0.0, 0.0
    for period in range(n_push_steps + pusher.COAST_STEPS):
        servo = mass * 30.0 * (speed - velocity) if period < n_push_steps else 0.0
        trial_velocity = velocity + step * servo / mass
        friction = -min(max_force, mass * trial_velocity / step)
        velocity = trial_velocity + step * friction / mass
        travelled += step * velocity
    distance = math.hypot(*start)
    return (start[0] * (1 - travelled / distance), start[1] * (1 - travelled / distance))


def test_a_hand_that_misses_the_object_follows_the_servo_and_norm_capped_friction():
    simulator = pusher.PushSimulator(pusher.VARIANTS["push3"])
    start = (4.0, 3.0)  # 5 from the object; a 1 s push covers about 4.4 of it, so no contact
    episode = simulator.episode((start[0], start[1], 1.0))
    expected = hand_alone_final_position(start, 5.0, 10)
    assert episode.n_push_steps == 10
    assert episode.hand_final[0] == pytest.approx(expected[0], abs=1e-9)
    assert episode.hand_final[1] == pytest.approx(expected[1], abs=1e-9)
    assert episode.hand_final[2] == pytest.approx(math.atan(3.0 / 4.0), abs=1e-12)
    # The object was never touched, so it is still at the origin.
    assert episode.object_final == (0.0, 0.0)
    assert episode.distance_to_goal == math.hypot(4.0, 1.5)


def test_push4_aims_at_the_origin_and_only_turns_the_hand():
    simulator = pusher.PushSimulator(pusher.VARIANTS["push4"])
    episode = simulator.episode((-3.0, -4.0, 0.5, 1.0))
    expected = hand_alone_final_position((-3.0, -4.0), 10.0, 5)
    assert episode.hand_final[0] == pytest.approx(expected[0], abs=1e-9)
    assert episode.hand_final[1] == pytest.approx(expected[1], abs=1e-9)
    assert episode.hand_final[2] == pytest.approx(1.0, abs=1e-12)


def test_friction_force_is_capped_in_norm_and_stops_slow_bodies():
    # Fast diagonal motion: the cap shortens the force but keeps its direction.
    force = pusher.capped_friction(3.0, 4.0, mass=1.0, max_force=5.0, step=0.01)
    assert force == pytest.approx((-3.0, -4.0))
    # Slow motion: exactly the force that stops the body within the step.
    assert pusher.capped_friction(0.03, -0.01, 1.0, 5.0, 0.01) == pytest.approx((-3.0, 1.0))
    assert pusher.capped_friction_torque(10.0, 1.0, 2.0, 0.01) == -2.0
    assert pusher.capped_friction_torque(-0.01, 1.0, 2.0, 0.01) == pytest.approx(1.0)


@pytest.mark.parametrize("variant, median_limit", [("push3", 0.05), ("push4", 0.2)])
def test_values_track_box2d_on_the_reference_samples(variant, median_limit):
    # An independent reference: the original Box2D code's f. MuJoCo is a different engine, so
    # the match is statistical (docs/design.md §5.11: medians 0.018 / 0.09 at this time step).
    # Starts overlapping the object (|r| < 1.4) are engine-specific and left out.
    simulator = pusher.PushSimulator(pusher.VARIANTS[variant])
    samples = [s for s in load_reference(variant) if math.hypot(*s["x"][:2]) >= 1.4]
    assert len(samples) >= 20
    errors = sorted(abs(simulator.episode(s["x"]).distance_to_goal - s["f"]) for s in samples)
    assert errors[len(errors) // 2] < median_limit
    if variant == "push3":
        assert errors[-1] < 0.1  # push3's head-on pushes agree everywhere


def test_velocity_noise_changes_the_push_as_box2d_noise_does():
    simulator = pusher.PushSimulator(pusher.VARIANTS["push3"])
    sample = load_reference("push3")[0]
    noisy = simulator.episode(sample["x"], sample["noise"]).distance_to_goal
    assert noisy != simulator.episode(sample["x"]).distance_to_goal
    assert noisy == pytest.approx(sample["f_noisy"], abs=0.1)


def test_substeps_refine_the_same_task():
    coarse = pusher.PushSimulator(pusher.VARIANTS["push3"], substeps=1)
    fine = pusher.PushSimulator(pusher.VARIANTS["push3"], substeps=5)
    assert fine.model.opt.timestep == pytest.approx(0.002)
    value_coarse = coarse.episode(REFERENCE_PUSH3_X).distance_to_goal
    value_fine = fine.episode(REFERENCE_PUSH3_X).distance_to_goal
    assert value_coarse != value_fine
    assert value_fine == pytest.approx(load_reference("push3")[0]["f"], abs=0.02)


def test_degenerate_and_unservable_inputs_raise_episode_errors():
    simulator = pusher.PushSimulator(pusher.VARIANTS["push3"])
    with pytest.raises(pusher.EpisodeError, match="centre"):
        simulator.episode((0.0, 0.0, 5.0))
    with pytest.raises(pusher.EpisodeError, match="exceeds"):
        simulator.episode((1.0, 1.0, 1e9))
    # Out of the box but plausible under input noise: still evaluated (docs/design.md §5.7).
    assert math.isfinite(simulator.episode((-5.5, 0.2, 0.5)).distance_to_goal)


# --- Protocol, through the server --------------------------------------------------------------


def test_describe_gives_the_search_space(push3, push4_server):
    assert push3.ask({"describe": True}) == {
        "name": "mujoco-push3",
        "dim": 3,
        "lower": [-5.0, -5.0, 1.0],
        "upper": [5.0, 5.0, 30.0],
        "names": ["rx", "ry", "t_r"],
        "goal": "minimize",
    }
    connection = push4_server.connect()
    reply = connection.ask({"describe": True, "id": "d"})
    connection.close()
    assert reply["name"] == "mujoco-push4" and reply["dim"] == 4 and reply["id"] == "d"
    assert reply["upper"][3] == pytest.approx(2 * math.pi)


def test_same_request_gives_identical_values_across_connections(push3_server, push3):
    first = push3.ask({"id": 1, "x": REFERENCE_PUSH3_X})
    push3.ask({"id": 2, "x": [2.0, -1.0, 12.3]})  # a different episode in between
    second = push3.ask({"id": 3, "x": REFERENCE_PUSH3_X})
    other = push3_server.connect()
    third = other.ask({"id": 4, "x": REFERENCE_PUSH3_X})
    other.close()
    assert first["id"] == 1 and isinstance(first["value"], float)
    assert first["value"] == second["value"] == third["value"]


def test_pushing_towards_the_goal_beats_pushing_away(push3):
    goal_distance = math.hypot(*pusher.GOAL)
    unit = (pusher.GOAL[0] / goal_distance, pusher.GOAL[1] / goal_distance)
    # The hand moves towards the origin, so starting opposite the goal pushes the object at it.
    towards = push3.ask({"id": "t", "x": [-2.5 * unit[0], -2.5 * unit[1], 10.0]})["value"]
    away = push3.ask({"id": "a", "x": [2.5 * unit[0], 2.5 * unit[1], 10.0]})["value"]
    assert towards < goal_distance - 1.0 < goal_distance + 1.0 < away


BAD_REQUESTS = [
    (b'{"id": 1, "x": [1.0, 2.0]}', 1, "has 2 coordinates"),
    (b'{"id": 2, "x": [1.0, 2.0, 3.0, 4.0]}', 2, "has 4 coordinates"),
    (b'{"id": 3, "x": [NaN, 2.0, 3.0]}', 3, "not finite"),
    (b'{"id": 4, "x": [1.0, Infinity, 3.0]}', 4, "not finite"),
    (b'{"id": 5, "x": [1.0, 2.0, 1e999]}', 5, "not finite"),
    (b'{"id": 6, "x": [1.0, null, 3.0]}', 6, "not a number"),
    (b'{"id": 7, "x": [1.0, "2", 3.0]}', 7, "not a number"),
    (b'{"id": 8, "x": [true, 2.0, 3.0]}', 8, "not a number"),
    (b'{"id": 9, "x": "1,2,3"}', 9, "must be an array"),
    (b'{"id": 10}', 10, "missing x"),
    (b'{"id": 11, "x": [1.0, 2.0, 3.0], "noise": [0.1]}', 11, "noise has 1"),
    (b'{"id": 12, "x": [0.0, 0.0, 3.0]}', 12, "no push direction"),
    (b'{"id": 13, "x": [1.0, 2.0, 1e6]}', 13, "exceeds"),
    (b'{"id": 14, "x": [2.0, 1.0, 3.0], "noise": [1e300, 0.0]}', 14, "diverged"),
    # An input the episode code never expected (once a request left unanswered).
    (b'{"id": 15, "x": [1.0, 1.0, -1e308]}', 15, "episode failed"),
    (b'{"x": [1.0, 2.0, 3.0]}', None, "missing id"),
    (b'{"id": null, "x": [1.0, 2.0, 3.0]}', None, "missing id"),
    (b'{"id": [1], "x": [1.0, 2.0, 3.0]}', None, "id must be"),
    (b'{"describe": "yes"}', None, "describe must be true"),
    (b"this is not json", None, "not JSON"),
    (b'{"id": 1, "x": [1, 2, 3]', None, "not JSON"),
    (b"\xff\xfe", None, "not JSON"),
    (b"42", None, "JSON object"),
    (b'"x"', None, "JSON object"),
]


@pytest.mark.parametrize("line, expected_id, message", BAD_REQUESTS)
def test_bad_requests_get_error_replies_and_the_server_keeps_serving(
    push3, line, expected_id, message
):
    reply = push3.ask_raw(line)
    assert set(reply) == {"id", "error"}
    assert reply["id"] == expected_id
    assert message in reply["error"]
    good = push3.ask({"id": "after", "x": REFERENCE_PUSH3_X})
    assert good["id"] == "after" and isinstance(good["value"], float)


def test_an_over_long_line_closes_only_that_connection(push3_server):
    connection = push3_server.connect()
    connection.send_line(b'{"id": 1, "x": [' + b" " * (4 * pusher.MAX_LINE_BYTES) + b"1, 2, 3]}")
    reply = connection.read_reply()
    assert reply["id"] is None and "longer than" in reply["error"]
    assert connection.stream.readline() == b""  # closed by the server
    connection.close()
    fresh = push3_server.connect()
    assert isinstance(fresh.ask({"id": 2, "x": REFERENCE_PUSH3_X})["value"], float)
    fresh.close()


def test_a_batch_is_answered_in_order_with_the_single_request_values(push3):
    points = [REFERENCE_PUSH3_X, [2.0, -1.0, 12.3], [-3.0, -1.0, 25.0]]
    singles = [push3.ask({"id": i, "x": x})["value"] for i, x in enumerate(points)]
    batch = [{"id": i, "x": x} for i, x in enumerate(points)]
    batch.insert(1, {"id": "bad", "x": [1.0]})
    batch.append(7)
    replies = push3.ask(batch)
    assert [r["id"] for r in replies] == [0, "bad", 1, 2, None]
    assert [replies[0]["value"], replies[2]["value"], replies[3]["value"]] == singles
    assert "has 1 coordinates" in replies[1]["error"]
    assert "JSON object" in replies[4]["error"]
    assert push3.ask([]) == []


def test_a_batch_line_counts_as_its_episodes_against_the_connection_allowance():
    limit = pusher.MAX_EPISODES_IN_FLIGHT_PER_CONNECTION
    request = pusher.EvalRequest(1, (0.0, 0.0, 1.0), (0.0, 0.0))
    assert pusher.line_weight(request) == 1
    assert pusher.line_weight([request] * 3) == 3
    assert pusher.line_weight([]) == 1
    # A batch beyond the allowance takes all of it (it runs alone) rather than waiting forever.
    assert pusher.line_weight([request] * (10 * limit)) == limit


def test_a_batch_larger_than_the_allowance_is_answered_while_other_lines_wait(push3_server):
    limit = pusher.MAX_EPISODES_IN_FLIGHT_PER_CONNECTION
    connection = push3_server.connect()
    big = [{"id": i, "x": [2.0, -1.0, 1.0 + i % 7]} for i in range(limit + 6)]
    connection.send_line(json.dumps(big).encode())
    connection.send_line(json.dumps({"id": "after", "x": [2.0, -1.0, 2.0]}).encode())
    first, second = connection.read_reply(), connection.read_reply()
    replies = {"batch": first, "single": second} if isinstance(first, list) else {
        "batch": second,
        "single": first,
    }
    assert [r["id"] for r in replies["batch"]] == list(range(limit + 6))
    assert all(isinstance(r["value"], float) for r in replies["batch"])
    assert replies["single"]["id"] == "after"
    connection.close()


def test_noise_field_is_optional_and_zero_noise_is_no_noise(push3):
    plain = push3.ask({"id": 1, "x": REFERENCE_PUSH3_X})["value"]
    zero = push3.ask({"id": 2, "x": REFERENCE_PUSH3_X, "noise": [0.0, 0.0]})["value"]
    noisy = push3.ask({"id": 3, "x": REFERENCE_PUSH3_X, "noise": [-0.1, 0.2]})["value"]
    assert plain == zero != noisy


def test_pipelined_requests_and_a_final_line_without_newline_are_answered(push3_server):
    connection = push3_server.connect()
    for request_id in range(5):
        connection.send_line(
            json.dumps({"id": request_id, "x": [2.0, -1.0, 3.0 + request_id]}).encode()
        )
    connection.stream.write(b'{"id": "last", "x": [2.0, -1.0, 9.0]}')  # no newline, then EOF
    connection.stream.flush()
    connection.socket.shutdown(socket.SHUT_WR)
    replies = [connection.read_reply() for _ in range(6)]
    assert {r["id"] for r in replies} == {0, 1, 2, 3, 4, "last"}
    assert all(isinstance(r["value"], float) for r in replies)
    assert connection.stream.readline() == b""
    connection.close()


def test_concurrent_connections_are_served(push3_server):
    connections = [push3_server.connect() for _ in range(3)]
    for index, connection in enumerate(connections):
        connection.send_line(json.dumps([{"id": index, "x": [2.0, -1.0, 20.0]}] * 4).encode())
    replies = [connection.read_reply() for connection in connections]
    for index, batch in enumerate(replies):
        assert [r["id"] for r in batch] == [index] * 4
    assert len({r["value"] for batch in replies for r in batch}) == 1
    for connection in connections:
        connection.close()


def test_worker_processes_give_the_values_of_the_single_thread_server(push3):
    points = [REFERENCE_PUSH3_X, [2.0, -1.0, 12.3], [-3.0, -1.0, 25.0], [4.0, 4.0, 30.0]]
    batch = [{"id": i, "x": x} for i, x in enumerate(points)]
    expected = push3.ask(batch)
    server = RunningServer("--variant", "push3", "--workers", "2")
    try:
        connection = server.connect()
        assert connection.ask(batch) == expected
        connection.close()
    finally:
        server.stop()


def test_sigterm_stops_a_server_with_an_idle_connection_open():
    server = RunningServer("--variant", "push3")
    connection = server.connect()
    assert "value" in connection.ask({"id": 1, "x": REFERENCE_PUSH3_X})
    server.stop()  # asserts a clean exit within the timeout
    assert connection.stream.readline() == b""
    connection.close()


@pytest.mark.parametrize("workers", ["1", "2"])
def test_mujoco_warnings_go_to_stderr_not_a_log_file(tmp_path, workers):
    server = RunningServer("--variant", "push3", "--workers", workers, cwd=tmp_path)
    try:
        connection = server.connect()
        reply = connection.ask({"id": 1, "x": [2.0, 1.0, 3.0], "noise": [1e300, 0.0]})
        assert "diverged" in reply["error"]
        connection.close()
    finally:
        server.stop()
    assert "MuJoCo warning" in server.stderr_text()
    assert list(tmp_path.iterdir()) == []


def test_substeps_flag_renames_the_benchmark():
    server = RunningServer("--variant", "push4", "--substeps", "5")
    try:
        connection = server.connect()
        assert connection.ask({"describe": True})["name"] == "mujoco-push4-sub5"
        connection.close()
    finally:
        server.stop()
