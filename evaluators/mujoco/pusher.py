#!/usr/bin/env python3
"""The robot-pushing benchmark (push3 / push4) simulated in MuJoCo, served over TCP.

This is robopt's *socket evaluator* backend (docs/design.md §5.2): a separate benchmark that
reproduces the Box2D pushing task of Wang & Jegelka (docs/design.md §5.6–5.8) qualitatively
in MuJoCo, modelled as docs/design.md §5.11 advises. It is not a numerical copy of Box2D;
`compare_box2d.py` measures how far apart the two are.

Layout
------
* Physical constants and the two variants (:data:`VARIANTS`) come first, with their spec
  sections.
* :class:`PushSimulator` compiles the MJCF model once and runs one episode per call on a
  reused ``MjData`` (reset every time, so the result depends on the input only).
* :func:`parse_line` / :func:`parse_request` validate raw request bytes into
  :class:`EvalRequest` values or error replies; nothing past them re-checks input.
* :class:`PushServer` is an asyncio TCP server speaking newline-delimited JSON. Episodes run
  on an executor: one thread by default, or ``--workers N`` processes, each with its own
  compiled model, so a batch or several connections use several cores.

Protocol (one JSON value per line, UTF-8, replies newline-terminated)
---------------------------------------------------------------------
* ``{"id": ID, "x": [r_x, r_y, t_r(, r_theta)]}`` -> ``{"id": ID, "value": f}``, where f is
  the final distance of the object to the goal (4.0, 1.5), to be minimized. An optional
  ``"noise": [n_x, n_y]`` adds to the commanded velocity, as the original's N(0, 0.1²) draw
  does (docs/design.md §5.7); it defaults to none.
* A JSON array of such objects -> a JSON array of their replies, in the same order.
* ``{"describe": true}`` -> the search space: name, dim, lower, upper, names, goal.
* Anything malformed -> ``{"id": ID or null, "error": "..."}``; the connection stays open.
  A line longer than :data:`MAX_LINE_BYTES` gets an error reply and the connection closes,
  because the rest of that line cannot be framed reliably.
Replies to separate lines of one connection are sent as they finish, so with ``--workers``
above 1 they may come out of order; match them by ``id``.
"""

from __future__ import annotations

import argparse
import asyncio
import concurrent.futures
import dataclasses
import json
import math
import multiprocessing
import signal
import sys
from collections.abc import Callable, Sequence
from typing import Any

import mujoco

# --- The task, in the units of docs/design.md §5.7 ------------------------------------------

#: Control period of the original (TARGET_FPS = 100): the servo is updated once per period.
CONTROL_DT = 0.01
#: Steps the bodies coast after the push ends (the original's fixed 100, not "until rest").
COAST_STEPS = 100
#: Goal of the RA-L experiments (docs/design.md §5.7); f is the object's final distance to it.
GOAL = (4.0, 1.5)
#: Servo gain of the original ("force unit" 30 for a rectangular hand, docs/design.md §5.6).
SERVO_GAIN = 30.0

#: Box2D's mass and rotational inertia of the circular object (radius 1, density 0.05).
OBJECT_MASS = 0.15707963705062866
OBJECT_INERTIA = 0.07853981852531433
OBJECT_RADIUS = 1.0
#: Caps of the object's top-down friction joint (Box2D maxForce / maxTorque).
OBJECT_MAX_FRICTION_FORCE = 5.0
OBJECT_MAX_FRICTION_TORQUE = 2.0

#: Box2D's mass and inertia of the 0.6 x 2.0 hand (density 0.1), as its ComputeMass gives them.
HAND_MASS = 0.12000000476837158
HAND_INERTIA = 0.04360000044107437
#: Box half-extents; Box2D adds a 0.01 polygon skin, which the box reproduces by growing.
HAND_HALF_EXTENTS = (0.3 + 0.01, 1.0 + 0.01)
HAND_MAX_FRICTION_FORCE = 2.0
HAND_MAX_FRICTION_TORQUE = 2.0

#: Hand-object friction, Box2D's geometric mean sqrt(0.1 * 0.01).
CONTACT_FRICTION = math.sqrt(0.1 * 0.01)

#: Longest accepted pushing duration. The domain ends at 30; input noise may leave it
#: (docs/design.md §5.7), but an unbounded t_r would let one request occupy a worker
#: indefinitely.
MAX_PUSH_DURATION = 300.0
#: Longest accepted request line, in bytes (a 60-D batch of thousands of points fits easily).
MAX_LINE_BYTES = 1 << 20
#: Episodes one connection may have queued or running at once; reading pauses beyond it. A
#: batch line counts as its number of episodes (a batch larger than this runs alone), so a
#: client cannot queue 64 lines of thousands of episodes each.
MAX_EPISODES_IN_FLIGHT_PER_CONNECTION = 64


@dataclasses.dataclass(frozen=True)
class Variant:
    """One pushing benchmark: its search space and how x sets up the episode.

    See docs/design.md §5.7.
    """

    name: str
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    names: tuple[str, ...]
    #: Speed of the commanded hand velocity, which always points at the object's start.
    speed: float
    #: True for push4, whose x4 sets the hand's orientation; push3 aims the hand with atan.
    angle_is_input: bool

    @property
    def dim(self) -> int:
        """Number of inputs, so callers need not count bounds."""
        return len(self.lower)

    def describe(self) -> dict[str, Any]:
        """The reply to ``{"describe": true}``: what a worker needs to set up a study."""
        return {
            "name": self.name,
            "dim": self.dim,
            "lower": list(self.lower),
            "upper": list(self.upper),
            "names": list(self.names),
            "goal": "minimize",
        }


#: The two variants of docs/design.md §5.7, keyed by the ``--variant`` flag.
VARIANTS = {
    "push3": Variant(
        name="mujoco-push3",
        lower=(-5.0, -5.0, 1.0),
        upper=(5.0, 5.0, 30.0),
        names=("rx", "ry", "t_r"),
        speed=5.0,
        angle_is_input=False,
    ),
    "push4": Variant(
        name="mujoco-push4",
        lower=(-5.0, -5.0, 1.0, 0.0),
        upper=(5.0, 5.0, 30.0, 2.0 * math.pi),
        names=("rx", "ry", "t_r", "r_theta"),
        speed=10.0,
        angle_is_input=True,
    ),
}


# --- The simulation ----------------------------------------------------------------------------


class EpisodeError(ValueError):
    """An input the episode cannot be run for (degenerate, or too long to be served)."""


@dataclasses.dataclass(frozen=True)
class Episode:
    """Outcome of one push: what f is computed from, and what a comparison wants to see."""

    object_final: tuple[float, float]
    hand_final: tuple[float, float, float]
    n_push_steps: int

    @property
    def distance_to_goal(self) -> float:
        """The cost f = ||goal - object_final||, to be minimized (docs/design.md §5.7)."""
        return math.hypot(GOAL[0] - self.object_final[0], GOAL[1] - self.object_final[1])


def model_xml(substeps: int) -> str:
    """MJCF of the planar world (docs/design.md §5.11): two free planar bodies, one contact pair.

    Each body has world-aligned slide x, slide y and hinge z joints in that order, so its
    qvel is (v_x, v_y, omega) in world coordinates and its generalized mass is diagonal with
    Box2D's m, m, I. There is no gravity and no floor: the ground friction is applied by
    :class:`PushSimulator` as a force. The geoms collide only through the explicit pair
    (contype = conaffinity = 0 elsewhere).

    Departure from the advice of docs/design.md §5.11: the object is a *sphere* of radius 1, not
    a cylinder. Both bodies stay in the plane z = 0 and the box spans z in [-0.5, 0.5], so the
    sphere's closest point to the box is always at z = 0, where it is exactly Box2D's circle;
    MuJoCo also has an analytic sphere-box collider, while cylinder-box needs general convex
    collision. The contact is soft with time constant 2 dt and damping ratio 1, the stiffest
    that MuJoCo integrates stably, and without restitution. Auto-reset is off: MuJoCo would
    otherwise reset a diverging episode to its start and carry on, returning a finite but
    meaningless position; without it the NaN reaches the result and is reported.
    """
    timestep = CONTROL_DT / substeps
    hx, hy = HAND_HALF_EXTENTS
    return f"""
<mujoco model="robopt-pusher">
  <option timestep="{timestep!r}" gravity="0 0 0" integrator="Euler" cone="elliptic">
    <flag autoreset="disable"/>
  </option>
  <worldbody>
    <body name="object">
      <joint name="object_x" type="slide" axis="1 0 0"/>
      <joint name="object_y" type="slide" axis="0 1 0"/>
      <joint name="object_theta" type="hinge" axis="0 0 1"/>
      <inertial pos="0 0 0" mass="{OBJECT_MASS!r}" diaginertia="1 1 {OBJECT_INERTIA!r}"/>
      <geom name="object" type="sphere" size="{OBJECT_RADIUS!r}" contype="0" conaffinity="0"/>
    </body>
    <body name="hand">
      <joint name="hand_x" type="slide" axis="1 0 0"/>
      <joint name="hand_y" type="slide" axis="0 1 0"/>
      <joint name="hand_theta" type="hinge" axis="0 0 1"/>
      <inertial pos="0 0 0" mass="{HAND_MASS!r}" diaginertia="1 1 {HAND_INERTIA!r}"/>
      <geom name="hand" type="box" size="{hx!r} {hy!r} 0.5" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
  <contact>
    <pair geom1="hand" geom2="object" condim="3"
          friction="{CONTACT_FRICTION!r} {CONTACT_FRICTION!r} 0 0 0"
          solref="{2.0 * timestep!r} 1"/>
  </contact>
</mujoco>
"""


def capped_friction(
    velocity_x: float, velocity_y: float, mass: float, max_force: float, step: float
) -> tuple[float, float]:
    """Box2D's friction-joint force: the one that stops the body within one step,
    F = -m v / h, shortened to norm `max_force` if longer.

    The cap applies to the norm, as Box2D's friction joint does; MuJoCo's per-axis
    ``frictionloss`` would cap each axis instead and make the limit a square
    (docs/design.md §5.11).
    """
    scale = -mass / step
    force_x, force_y = scale * velocity_x, scale * velocity_y
    norm = math.hypot(force_x, force_y)
    if norm > max_force:
        shrink = max_force / norm
        force_x, force_y = force_x * shrink, force_y * shrink
    return force_x, force_y


def capped_friction_torque(
    angular_velocity: float, inertia: float, max_torque: float, step: float
) -> float:
    """The friction joint's torque: -I omega / h, clipped to +-`max_torque`."""
    torque = -inertia * angular_velocity / step
    return max(-max_torque, min(max_torque, torque))


class PushSimulator:
    """One variant's compiled model plus one reusable ``MjData``.

    Not thread-safe: each thread or process owns its own simulator.
    """

    def __init__(self, variant: Variant, substeps: int = 1) -> None:
        if substeps < 1:
            raise ValueError(f"substeps must be at least 1, got {substeps}")
        self.variant = variant
        self.substeps = substeps
        self.model = mujoco.MjModel.from_xml_string(model_xml(substeps))
        self.data = mujoco.MjData(self.model)
        self._step = self.model.opt.timestep

    def episode(self, x: Sequence[float], velocity_noise: Sequence[float] = (0.0, 0.0)) -> Episode:
        """Run one push from x (original units, already validated as finite, of the right
        length) and return where the bodies end.

        Timing as the original (docs/design.md §5.7): n = floor(10 t_r) control periods of servo
        pushing, then 100 periods of coasting; each period is `substeps` MuJoCo steps.
        Raises :class:`EpisodeError` for r = (0, 0), where the push direction is undefined
        (the original returns NaN there), for t_r above :data:`MAX_PUSH_DURATION`, and when
        the simulation diverges (absurd velocity noise, say).
        """
        start_x, start_y, push_duration = float(x[0]), float(x[1]), float(x[2])
        distance = math.hypot(start_x, start_y)
        if distance == 0.0:
            raise EpisodeError(
                "the hand starts at the object's centre (r_x = r_y = 0): no push direction"
            )
        if push_duration > MAX_PUSH_DURATION:
            raise EpisodeError(
                f"t_r = {push_duration} exceeds the served maximum {MAX_PUSH_DURATION}"
            )
        if self.variant.angle_is_input:
            hand_angle = float(x[3])
        elif start_x == 0.0:
            # Principal atan of +-infinity, as numpy's atan(r_y / r_x) gives it.
            hand_angle = math.copysign(math.pi / 2.0, start_y)
        else:
            hand_angle = math.atan(start_y / start_x)  # atan, not atan2: docs/design.md §5.7
        # The commanded velocity heads from the hand's start towards the object's (the origin).
        command_x = -self.variant.speed * start_x / distance + float(velocity_noise[0])
        command_y = -self.variant.speed * start_y / distance + float(velocity_noise[1])
        # floor(10 t_r) as the original computes it: int(t_r * 10) truncates, which is the
        # floor for the t_r >= 0 it is given; a negative count just means no push.
        n_push_steps = max(0, math.floor(push_duration * 10.0))

        model, data, step = self.model, self.data, self._step
        mujoco.mj_resetData(model, data)
        data.qpos[3:6] = (start_x, start_y, hand_angle)
        qvel, applied = data.qvel, data.qfrc_applied
        substeps = self.substeps
        for period in range(n_push_steps + COAST_STEPS):
            pushing = period < n_push_steps
            if pushing:
                # The velocity servo, recomputed once per control period and held over it:
                # F = m_h * 30 * (v_cmd - v), tau = m_h * 30 * (0 - omega) (m_h, as Box2D's code).
                _, _, _, hand_vx, hand_vy, hand_w = qvel.tolist()
                servo_x = HAND_MASS * SERVO_GAIN * (command_x - hand_vx)
                servo_y = HAND_MASS * SERVO_GAIN * (command_y - hand_vy)
                servo_torque = -HAND_MASS * SERVO_GAIN * hand_w
            for _ in range(substeps):
                # tolist() gives Python floats, several times cheaper to compute with here
                # than numpy scalars; this loop is most of the cost of an evaluation.
                obj_vx, obj_vy, obj_w, hand_vx, hand_vy, hand_w = qvel.tolist()
                if pushing:
                    # Friction acts on the velocity the servo would reach in this step.
                    hand_vx += step * servo_x / HAND_MASS
                    hand_vy += step * servo_y / HAND_MASS
                    hand_w += step * servo_torque / HAND_INERTIA
                obj_fx, obj_fy = capped_friction(
                    obj_vx, obj_vy, OBJECT_MASS, OBJECT_MAX_FRICTION_FORCE, step
                )
                obj_torque = capped_friction_torque(
                    obj_w, OBJECT_INERTIA, OBJECT_MAX_FRICTION_TORQUE, step
                )
                hand_fx, hand_fy = capped_friction(
                    hand_vx, hand_vy, HAND_MASS, HAND_MAX_FRICTION_FORCE, step
                )
                hand_torque = capped_friction_torque(
                    hand_w, HAND_INERTIA, HAND_MAX_FRICTION_TORQUE, step
                )
                if pushing:
                    hand_fx += servo_x
                    hand_fy += servo_y
                    hand_torque += servo_torque
                applied[:] = (obj_fx, obj_fy, obj_torque, hand_fx, hand_fy, hand_torque)
                mujoco.mj_step(model, data)
        qpos = data.qpos
        if not all(math.isfinite(value) for value in qpos.tolist()):
            raise EpisodeError("the simulation diverged (non-finite body positions)")
        return Episode(
            object_final=(float(qpos[0]), float(qpos[1])),
            hand_final=(float(qpos[3]), float(qpos[4]), float(qpos[5])),
            n_push_steps=n_push_steps,
        )


# --- Requests ----------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class EvalRequest:
    """A validated ``{"id", "x"}`` request: finite coordinates of the variant's length."""

    request_id: Any
    x: tuple[float, ...]
    velocity_noise: tuple[float, float]


@dataclasses.dataclass(frozen=True)
class DescribeRequest:
    """A ``{"describe": true}`` request; its id, if it had one, is echoed back."""

    request_id: Any
    has_id: bool


@dataclasses.dataclass(frozen=True)
class ErrorReply:
    """A request that failed validation, already turned into the reply it gets."""

    request_id: Any
    message: str

    def to_json(self) -> dict[str, Any]:
        """The wire form ``{"id": …, "error": "…"}``."""
        return {"id": self.request_id, "error": self.message}


Parsed = EvalRequest | DescribeRequest | ErrorReply


def line_weight(parsed: Parsed | list[Parsed]) -> int:
    """How many in-flight units a parsed line takes: one per request of a batch, at least
    one, at most the whole per-connection allowance (so a large batch waits to run alone
    rather than forever)."""
    count = len(parsed) if isinstance(parsed, list) else 1
    return max(1, min(count, MAX_EPISODES_IN_FLIGHT_PER_CONNECTION))


def _is_number(value: Any) -> bool:
    """True for JSON numbers; JSON booleans arrive as Python bools, which are ints too."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _finite_coordinates(values: Any, field: str, length: int, what: str) -> tuple[float, ...]:
    """`values` as `length` finite floats, or a ValueError that names what is wrong."""
    if not isinstance(values, list):
        raise ValueError(f"{field} must be an array of {length} numbers")
    if len(values) != length:
        raise ValueError(f"{field} has {len(values)} coordinates; {what} takes {length}")
    coordinates = []
    for index, value in enumerate(values):
        if not _is_number(value):
            raise ValueError(f"{field}[{index}] is not a number")
        try:
            coordinate = float(value)
        except OverflowError:
            coordinate = math.inf  # an integer literal too large for a double
        if not math.isfinite(coordinate):
            raise ValueError(f"{field}[{index}] is not finite")
        coordinates.append(coordinate)
    return tuple(coordinates)


def _is_usable_id(value: Any) -> bool:
    """Ids are echoed verbatim, so they must be strings or numbers that JSON can encode."""
    if isinstance(value, str):
        return True
    if isinstance(value, int) and not isinstance(value, bool):
        return True
    return isinstance(value, float) and math.isfinite(value)


def parse_request(raw: Any, variant: Variant) -> Parsed:
    """Validate one decoded JSON value as a request (an element of a batch, or a whole line).

    Every violation becomes an :class:`ErrorReply` carrying the request's id when it has a
    usable one, so the client can tell which request failed.
    """
    if not isinstance(raw, dict):
        return ErrorReply(None, "request must be a JSON object")
    has_id = "id" in raw
    request_id = raw.get("id")
    id_is_usable = _is_usable_id(request_id)
    if "describe" in raw:
        if raw["describe"] is not True:
            return ErrorReply(request_id if id_is_usable else None, "describe must be true")
        if has_id and not id_is_usable:
            return ErrorReply(None, "id must be a string or a finite number")
        return DescribeRequest(request_id, has_id)
    if not has_id or request_id is None:
        return ErrorReply(None, "missing id")
    if not id_is_usable:
        return ErrorReply(None, "id must be a string or a finite number")
    if "x" not in raw:
        return ErrorReply(request_id, "missing x")
    try:
        x = _finite_coordinates(raw["x"], "x", variant.dim, variant.name)
        noise = (0.0, 0.0)
        if raw.get("noise") is not None:
            noise = _finite_coordinates(raw["noise"], "noise", 2, "the commanded velocity")
    except ValueError as error:
        return ErrorReply(request_id, str(error))
    return EvalRequest(request_id, x, (noise[0], noise[1]))


def parse_line(line: bytes, variant: Variant) -> Parsed | list[Parsed]:
    """Decode one protocol line: a single request, or a batch (a JSON array of requests)."""
    try:
        # Python's json accepts the NaN / Infinity literals some encoders emit; they are
        # then rejected as non-finite coordinates with a clear message.
        raw = json.loads(line.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as error:
        return ErrorReply(None, f"not JSON: {error}")
    except RecursionError:
        return ErrorReply(None, "not JSON: nested too deeply")
    if isinstance(raw, list):
        return [parse_request(element, variant) for element in raw]
    if not isinstance(raw, dict):
        return ErrorReply(None, "request must be a JSON object or an array of objects")
    return parse_request(raw, variant)


def encode_reply(reply: Any) -> bytes:
    """One reply line. NaN cannot occur in a reply: values are checked finite first."""
    return json.dumps(reply, separators=(",", ":"), allow_nan=False).encode("utf-8") + b"\n"


# --- Evaluation on an executor -----------------------------------------------------------------

#: The simulator of this executor thread or worker process, built once by `_init_simulator`.
#: The thread executor has exactly one thread, so a module global is never shared.
_simulator: PushSimulator | None = None


def _warn_on_stderr(message: str) -> None:
    """MuJoCo warning handler: one stderr line per warning."""
    print(f"pusher: MuJoCo warning: {message}", file=sys.stderr, flush=True)


def _init_simulator(variant_key: str, substeps: int) -> None:
    """Executor initializer: compile the model once per thread or process.

    Also sends MuJoCo's warnings to stderr: its default handler appends them to
    MUJOCO_LOG.TXT in the working directory, which would litter wherever the server runs.
    """
    global _simulator
    mujoco.set_mju_user_warning(_warn_on_stderr)
    _simulator = PushSimulator(VARIANTS[variant_key], substeps)


def _init_worker_process(variant_key: str, substeps: int) -> None:
    """Process-pool initializer: Ctrl-C reaches the whole process group, but only the parent
    should react (it shuts the pool down), so workers ignore SIGINT."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _init_simulator(variant_key, substeps)


def _evaluate(x: tuple[float, ...], velocity_noise: tuple[float, float]) -> tuple[bool, Any]:
    """Run one episode on this executor's simulator: (True, f) or (False, reason).

    Returns a plain tuple rather than raising, so a process pool ships it back cheaply.
    """
    if _simulator is None:
        return False, "evaluator not initialised"
    try:
        value = _simulator.episode(x, velocity_noise).distance_to_goal
    except EpisodeError as error:
        return False, str(error)
    except Exception as error:  # noqa: BLE001 - every request gets an answer, whatever broke
        # E.g. x = [1, 1, -1e308]: a duration too large to count steps for. The request
        # still gets its reply, and the connection keeps serving.
        return False, f"the episode failed: {type(error).__name__}: {error}"
    return True, value


#: How long a connection being closed for an over-long line may still send before it is cut.
LINGER_SECONDS = 2.0


async def _linger(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    """Close our side for writing, then read and drop what the client still sends.

    Closing a socket with unread input makes the kernel send a reset, which can destroy
    the error reply before the client reads it; draining first lets the reply arrive.
    """
    if writer.can_write_eof():
        writer.write_eof()
    deadline = asyncio.get_running_loop().time() + LINGER_SECONDS
    while True:
        remaining = deadline - asyncio.get_running_loop().time()
        if remaining <= 0:
            return
        try:
            chunk = await asyncio.wait_for(reader.read(1 << 16), remaining)
        except (TimeoutError, ConnectionError, OSError):
            return
        if not chunk:
            return


class PushServer:
    """The TCP front end: frames lines, validates them and runs episodes on an executor.

    Each connection reads lines as they come and keeps up to
    :data:`MAX_EPISODES_IN_FLIGHT_PER_CONNECTION` episodes in evaluation at once (a batch counts
    as its episodes), writing each reply when it is ready; several connections share the
    executor.
    """

    def __init__(self, variant_key: str, substeps: int = 1, workers: int = 1) -> None:
        if workers < 1:
            raise ValueError(f"workers must be at least 1, got {workers}")
        self.variant = VARIANTS[variant_key]
        self.workers = workers
        self.description = self.variant.describe()
        if substeps != 1:
            # A different time step is a different function: do not let it pass as the default.
            self.description["name"] = f"{self.variant.name}-sub{substeps}"
        #: Writers of the open connections, so shutdown can drop them.
        self._open_writers: set[asyncio.StreamWriter] = set()
        self.executor: concurrent.futures.Executor
        if workers == 1:
            self.executor = concurrent.futures.ThreadPoolExecutor(
                max_workers=1, initializer=_init_simulator, initargs=(variant_key, substeps)
            )
        else:
            # spawn, not fork: forking a process that runs an event loop and threads is unsafe.
            self.executor = concurrent.futures.ProcessPoolExecutor(
                max_workers=workers,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_init_worker_process,
                initargs=(variant_key, substeps),
            )

    def warm_up(self) -> None:
        """Start every worker and run one episode on each, blocking until they are ready."""
        # A quarter of the way up each range: the centre would put the hand on the object.
        probe = tuple(
            low + 0.25 * (high - low)
            for low, high in zip(self.variant.lower, self.variant.upper, strict=True)
        )
        futures = [self.executor.submit(_evaluate, probe, (0.0, 0.0)) for _ in range(self.workers)]
        for future in futures:
            ok, outcome = future.result()
            if not ok:
                raise RuntimeError(f"the warm-up episode failed: {outcome}")

    async def _reply_to(self, parsed: Parsed) -> dict[str, Any]:
        """The reply object for one parsed request."""
        if isinstance(parsed, ErrorReply):
            return parsed.to_json()
        if isinstance(parsed, DescribeRequest):
            reply = dict(self.description)
            if parsed.has_id:
                reply["id"] = parsed.request_id
            return reply
        loop = asyncio.get_running_loop()
        try:
            ok, outcome = await loop.run_in_executor(
                self.executor, _evaluate, parsed.x, parsed.velocity_noise
            )
        except concurrent.futures.BrokenExecutor:
            return {"id": parsed.request_id, "error": "evaluator process died"}
        except Exception as error:  # noqa: BLE001 - a reply is owed even on a bug
            reason = f"evaluation failed: {type(error).__name__}: {error}"
            return {"id": parsed.request_id, "error": reason}
        if ok:
            return {"id": parsed.request_id, "value": outcome}
        return {"id": parsed.request_id, "error": outcome}

    async def _answer_line(self, parsed: Parsed | list[Parsed]) -> bytes:
        """The reply line for one parsed request line (a batch is answered as one array)."""
        if isinstance(parsed, list):
            replies = await asyncio.gather(*(self._reply_to(item) for item in parsed))
            return encode_reply(list(replies))
        return encode_reply(await self._reply_to(parsed))

    async def handle_connection(
        self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter
    ) -> None:
        """Serve one client until it closes, or until it sends an over-long line."""
        self._open_writers.add(writer)
        write_lock = asyncio.Lock()
        in_flight = asyncio.Semaphore(MAX_EPISODES_IN_FLIGHT_PER_CONNECTION)
        tasks: set[asyncio.Task[None]] = set()

        async def admit(line: bytes) -> tuple[Parsed | list[Parsed], int]:
            """Parse a line and wait until its episodes fit the connection's allowance."""
            parsed = parse_line(line, self.variant)
            weight = line_weight(parsed)
            for _ in range(weight):
                await in_flight.acquire()
            return parsed, weight

        async def send(data: bytes) -> None:
            async with write_lock:
                writer.write(data)
                await writer.drain()

        async def answer(parsed: Parsed | list[Parsed], weight: int) -> None:
            try:
                await send(await self._answer_line(parsed))
            except (ConnectionError, OSError):
                pass  # the client left; its other replies fail the same way
            finally:
                for _ in range(weight):
                    in_flight.release()

        try:
            while True:
                try:
                    line = await reader.readuntil(b"\n")
                except asyncio.IncompleteReadError as eof:
                    line = eof.partial  # a last line without its newline still counts
                    if line.strip():
                        await answer(*await admit(line))
                    break
                except asyncio.LimitOverrunError:
                    # The rest of the line is unread, so no later byte can be framed: say
                    # why, after the replies already owed, and close.
                    await asyncio.gather(*tasks)
                    await send(
                        encode_reply(
                            ErrorReply(None, f"line longer than {MAX_LINE_BYTES} bytes").to_json()
                        )
                    )
                    await _linger(reader, writer)
                    break
                if not line.strip():
                    continue  # blank lines are keep-alives, not requests
                task = asyncio.create_task(answer(*await admit(line)))
                tasks.add(task)
                task.add_done_callback(tasks.discard)
            await asyncio.gather(*tasks)
        except (ConnectionError, OSError):
            pass
        finally:
            self._open_writers.discard(writer)
            for task in tasks:
                task.cancel()
            writer.close()
            try:
                await writer.wait_closed()
            except (ConnectionError, OSError):
                pass

    def abort_connections(self) -> None:
        """Drop every open connection at once (shutdown: pending replies are lost)."""
        for writer in list(self._open_writers):
            writer.transport.abort()

    def close(self) -> None:
        """Stop the executor's threads or processes."""
        self.executor.shutdown(wait=True, cancel_futures=True)


async def serve(
    server: PushServer,
    host: str,
    port: int,
    on_listening: Callable[[str, int], None],
    stop: asyncio.Event,
) -> None:
    """Listen on host:port (0 = any free port) until `stop` is set.

    `on_listening` receives the bound address before the first connection is accepted, so a
    caller that starts this as a subprocess can read the port from it.
    """
    listener = await asyncio.start_server(
        server.handle_connection, host, port, limit=MAX_LINE_BYTES + 1
    )
    bound_host, bound_port = listener.sockets[0].getsockname()[:2]
    on_listening(bound_host, bound_port)
    try:
        await stop.wait()
    finally:
        # Stop accepting, then drop open connections: since Python 3.12, wait_closed()
        # waits for every connection, and an idle client would otherwise hold the exit.
        listener.close()
        server.abort_connections()
        await listener.wait_closed()


def _print_listening(host: str, port: int) -> None:
    """The first stdout line, which tests and workers parse to find the port."""
    print(f"listening on {host}:{port}", flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point: parse flags, serve until SIGINT / SIGTERM."""
    parser = argparse.ArgumentParser(
        description="Serve the MuJoCo robot-pushing benchmark over newline-delimited JSON/TCP."
    )
    parser.add_argument("--variant", choices=sorted(VARIANTS), default="push3")
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=0, help="0 picks a free port")
    parser.add_argument(
        "--substeps",
        type=int,
        default=1,
        help="MuJoCo steps per 0.01 s control period (1: fastest; 5: closer to Box2D)",
    )
    parser.add_argument(
        "--workers", type=int, default=1, help="evaluation processes (1: one thread)"
    )
    args = parser.parse_args(argv)
    if args.substeps < 1 or args.workers < 1:
        parser.error("--substeps and --workers must be at least 1")

    server = PushServer(args.variant, args.substeps, args.workers)
    # Compile the model and run one episode before announcing the port, so a broken
    # installation fails at start rather than on the first request.
    server.warm_up()

    async def run() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for signal_number in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(signal_number, stop.set)
        await serve(server, args.host, args.port, _print_listening, stop)

    try:
        asyncio.run(run())
    except OSError as error:
        print(f"pusher: cannot listen on {args.host}:{args.port}: {error}", file=sys.stderr)
        return 2
    finally:
        server.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
