"""The on-robot runner: positions in, velocity commands out, with numpy and onnxruntime only.

Nothing here imports torch or mujoco (a test imports this module with both
blocked), so it runs on a robot's companion computer or inside a ROS 2 node
with `pip install numpy onnxruntime`. The observation math is the package's
own (`fcca_mj.task.observe`, `fcca_mj.task.formation`, both numpy-only), so the network
sees exactly what it saw in training.

Per decision (10 Hz):

1. motion capture gives every robot's and obstacle's planar position (world frame, m);
2. velocities are differenced from consecutive positions (`VelocityEstimator`,
   with the real time stamp if given, optionally smoothed);
3. `build_inputs` turns positions, velocities and goals into the actor's inputs
   (`agent`, `obstacles`, `obstacle_mask`), normalized as in training;
4. the ONNX actor (`fcca-mj export`) returns actions in [-1, 1]^2 per robot;
   `clean_commands` caps them as `FCCATask.clean_actions` does and scales them
   to a world-frame velocity in m/s;
5. `body_twist` turns that into the (vx, vy, wz) body twist a Mecanum base
   takes (e.g. a `geometry_msgs/Twist` on `cmd_vel`), with the same yaw hold
   the simulator uses (`fcca_mj.sim.kinematics`, numpy-only like the rest).
   The 240 Hz wheel-speed PD loop stays on the motor controller.

See docs/deployment.md for the wiring into a ROS 2 node.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Sequence

import numpy as np

from fcca_mj.sim.kinematics import body_twist
from fcca_mj.task import formation as fm
from fcca_mj.task.observe import (ACTOR_INPUTS, K_OBSTACLES, NEAR_SCALE, OBSTACLE_FEATURES, POS_SCALE,
                                  agent_feature_size, local_view, policy_inputs, surface_gaps)

ACTOR_SCHEMA = "fcca-mj/actor/v1"
METADATA_KEY = "fcca_mj"  # ONNX metadata_props key holding the ObsParams JSON
INPUT_NAMES = ACTOR_INPUTS
OUTPUT_NAME = "action"


@dataclass
class ObsParams:
    """Everything the observation math needs besides the measurements; stored in the ONNX file."""

    n_robots: int = 3
    max_speed: float = 1.25  # [m/s] the scenario's speed cap: velocity normalization and action scale
    robot_radius: float = 0.3  # [m] scenario footprint (surface gaps are judged on it)
    obstacle_radius: float = 0.3  # [m]
    dt: float = 0.1  # [s] decision period
    desired_offsets: list = field(default_factory=list)  # (N, 2) goal-triangle vertices, for L_hat_des
    k_obstacles: int = K_OBSTACLES
    pos_scale: float = POS_SCALE
    near_scale: float = NEAR_SCALE
    scenario: str = "complex"

    def __post_init__(self):
        if (self.k_obstacles, self.pos_scale, self.near_scale) != (K_OBSTACLES, POS_SCALE, NEAR_SCALE):
            raise ValueError(f"this fcca_mj observes K={K_OBSTACLES} obstacles with scales {POS_SCALE}/{NEAR_SCALE} m; "
                             f"the actor was exported with K={self.k_obstacles}, scales {self.pos_scale}/{self.near_scale}")
        offsets = np.asarray(self.desired_offsets, dtype=float)
        if offsets.shape != (self.n_robots, 2):
            raise ValueError(f"desired_offsets must be ({self.n_robots}, 2), got {offsets.shape}")
        self._desired_lap = fm.desired_laplacian(offsets)

    @property
    def desired_laplacian(self) -> np.ndarray:
        return self._desired_lap

    @classmethod
    def from_scenario(cls, cfg) -> "ObsParams":
        """From a `ScenarioConfig` (duck-typed: this module does not import the scenario code)."""
        return cls(n_robots=cfg.n_robots, max_speed=cfg.max_speed, robot_radius=cfg.robot_radius,
                   obstacle_radius=cfg.obstacle_radius, dt=cfg.dt,
                   desired_offsets=np.asarray(cfg.desired_offsets(), dtype=float).tolist(), scenario=cfg.name)

    def to_json(self) -> str:
        d = {k: v for k, v in asdict(self).items()}
        return json.dumps({"schema": ACTOR_SCHEMA, **d})

    @classmethod
    def from_json(cls, text: str) -> "ObsParams":
        d = json.loads(text)
        schema = d.pop("schema", None)
        if schema != ACTOR_SCHEMA:
            raise ValueError(f"actor metadata schema {schema!r} is not {ACTOR_SCHEMA!r}")
        return cls(**{k: v for k, v in d.items() if k in cls.__dataclass_fields__})


# --------------------------------------------------------------------------------- observation math


def build_inputs(robot_pos: np.ndarray, robot_vel: np.ndarray, goals: np.ndarray, obstacle_pos: np.ndarray,
                 obstacle_vel: np.ndarray, params: ObsParams) -> dict[str, np.ndarray]:
    """The actor's inputs from world-frame measurements, batched over envs.

    robot_pos, robot_vel, goals: (E, N, 2); obstacle_pos, obstacle_vel: (E, M, 2), M may be 0.
    Returns `agent` (E, N, A), `obstacles` (E, N, K, 5), `obstacle_mask` (E, N, K), float32: the same
    arrays `FCCATask.policy_obs()` gives for the same state (tests/test_export.py checks it).
    """
    pos = np.asarray(robot_pos, dtype=float)
    e = pos.shape[0]
    opos = np.asarray(obstacle_pos, dtype=float).reshape(e, -1, 2)
    gap = surface_gaps(pos, opos, params.robot_radius, params.obstacle_radius)
    view = local_view(pos, np.asarray(robot_vel, dtype=float), np.asarray(goals, dtype=float), opos,
                      np.asarray(obstacle_vel, dtype=float).reshape(e, -1, 2), gap)
    return policy_inputs(view, params.max_speed)


def clean_commands(actions: np.ndarray, max_speed: float, speed_limit: float | None = None) -> np.ndarray:
    """Actions (..., 2) in units of max_speed -> world velocity [m/s], as `FCCATask.clean_actions`.

    Non-finite components become 0 (stop), components are clipped to [-1, 1] and the norm capped at 1.
    speed_limit: an extra hardware cap [m/s] on the command's norm (e.g. 0.5 on the real robots).
    """
    a = np.asarray(actions, dtype=float)
    a = np.clip(np.where(np.isfinite(a), a, 0.0), -1.0, 1.0)
    a = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1.0)
    v = a * max_speed
    if speed_limit is not None:
        norm = np.linalg.norm(v, axis=-1, keepdims=True)
        v = v * np.minimum(1.0, speed_limit / np.maximum(norm, 1e-12))
    return v


class VelocityEstimator:
    """Velocities from differenced positions, batched (E, X, 2), with an optional exponential filter.

    v_t = alpha * (p_t - p_{t-1}) / dt + (1 - alpha) * v_{t-1}; alpha = 1 is the raw difference.
    The first sample after a reset gives 0 (the robots start at rest).
    """

    def __init__(self, dt: float, alpha: float = 1.0):
        if not 0.0 < alpha <= 1.0:
            raise ValueError(f"velocity filter alpha must be in (0, 1], got {alpha}")
        self.dt, self.alpha = dt, alpha
        self.prev: np.ndarray | None = None
        self.vel: np.ndarray | None = None
        self.stamp: np.ndarray | None = None

    def reset(self, env_ids: Sequence[int] | None = None) -> None:
        if self.prev is None or env_ids is None:
            self.prev = self.vel = self.stamp = None
            return
        ids = np.asarray(env_ids, dtype=int)
        self.prev[ids] = np.nan  # marks "no previous sample"

    def update(self, pos: np.ndarray, stamp: float | np.ndarray | None = None) -> np.ndarray:
        pos = np.asarray(pos, dtype=float)
        if self.prev is None:
            self.prev = np.full_like(pos, np.nan)
            self.vel = np.zeros_like(pos)
            self.stamp = np.full(pos.shape[0], np.nan)
        fresh = ~np.isfinite(self.prev).all(axis=(1, 2))
        if stamp is None:
            dt = np.full(pos.shape[0], self.dt)
        else:
            now = np.broadcast_to(np.asarray(stamp, dtype=float), (pos.shape[0],))
            dt = np.where(np.isfinite(self.stamp), now - self.stamp, self.dt)
            self.stamp = now.copy()
        dt = np.where(dt > 1e-6, dt, self.dt)  # repeated or out-of-order stamps: fall back to the nominal period
        raw = (pos - np.where(fresh[:, None, None], pos, self.prev)) / dt[:, None, None]
        vel = np.where(fresh[:, None, None], 0.0, self.alpha * raw + (1 - self.alpha) * self.vel)
        self.prev, self.vel = pos.copy(), vel
        return vel.copy()


# --------------------------------------------------------------------------------- the ONNX actor


class OnnxActor:
    """An exported actor: inputs dict (B, ...) -> actions (B, 2) in [-1, 1], plus its ObsParams."""

    def __init__(self, path: str | Path, threads: int = 1, providers: Sequence[str] = ("CPUExecutionProvider",)):
        import onnxruntime as ort

        self.path = Path(path)
        if not self.path.exists():
            raise FileNotFoundError(f"ONNX actor not found: {self.path} (make one with `fcca-mj export`)")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        self.session = ort.InferenceSession(str(self.path), sess_options=opts, providers=list(providers))
        meta = self.session.get_modelmeta().custom_metadata_map
        if METADATA_KEY not in meta:
            raise ValueError(f"{self.path}: no {METADATA_KEY!r} metadata; export it with `fcca-mj export`")
        self.params = ObsParams.from_json(meta[METADATA_KEY])
        names = [i.name for i in self.session.get_inputs()]
        if sorted(names) != sorted(INPUT_NAMES):
            raise ValueError(f"{self.path}: inputs {names}, expected {list(INPUT_NAMES)}")

    def __call__(self, inputs: dict[str, np.ndarray]) -> np.ndarray:
        feed = {k: np.ascontiguousarray(inputs[k], dtype=np.float32) for k in INPUT_NAMES}
        return self.session.run([OUTPUT_NAME], feed)[0]


def flat_act(act: Callable[[dict], np.ndarray], inputs: dict[str, np.ndarray]) -> np.ndarray:
    """Run a (B, ...) actor on (E, N, ...) inputs -> (E, N, 2)."""
    e, n = inputs["obstacle_mask"].shape[:2]
    flat = {k: inputs[k].reshape(e * n, *inputs[k].shape[2:]) for k in INPUT_NAMES}
    return np.asarray(act(flat)).reshape(e, n, 2)


ASSIGNMENTS = ("non_crossing", "index")


class FormationRunner:
    """The team controller at 10 Hz: mocap positions -> world velocity commands [m/s] per robot.

    runner = FormationRunner("actor.onnx", goals)          # goals (N, 2), world frame [m], any order
    cmd = runner.step(robot_xy, obstacle_xy, stamp=t)      # (N, 2) [m/s]; call once per decision
    twist = body_twist(cmd, robot_yaw)                     # (N, 3) for each robot's cmd_vel

    assign: "non_crossing" (default) gives the goals to the robots at the first decision after a
    reset the way training episodes do (`formation.assign_goals`: straight paths that do not
    cross); `runner.goals` is then the assigned order. "index": robot i drives to goals[i].
    speed_limit: hardware cap on each command's norm [m/s] (does not change the normalization
    the policy was trained with, `params.max_speed`). velocity_filter: alpha of `VelocityEstimator`.
    A non-finite robot position (lost marker) makes every command 0 for that decision and sets
    `last_status` to "lost".
    """

    def __init__(self, model: str | Path | OnnxActor, goals: np.ndarray, *, assign: str = "non_crossing",
                 speed_limit: float | None = None, velocity_filter: float = 1.0, threads: int = 1):
        if assign not in ASSIGNMENTS:
            raise ValueError(f"assign={assign!r}: use one of {', '.join(ASSIGNMENTS)}")
        self.actor = model if isinstance(model, OnnxActor) else OnnxActor(model, threads=threads)
        self.params = self.actor.params
        self.assign = assign
        self.speed_limit = speed_limit
        self._robots = VelocityEstimator(self.params.dt, velocity_filter)
        self._obstacles = VelocityEstimator(self.params.dt, velocity_filter)
        self.reset(goals)

    def reset(self, goals: np.ndarray | None = None) -> None:
        """Start a new run (velocity history cleared; goals reassigned at the next decision)."""
        if goals is not None:
            g = np.asarray(goals, dtype=float)
            if g.shape != (self.params.n_robots, 2) or not np.isfinite(g).all():
                raise ValueError(f"goals must be ({self.params.n_robots}, 2) finite positions, got shape {g.shape}")
            self.goals = g
        self.assigned = self.assign == "index"
        self._robots.reset()
        self._obstacles.reset()
        self.last_inputs: dict[str, np.ndarray] | None = None
        self.last_actions: np.ndarray | None = None
        self.last_status = "ok"

    def act(self, robot_pos: np.ndarray, robot_vel: np.ndarray, obstacle_pos: np.ndarray | None = None,
            obstacle_vel: np.ndarray | None = None) -> np.ndarray:
        """Commands from positions AND velocities (no differencing): (N, 2) [m/s]."""
        n = self.params.n_robots
        pos = np.asarray(robot_pos, dtype=float).reshape(1, n, 2)
        vel = np.asarray(robot_vel, dtype=float).reshape(1, n, 2)
        opos = np.zeros((1, 0, 2)) if obstacle_pos is None else np.asarray(obstacle_pos, dtype=float).reshape(1, -1, 2)
        ovel = (np.zeros_like(opos) if obstacle_vel is None
                else np.asarray(obstacle_vel, dtype=float).reshape(opos.shape))
        if not (np.isfinite(pos).all() and np.isfinite(vel).all()):
            self.last_status = "lost"
            return np.zeros((n, 2))
        if not self.assigned:
            self.goals = fm.assign_goals(pos[0], self.goals)
            self.assigned = True
        # an obstacle whose marker is lost is left out of this decision
        ok = np.isfinite(opos).all(axis=-1)[0] & np.isfinite(ovel).all(axis=-1)[0]
        inputs = build_inputs(pos, vel, self.goals[None], opos[:, ok], ovel[:, ok], self.params)
        actions = flat_act(self.actor, inputs)[0]
        self.last_inputs, self.last_actions, self.last_status = inputs, actions, "ok"
        return clean_commands(actions, self.params.max_speed, self.speed_limit)

    def step(self, robot_pos: np.ndarray, obstacle_pos: np.ndarray | None = None, stamp: float | None = None,
             obstacle_vel: np.ndarray | None = None) -> np.ndarray:
        """One decision from positions (velocities differenced): (N, 2) world velocity [m/s].

        obstacle_vel: the obstacles' measured velocities (M, 2), if the tracker gives them;
        else they are differenced like the robots'.
        """
        n = self.params.n_robots
        pos = np.asarray(robot_pos, dtype=float).reshape(1, n, 2)
        opos = np.zeros((1, 0, 2)) if obstacle_pos is None else np.asarray(obstacle_pos, dtype=float).reshape(1, -1, 2)
        if not np.isfinite(pos).all():
            self.last_status = "lost"
            self._robots.reset()  # do not difference across the gap
            return np.zeros((n, 2))
        vel = self._robots.update(pos, stamp)
        if self._obstacles.prev is not None and self._obstacles.prev.shape != opos.shape:
            self._obstacles.reset()  # the set of tracked obstacles changed
        if obstacle_vel is not None:
            ovel = np.asarray(obstacle_vel, dtype=float).reshape(opos.shape)
        else:
            ovel = self._obstacles.update(opos, stamp) if opos.shape[1] else np.zeros_like(opos)
        return self.act(pos[0], vel[0], opos[0], ovel[0])


def feature_sizes(n_robots: int) -> dict[str, tuple[int, ...]]:
    """Per-row shapes of the actor's inputs."""
    return {"agent": (agent_feature_size(n_robots),), "obstacles": (K_OBSTACLES, OBSTACLE_FEATURES),
            "obstacle_mask": (K_OBSTACLES,)}


# --------------------------------------------------------------------------------- JSON lines (fcca-mj deploy)


class DeployInputError(ValueError):
    """A measurement line that cannot be used; the message names the field."""


def _points(d: dict, key: str, rows: int | None, required: bool) -> np.ndarray | None:
    """d[key] as an (rows, 2) array; a null entry is a lost marker (NaN)."""
    value = d.get(key)
    if value is None:
        if required:
            raise DeployInputError(f"field {key!r} is missing: give [[x, y], ...] in metres")
        return None
    want = f"{rows} [x, y] pairs" if rows is not None else "a list of [x, y] pairs"
    problem = DeployInputError(f"field {key!r} must hold {want} of numbers (null for a lost marker), "
                               f"got {json.dumps(value)[:80]}")
    if not isinstance(value, list) or (rows is not None and len(value) != rows):
        raise problem
    try:
        a = np.array([[np.nan, np.nan] if p is None else p for p in value], dtype=float)
    except (TypeError, ValueError):
        raise problem from None
    if a.size == 0:
        return a.reshape(0, 2)
    if a.shape != (len(value), 2):
        raise problem
    return a


def parse_measurement(line: str, n_robots: int) -> dict:
    """One JSON line of measurements -> arrays (docs/deployment.md, "fcca-mj deploy", has the format).

    {"t": 0.1, "robots": [[x, y], ...], "yaw": [...], "obstacles": [[x, y], ...],
     "obstacle_velocities": [[vx, vy], ...]}; only "robots" is required. null entries are lost markers.
    """
    try:
        d = json.loads(line)
    except ValueError as err:
        raise DeployInputError(f"not a JSON object ({err.msg})") from None
    if not isinstance(d, dict):
        raise DeployInputError('a line must be a JSON object like {"robots": [[x, y], ...]}')
    unknown = sorted(set(d) - {"t", "robots", "yaw", "obstacles", "obstacle_velocities"})
    if unknown:
        raise DeployInputError(f"unknown field {unknown[0]!r}: use t, robots, yaw, obstacles, obstacle_velocities")
    t = d.get("t")
    if t is not None and not isinstance(t, (int, float)):
        raise DeployInputError(f"field 't' must be a time stamp in seconds, got {t!r}")
    robots = _points(d, "robots", n_robots, True)
    obstacles = _points(d, "obstacles", None, False)
    ovel = _points(d, "obstacle_velocities", None if obstacles is None else len(obstacles), False)
    if ovel is not None and obstacles is None:
        raise DeployInputError("field 'obstacle_velocities' needs 'obstacles' (their positions) in the same line")
    yaw = d.get("yaw")
    if yaw is not None:
        try:
            yaw = np.asarray(yaw, dtype=float).reshape(n_robots)
        except (TypeError, ValueError):
            raise DeployInputError(f"field 'yaw' must hold {n_robots} headings in radians") from None
    return {"t": None if t is None else float(t), "robots": robots, "yaw": yaw, "obstacles": obstacles,
            "obstacle_velocities": ovel}


def serve(runner: FormationRunner, lines: Iterable[str], write: Callable[[str], None],
          warn: Callable[[str], None] = lambda msg: None) -> int:
    """Measurements in (JSON lines), commands out (JSON lines), one per non-empty input line.

    Each output line is {"t", "cmd": [[vx, vy], ...] (world frame, m/s), "status": "ok" | "lost" |
    "bad_input", "goal_distance": [...] (m)} plus "twist": [[vx, vy, wz], ...] (body frame) when
    the input gave "yaw". A bad line is answered with a stop command and reported through `warn`;
    returns the number of bad lines.
    """
    n = runner.params.n_robots
    bad = 0
    for k, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            m = parse_measurement(line, n)
        except DeployInputError as err:
            bad += 1
            warn(f"line {k}: {err}")
            write(json.dumps({"t": None, "cmd": [[0.0, 0.0]] * n, "status": "bad_input"}))
            continue
        was_assigned = runner.assigned
        cmd = runner.step(m["robots"], m["obstacles"], stamp=m["t"], obstacle_vel=m["obstacle_velocities"])
        if runner.assigned and not was_assigned:
            warn(f"goals assigned (robot i -> [x, y]): {np.round(runner.goals, 4).tolist()}")
        dist = np.linalg.norm(runner.goals - m["robots"], axis=-1)
        out = {"t": m["t"], "cmd": np.round(cmd, 6).tolist(), "status": runner.last_status,
               "goal_distance": [None if not np.isfinite(x) else round(float(x), 4) for x in dist]}
        if m["yaw"] is not None:
            out["twist"] = np.round(body_twist(cmd, m["yaw"]), 6).tolist()
        write(json.dumps(out))
    return bad


# --------------------------------------------------------------------------------- command line


def add_arguments(p) -> None:
    """The options of `fcca-mj deploy` (also `python -m fcca_mj.deploy.runner`, which needs no torch)."""
    p.add_argument("--actor", required=True, help="the exported actor (.onnx, from `fcca-mj export`)")
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--goals", nargs="+", type=float, metavar="X Y",
                       help="the formation's vertices [m], x y per robot, in any order (see --assign)")
    where.add_argument("--anchor", nargs=2, type=float, metavar=("X", "Y"),
                       help="where the first vertex goes [m]; the others follow the actor's formation offsets")
    p.add_argument("--assign", choices=ASSIGNMENTS, default="non_crossing",
                   help="non_crossing: goals given to the robots as training did (paths do not cross); "
                        "index: robot i -> goal i")
    p.add_argument("--input", default="-", help="JSON lines of measurements: a file, or - for stdin (default)")
    p.add_argument("--speed-limit", type=float, default=None, help="hardware cap on each command [m/s]")
    p.add_argument("--velocity-filter", type=float, default=1.0, help="weight of the newest differenced velocity")


def run_cli(args) -> int:
    """Read measurements, write commands (stdout, flushed per line), report on stderr. Exit 0, or 2 on bad input."""
    import sys

    def warn(msg: str) -> None:
        print(f"fcca-mj deploy: {msg}", file=sys.stderr, flush=True)

    try:
        actor = OnnxActor(args.actor)
        n = actor.params.n_robots
        if args.anchor is not None:
            goals = np.asarray(args.anchor) + np.asarray(actor.params.desired_offsets)
        elif len(args.goals) != 2 * n:
            raise ValueError(f"--goals needs {2 * n} numbers (x y for each of {n} robots), got {len(args.goals)}")
        else:
            goals = np.asarray(args.goals).reshape(n, 2)
        if args.speed_limit is not None and not args.speed_limit > 0:
            raise ValueError(f"--speed-limit must be > 0 m/s, got {args.speed_limit}")
        runner = FormationRunner(actor, goals, assign=args.assign, speed_limit=args.speed_limit,
                                 velocity_filter=args.velocity_filter)
        source = sys.stdin if args.input == "-" else open(args.input, encoding="utf-8")
    except (OSError, ValueError) as err:
        warn(f"error: {err}")
        return 2
    with source:
        bad = serve(runner, source, lambda line: print(line, flush=True), warn)
    if bad:
        warn(f"{bad} line(s) could not be used and were answered with a stop")
    return 2 if bad else 0


if __name__ == "__main__":
    import argparse
    import sys

    parser = argparse.ArgumentParser(prog="python -m fcca_mj.deploy.runner", description="the robot runner: "
                                     "measurements (JSON lines) in, velocity commands (JSON lines) out")
    add_arguments(parser)
    sys.exit(run_cli(parser.parse_args()))
