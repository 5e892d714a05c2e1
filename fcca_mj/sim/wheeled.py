"""The `wheeled` tier: Mecanum robots and TurtleBot obstacles on wheels, 240 Hz physics.

One MuJoCo model per scenario, composed with `mujoco.MjSpec`: the arena
(`models/arena/scene.xml`) plus `cfg.n_robots` copies of `models/mecanum/robot.xml`
(prefixes `robot0/`, `robot1/`, ...) and `cfg.n_obstacles` copies of
`models/turtlebot/robot.xml` (`obstacle0/`, ...). Gravity, friction and contacts
are on; the geometry has its physical sizes (scoring is done elsewhere from
positions on the scenario radii).

Per decision (`cfg.dt`, 24 physics steps at 240 Hz), in numpy, once:

1. the robots' world-velocity command is rotated into each chassis frame by the
   chassis yaw, a yaw-hold term (`kinematics.body_twist`, as on the robots) is added, and
   Mecanum inverse kinematics turns (vx, vy, wz) into four wheel-speed targets;
2. obstacles get (v, omega) from `PatrolDriver` and differential-drive inverse
   kinematics turns it into two wheel-speed targets;
3. the targets are written to `ctrl` and held for the whole decision (zero-order
   hold); every env is advanced by one `mujoco.batch.Batch` call.

The wheel-speed servos (MuJoCo `velocity` actuators with a torque limit, see
`docs/tiers.md`) run inside `mj_step` at every physics step: there is no Python
in the 240 Hz loop.

Diagnostics (`extra_metrics`) are exact per physics step: the batch records each
substep's actuator velocity and force (`Batch.rollout` with reusable buffers,
measured as fast as `Batch.step` here).
"""

from __future__ import annotations

from typing import Sequence

import mujoco
import numpy as np
from mujoco import batch as mjbatch

from fcca_mj import MODELS
from fcca_mj.sim.base import Sim
from fcca_mj.sim.kinematics import (
    DIFF_DRIVE_WHEELS,
    MECANUM_WHEELS,
    DiffDriveGeometry,
    MecanumGeometry,
    body_twist,
    diff_drive_ik,
    mecanum_ik,
)
from fcca_mj.sim.obstacles import PatrolDriver
from fcca_mj.task.scenario import Episode, ScenarioConfig

SCENE_XML = MODELS / "arena" / "scene.xml"
MECANUM_XML = MODELS / "mecanum" / "robot.xml"
TURTLEBOT_XML = MODELS / "turtlebot" / "robot.xml"

PHYSICS_HZ = 240
SETTLE_TIME = 1.0  # [s] of physics at build time to find the resting height of each body
# blow-up detection: anything beyond these is not physical for these robots
MAX_QVEL = 500.0  # [m/s or rad/s]; wheels run at most 60 rad/s
MAX_COORD = 100.0  # [m] free-joint position; the arena is 20 m x 20 m
SAT_TOL = 1e-6  # a motor is saturated when |force| >= forcerange * (1 - SAT_TOL)


def robot_prefix(i: int) -> str:
    return f"robot{i}/"


def obstacle_prefix(j: int) -> str:
    return f"obstacle{j}/"


def _parking(k: int, row: float, height: float) -> list[float]:
    """Where body k of a row sits in the compiled model (qpos0, at rest on the floor); reset moves it."""
    return [-9.0 + 0.8 * k, row, height]


def build_wheeled_spec(cfg: ScenarioConfig) -> mujoco.MjSpec:
    """The composed MjSpec of one scenario (arena + robots + obstacles), not compiled."""
    scene = mujoco.MjSpec.from_file(str(SCENE_XML))
    scene.modelname = f"fcca_wheeled_{cfg.name}"
    scene.option.timestep = 1.0 / PHYSICS_HZ
    scene.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    for kind, xml, count, prefix, row in (("robot", MECANUM_XML, cfg.n_robots, robot_prefix, -9.0),
                                          ("obstacle", TURTLEBOT_XML, cfg.n_obstacles, obstacle_prefix, 9.0)):
        for k in range(count):
            child = mujoco.MjSpec.from_file(str(xml))
            height = float(child.key("home").qpos[2])  # resting height of the root frame
            for key in list(child.keys):  # per-robot keyframes do not fit the composed qpos
                child.delete(key)
            frame = scene.worldbody.add_frame(pos=_parking(k, row, height))
            scene.attach(child, frame=frame, prefix=prefix(k))
    return scene


def build_wheeled_model(cfg: ScenarioConfig) -> mujoco.MjModel:
    """The composed MjModel of one scenario in the wheeled tier."""
    return build_wheeled_spec(cfg).compile()


def _yaw_of(quat: np.ndarray) -> np.ndarray:
    w, x, y, z = quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3]
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], axis=-1)


class WheeledSim(Sim):
    """n_envs copies of one scenario on wheels, stepped by one `mujoco.batch.Batch`."""

    tier = "wheeled"

    def __init__(self, cfg: ScenarioConfig, n_envs: int, *, nthread: int = 1, record_metrics: bool = True):
        super().__init__(cfg, n_envs)
        if cfg.instant_velocity:
            raise ValueError("instant_velocity is a planar-tier option: the wheeled tier's velocity comes from "
                             "its wheels; use tier planar or set instant_velocity = false")
        self.model = build_wheeled_model(cfg)
        m = self.model
        self.substeps = int(round(cfg.dt * PHYSICS_HZ))
        self.record_metrics = record_metrics
        n, k = cfg.n_robots, cfg.n_obstacles

        def jnt(name: str) -> int:
            return m.joint(name).id

        root_r = np.array([jnt(robot_prefix(i) + "root") for i in range(n)], dtype=int)
        root_o = np.array([jnt(obstacle_prefix(j) + "root") for j in range(k)], dtype=int)
        qr, qo = m.jnt_qposadr[root_r], m.jnt_qposadr[root_o]
        vr, vo = m.jnt_dofadr[root_r], m.jnt_dofadr[root_o]
        self._r_xy, self._r_quat = qr[:, None] + [0, 1], qr[:, None] + [3, 4, 5, 6]
        self._o_xy, self._o_quat = qo[:, None] + [0, 1], qo[:, None] + [3, 4, 5, 6]
        self._r_vxy, self._o_vxy = vr[:, None] + [0, 1], vo[:, None] + [0, 1]
        self._free_pos = np.concatenate([qr[:, None] + [0, 1, 2], qo[:, None] + [0, 1, 2]]).ravel()
        self._r_act = np.array([[m.actuator(robot_prefix(i) + w).id for w in MECANUM_WHEELS] for i in range(n)],
                               dtype=int).reshape(n, 4)
        self._o_act = np.array([[m.actuator(obstacle_prefix(j) + w).id for w in DIFF_DRIVE_WHEELS]
                                for j in range(k)], dtype=int).reshape(k, 2)
        # geometry from the model: one source of truth (the MJCF)
        self.mecanum = MecanumGeometry.from_model(m, robot_prefix(0))
        self.diff_drive = DiffDriveGeometry.from_model(m, obstacle_prefix(0)) if k else None
        self.robot_wheel_max = float(m.actuator_ctrlrange[self._r_act[0, 0], 1])
        self.obstacle_wheel_max = float(m.actuator_ctrlrange[self._o_act[0, 0], 1]) if k else 0.0
        self._r_force_max = m.actuator_forcerange[self._r_act.ravel(), 1] * (1 - SAT_TOL)

        self._qpos_home = self._settled_qpos()

        self.batch = mjbatch.Batch(m, n_envs, nthread=nthread)
        self.qpos = self.batch.bind("qpos")  # live (n_envs, nq) views of the state rows
        self.qvel = self.batch.bind("qvel")
        self.ctrl = self.batch.bind("ctrl")
        self._act_vel = self.batch.bind("actuator_velocity")  # bound before any call: refreshed by each
        self._warning = self.batch.warning  # (n_envs, mjNWARNING, 2), live
        self.driver = PatrolDriver(n_envs, k, orca=cfg.obstacle_orca, radius=cfg.obstacle_radius, dt=cfg.dt,
                                   stop_at_end=cfg.obstacle_motion == "stop")
        self._unstable = np.zeros(n_envs, dtype=bool)
        self._frozen = np.zeros(n_envs, dtype=bool)
        self._warn_seen = np.zeros(n_envs, dtype=np.int64)
        self._err_sum = np.zeros(n_envs)
        self._sat_steps = np.zeros(n_envs)
        self._n_steps = np.zeros(n_envs)
        self._datas: dict[int, mujoco.MjData] = {}
        self._rec_ids: tuple | None = None
        self._rec_out: dict | None = None
        self.batch.reset()
        self.qpos[:] = self._qpos_home
        self.batch.forward()
        self._warn_seen[:] = self._warning[:, :, 0].sum(axis=1)

    # ------------------------------------------------------------------ build

    def _settled_qpos(self) -> np.ndarray:
        """qpos0 after SETTLE_TIME s at rest: every body at its resting height on the floor."""
        m = self.model
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        mujoco.mj_step(m, d, nstep=int(SETTLE_TIME * PHYSICS_HZ))
        if d.warning.number.any() or not np.isfinite(d.qpos).all():
            raise RuntimeError("the wheeled model did not settle at rest (physics warning); check the MJCF")
        q = m.qpos0.copy()
        # resting height and attitude (pitch/roll from the caster load, ~1e-4 rad); x, y, yaw are set at reset
        q[self._free_pos[2::3]] = d.qpos[self._free_pos[2::3]]
        q[self._r_quat] = d.qpos[self._r_quat] / np.linalg.norm(d.qpos[self._r_quat], axis=-1, keepdims=True)
        q[self._o_quat] = d.qpos[self._o_quat] / np.linalg.norm(d.qpos[self._o_quat], axis=-1, keepdims=True)
        return q

    # ------------------------------------------------------------------ reset / step

    def reset(self, env_ids: Sequence[int], episodes: Sequence[Episode]) -> None:
        ids = np.asarray(env_ids, dtype=int).reshape(-1)
        if len(episodes) != ids.size:
            raise ValueError(f"reset: {ids.size} env ids but {len(episodes)} episodes")
        for ep in episodes:
            if ep.starts.shape != (self.n_robots, 2) or ep.obstacle_start.shape != (self.n_obstacles, 2):
                raise ValueError(f"reset: episode {ep.seed} has {len(ep.starts)} robots and {len(ep.obstacle_start)} "
                                 f"obstacles; this sim was built for {self.n_robots} and {self.n_obstacles}")
        order = np.argsort(ids, kind="stable")
        ids = ids[order]
        episodes = [episodes[o] for o in order]
        if ids.size == 0:
            return
        self.batch.reset(ids, stage=mujoco.mjtStage.mjSTAGE_NONE.value)
        self.driver.reset(ids, episodes)
        for i, ep in zip(ids, episodes):
            q = self.qpos[i]
            q[:] = self._qpos_home
            q[self._r_xy] = ep.starts  # robots: yaw 0, resting attitude from _qpos_home
            if self.n_obstacles:
                q[self._o_xy] = ep.obstacle_start
                half = 0.5 * self.driver.initial_yaw(i)
                zero = np.zeros_like(half)
                yaw_quat = np.stack([np.cos(half), zero, zero, np.sin(half)], axis=-1)
                q[self._o_quat] = _quat_mul(yaw_quat, self._qpos_home[self._o_quat])
            self.qvel[i] = 0.0
            self.ctrl[i] = 0.0
        self.batch.forward(ids)
        self._unstable[ids] = False
        self._frozen[ids] = False
        self._warn_seen[ids] = self._warning[ids, :, 0].sum(axis=1)
        self._err_sum[ids] = 0.0
        self._sat_steps[ids] = 0.0
        self._n_steps[ids] = 0.0

    def step(self, robot_cmd: np.ndarray) -> None:
        """One decision; robot_cmd is the (n_envs, N, 2) desired world velocity [m/s]."""
        cmd = np.asarray(robot_cmd, dtype=float).reshape(self.n_envs, self.n_robots, 2)
        twist = body_twist(cmd, self.robot_yaw())  # the robots' own transform and heading hold
        self._drive(twist[..., 0], twist[..., 1], twist[..., 2])

    def step_body(self, body_cmd: np.ndarray) -> None:
        """One decision with the robots' BODY-frame command (n_envs, N, 3) = (vx, vy [m/s], wz [rad/s]).

        No yaw hold: this is the path for kinematics tests and for callers that
        run their own heading control.
        """
        b = np.asarray(body_cmd, dtype=float).reshape(self.n_envs, self.n_robots, 3)
        self._drive(b[..., 0], b[..., 1], b[..., 2])

    def _drive(self, vx: np.ndarray, vy: np.ndarray, wz: np.ndarray) -> None:
        """Body-frame commands (n_envs, N) each -> wheel targets of robots and obstacles -> one decision."""
        wheels = mecanum_ik(vx, vy, wz, self.mecanum)  # (n_envs, N, 4)
        # keep the direction when a wheel would exceed the motor's speed: scale all four
        peak = np.abs(wheels).max(axis=-1, keepdims=True)
        wheels *= np.minimum(1.0, self.robot_wheel_max / np.maximum(peak, 1e-12))
        ctrl = self.ctrl
        ctrl[:, self._r_act] = wheels
        if self.n_obstacles:
            v, omega = self.driver.command(self.obstacle_pos(), self.obstacle_yaw())
            ow = diff_drive_ik(v, omega, self.diff_drive)
            peak = np.abs(ow).max(axis=-1, keepdims=True)
            ow *= np.minimum(1.0, self.obstacle_wheel_max / np.maximum(peak, 1e-12))
            ctrl[:, self._o_act] = ow
        self._advance()

    def _advance(self) -> None:
        active = ~self._frozen
        ids = None if active.all() else np.flatnonzero(active).astype(np.int32)
        if ids is not None and ids.size == 0:
            return
        last_good = self.batch.state.copy()
        failed = np.zeros(self.n_envs, dtype=bool)
        try:
            if self.record_metrics:
                self._rollout(ids)
            else:
                self.batch.step(ids, nstep=self.substeps)
        except mjbatch.SimulationError as err:  # those sims kept their previous state
            failed[err.ids] = True
        qpos, qvel = self.qpos, self.qvel
        warn = self._warning[:, :, 0].sum(axis=1)
        bad = failed | (warn > self._warn_seen)
        bad |= ~(np.abs(qvel).max(axis=1) <= MAX_QVEL)  # a NaN compares False: caught too
        bad |= ~(np.abs(qpos[:, self._free_pos]).max(axis=1) <= MAX_COORD)
        bad |= ~np.isfinite(qpos).all(axis=1)
        bad &= active
        if bad.any():
            # freeze: the accessors keep returning the last finite state, the env is no longer stepped
            self.batch.state[bad] = last_good[bad]
            self._unstable |= bad
            self._frozen |= bad
            warn = self._warning[:, :, 0].sum(axis=1)
        self._warn_seen[:] = warn

    def _rollout(self, ids) -> None:
        """Advance by substeps, recording every physics step's actuator velocity and force."""
        n = self.n_envs if ids is None else len(ids)
        key = (n, self.substeps)
        if self._rec_ids != key:
            shape = (n, self.substeps, self.model.nu)
            self._rec_out = {"actuator_velocity": np.empty(shape), "actuator_force": np.empty(shape)}
            self._rec_ids = key
        out = self.batch.rollout(self.substeps, record=("actuator_velocity", "actuator_force"), ids=ids,
                                 out=self._rec_out)
        sel = slice(None) if ids is None else ids
        ra = self._r_act.ravel()
        target = self.ctrl[sel][:, ra]  # (n, 4N), held during the decision
        vel = out["actuator_velocity"][:, :, ra]  # (n, substeps, 4N)
        force = out["actuator_force"][:, :, ra]
        with np.errstate(invalid="ignore"):  # a blown-up env (inf - inf); it is frozen right after
            err = np.abs(vel - target[:, None, :]).mean(axis=2).sum(axis=1) / self.robot_wheel_max
        sat = (np.abs(force) >= self._r_force_max).any(axis=2).sum(axis=1)
        self._err_sum[sel] += np.where(np.isfinite(err), err, 0.0)
        self._sat_steps[sel] += sat
        self._n_steps[sel] += self.substeps

    # ------------------------------------------------------------------ accessors

    def robot_pos(self) -> np.ndarray:
        return self.qpos[:, self._r_xy]

    def robot_vel(self) -> np.ndarray:
        return self.qvel[:, self._r_vxy]  # free-joint linear velocity: world frame

    def robot_yaw(self) -> np.ndarray:
        return _yaw_of(self.qpos[:, self._r_quat])

    def obstacle_pos(self) -> np.ndarray:
        return self.qpos[:, self._o_xy]

    def obstacle_vel(self) -> np.ndarray:
        return self.qvel[:, self._o_vxy]

    def obstacle_yaw(self) -> np.ndarray:
        return _yaw_of(self.qpos[:, self._o_quat])

    def robot_wheel_speed(self) -> np.ndarray:
        """(n_envs, N, 4) measured wheel speeds (fl, fr, rl, rr) [rad/s], from the last call's actuator velocity."""
        return self._act_vel[:, self._r_act]

    def unstable(self) -> np.ndarray:
        return self._unstable.copy()

    def data(self, env_id: int) -> mujoco.MjData:
        """A materialized MjData of env env_id (mj_forward done); reused by the next call for the same env."""
        d = self._datas.get(env_id)
        if d is None:
            d = self._datas[env_id] = mujoco.MjData(self.model)
        self.batch.get_data(env_id, d)
        mujoco.mj_forward(self.model, d)
        return d

    def extra_metrics(self) -> dict[str, np.ndarray]:
        """Per-env accumulators since reset, over every 240 Hz physics step of the robots' 4N wheel motors.

        wheel_tracking_error: mean |wheel speed - target| / max wheel speed (60 rad/s).
        torque_saturation: fraction of physics steps in which any robot motor was at its torque limit.
        """
        steps = np.maximum(self._n_steps, 1.0)
        return {"wheel_tracking_error": self._err_sum / steps, "torque_saturation": self._sat_steps / steps}


# ---------------------------------------------------------------------- calibration and measurement
# Used by tests/test_wheeled.py, by models/mecanum/README.md and docs/tiers.md
# (`python -m fcca_mj.sim.wheeled` prints every number quoted there).


def measure_tracking(commands, *, settle: float = 2.0, window: float = 1.0) -> np.ndarray:
    """Steady-state body velocity (vx, vy, wz) for each body command (vx, vy, wz), shape (K, 3).

    One env per command in the `open` scenario (3 robots, no obstacles), commanded
    through `step_body` (no yaw hold); the velocity is the mean over the decisions
    of the window, after `settle` seconds, of all robots, in each chassis frame.
    """
    from fcca_mj.task.scenario import load_scenario

    cmds = np.atleast_2d(np.asarray(commands, dtype=float))
    cfg = load_scenario("open")
    sim = WheeledSim(cfg, len(cmds), record_metrics=False)
    sim.reset(range(len(cmds)), [cfg.sample(0)] * len(cmds))
    body = np.broadcast_to(cmds[:, None, :], (len(cmds), cfg.n_robots, 3))
    n_settle, n_win = int(round(settle / cfg.dt)), int(round(window / cfg.dt))
    samples = []
    for k in range(n_settle + n_win):
        sim.step_body(body)
        if k >= n_settle:
            yaw = sim.robot_yaw()
            v = sim.robot_vel()
            c, s = np.cos(yaw), np.sin(yaw)
            wz = sim.qvel[:, sim._r_vxy[:, 0] + 5]  # free-joint angular z (chassis frame; level chassis)
            samples.append(np.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1], wz], axis=-1))
    if sim.unstable().any():
        raise RuntimeError("unstable while measuring tracking")
    return np.mean(samples, axis=(0, 2))


def measure_turtlebot_tracking(commands, *, settle: float = 2.0, window: float = 1.0) -> np.ndarray:
    """Steady-state (v, omega) of one TurtleBot on the arena floor for each command (v, omega), shape (K, 2)."""
    scene = mujoco.MjSpec.from_file(str(SCENE_XML))
    scene.option.timestep = 1.0 / PHYSICS_HZ
    child = mujoco.MjSpec.from_file(str(TURTLEBOT_XML))
    height = float(child.key("home").qpos[2])
    for key in list(child.keys):
        child.delete(key)
    scene.attach(child, frame=scene.worldbody.add_frame(pos=[0, 0, height]), prefix="obstacle0/")
    m = scene.compile()
    geom = DiffDriveGeometry.from_model(m, "obstacle0/")
    out = []
    for v, omega in np.atleast_2d(np.asarray(commands, dtype=float)):
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        d.ctrl[:] = diff_drive_ik(v, omega, geom)
        mujoco.mj_step(m, d, nstep=int(settle * PHYSICS_HZ))
        samples = []
        for _ in range(int(window * PHYSICS_HZ)):
            mujoco.mj_step(m, d)
            yaw = _yaw_of(d.qpos[3:7])
            samples.append([np.cos(yaw) * d.qvel[0] + np.sin(yaw) * d.qvel[1], d.qvel[5]])
        if d.warning.number.any():
            raise RuntimeError("physics warning while measuring TurtleBot tracking")
        out.append(np.mean(samples, axis=0))
    return np.array(out)


def mecanum_test_model(lifted: bool = False) -> mujoco.MjModel:
    """The arena with one Mecanum robot at the origin; lifted: chassis fixed 0.3 m above the floor (bench test)."""
    scene = mujoco.MjSpec.from_file(str(SCENE_XML))
    scene.option.timestep = 1.0 / PHYSICS_HZ
    child = mujoco.MjSpec.from_file(str(MECANUM_XML))
    for key in list(child.keys):
        child.delete(key)
    if lifted:
        child.delete(child.joint("root"))
    scene.attach(child, frame=scene.worldbody.add_frame(pos=[0, 0, 0.3 if lifted else 0.04]), prefix="robot0/")
    return scene.compile()


def measure_step_response(target, *, lifted: bool = False, duration: float = 0.4, settle: float = 0.5) -> dict:
    """Wheel-speed step response of the Mecanum robot's four servos (240 Hz samples).

    target: wheel-speed step (scalar or (4,)) [rad/s] from rest. Returns, per wheel
    with a nonzero target: t95 [s] (from this sample on the speed stays >= 95 % of the target),
    overshoot (max / target - 1, >= 0) and final (mean of the last 0.1 s / target).
    """
    m = mecanum_test_model(lifted)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    mujoco.mj_step(m, d, nstep=int(settle * PHYSICS_HZ))
    tgt = np.broadcast_to(np.asarray(target, dtype=float), (4,)).copy()
    d.ctrl[:] = tgt
    n = int(round(duration * PHYSICS_HZ))
    w = np.empty((n, 4))
    for k in range(n):
        mujoco.mj_step(m, d)
        mujoco.mj_fwdVelocity(m, d)  # actuator_velocity of the state after the step
        w[k] = d.actuator_velocity
    if d.warning.number.any():
        raise RuntimeError("physics warning during the step response")
    t = (np.arange(n) + 1) / PHYSICS_HZ
    nz = tgt != 0
    frac = w[:, nz] / tgt[nz]
    # t95: the first sample from which the speed stays >= 95 % of the target to the end of the window
    below = frac < 0.95
    last_below = np.where(below.any(axis=0), n - 1 - np.argmax(below[::-1], axis=0), -1)
    t95 = np.where(last_below < n - 1, t[np.minimum(last_below + 1, n - 1)], np.inf)
    tail = max(1, int(0.1 * PHYSICS_HZ))
    return {"t95": t95, "overshoot": np.maximum(frac.max(axis=0) - 1.0, 0.0), "final": frac[-tail:].mean(axis=0),
            "t": t, "wheel_speed": w}


def measure_speed(scenario: str = "complex", n_envs: int = 1, *, decisions: int = 60, record_metrics: bool = True,
                  seed: int = 0) -> dict:
    """Raw mj_step time of the composed model vs WheeledSim.step time, on the same physics, call by call.

    For each of `decisions` decisions (random world commands), one WheeledSim.step
    call (all n_envs envs) is timed; then the same physics is replayed raw: for
    each env, its state before that call and the wheel targets the call wrote are
    loaded into one MjData and `substeps` plain mj_step calls are timed (the
    loading is not). The raw side thus does exactly the batch's physics work,
    transients included. Adjacent pairs share the machine's load, so the median
    of the per-decision ratios (`ratio`) is robust on a shared machine; minima
    and medians of the times are reported too.

    ratio = env_steps_per_s / (1 / (substeps * raw mj_step time)), the number the
    speed target is on; overhead_us = per call, beyond the raw physics.
    """
    import time

    from fcca_mj.task.scenario import load_scenario

    cfg = load_scenario(scenario)
    sim = WheeledSim(cfg, n_envs, record_metrics=record_metrics)
    sim.reset(range(n_envs), [cfg.sample(seed + s) for s in range(n_envs)])
    rng = np.random.default_rng(seed)
    cmds = rng.uniform(-0.8, 0.8, size=(decisions, n_envs, cfg.n_robots, 2))
    m = sim.model
    d = mujoco.MjData(m)
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    per, raw, cpu_per, cpu_raw = [], [], [], []
    sim.step(cmds[0])
    for k in range(decisions):
        before = sim.batch.state.copy()
        c0, t0 = time.thread_time(), time.perf_counter()
        sim.step(cmds[k])
        per.append(time.perf_counter() - t0)
        cpu_per.append(time.thread_time() - c0)
        ctrl = sim.ctrl.copy()
        wall = cpu = 0.0
        for i in range(n_envs):
            mujoco.mj_setState(m, d, before[i], spec)
            d.ctrl[:] = ctrl[i]
            c0, t0 = time.thread_time(), time.perf_counter()
            mujoco.mj_step(m, d, nstep=sim.substeps)
            wall += time.perf_counter() - t0
            cpu += time.thread_time() - c0
        raw.append(wall)  # n_envs * substeps raw steps
        cpu_raw.append(cpu)
    per, raw, cpu_per, cpu_raw = map(np.asarray, (per, raw, cpu_per, cpu_raw))
    nraw = n_envs * sim.substeps
    out = {"scenario": scenario, "n_envs": n_envs, "substeps": sim.substeps, "nv": m.nv, "nu": m.nu,
           "record_metrics": record_metrics, "decisions": decisions,
           "ratio": float(np.median(raw / per)), "ratio_cpu": float(np.median(cpu_raw / cpu_per))}
    for tag, f in (("_min", np.min), ("_median", np.median)):
        raw_s, step_s = float(f(raw)) / nraw, float(f(per))
        out.update({f"raw_mj_step_us{tag}": raw_s * 1e6, f"sim_step_us{tag}": step_s * 1e6,
                    f"env_steps_per_s{tag}": n_envs / step_s,
                    f"bound_env_steps_per_s{tag}": 1.0 / (sim.substeps * raw_s),
                    f"overhead_us{tag}": (step_s - nraw * raw_s) * 1e6})
    out["overhead_us"] = float(np.median(per - raw)) * 1e6
    return out


def _report() -> None:
    np.set_printoptions(precision=4, suppress=True)
    cmds = np.array([[0.5, 0, 0], [1.0, 0, 0], [0, 0.5, 0], [0, 1.0, 0], [0.5, 0.5, 0], [0, 0, 1.0],
                     [0.5, -0.3, 0.5]])
    got = measure_tracking(cmds)
    print("body-velocity tracking (open scenario, step_body, 2 s settle, 1 s window):")
    for c, g in zip(cmds, got):
        nz = c != 0
        rel = np.abs(g[nz] - c[nz]) / np.abs(c[nz])
        print(f"  cmd vx {c[0]:+.2f} vy {c[1]:+.2f} wz {c[2]:+.2f} -> {g[0]:+.4f} {g[1]:+.4f} {g[2]:+.4f}"
              f"   max rel err {100 * rel.max():.2f} %")
    tb = np.array([[0.5, 0.0], [1.25, 0.0], [0.0, 2.5], [1.0, 1.0], [1.25, 2.5]])
    print("TurtleBot (v, omega) tracking (one obstacle on the floor, 2 s settle, 1 s window):")
    for c, g in zip(tb, measure_turtlebot_tracking(tb)):
        print(f"  cmd v {c[0]:+.2f} omega {c[1]:+.2f} -> {g[0]:+.4f} {g[1]:+.4f}")
    print("wheel-speed step response (t95 [ms] / overshoot [%], worst wheel):")
    for label, tgt, lifted in (("bench (lifted), 0 -> 30 rad/s", 30.0, True),
                               ("bench (lifted), 0 -> 60 rad/s", 60.0, True),
                               ("ground, 0 -> 2 rad/s (linear range)", 2.0, False),
                               ("ground, 0 -> 6.25 rad/s (0.25 m/s forward)", 6.25, False),
                               ("ground, sideways 6.25 rad/s (0.25 m/s)", [-6.25, 6.25, 6.25, -6.25], False),
                               ("ground, 0 -> 25 rad/s (1 m/s forward, torque/traction limited)", 25.0, False)):
        r = measure_step_response(tgt, lifted=lifted)
        print(f"  {label:62s} {1000 * r['t95'].max():6.1f} ms / {100 * r['overshoot'].max():5.1f} %"
              f"   final {r['final'].min():.4f}")
    for n in (1, 8):
        s = measure_speed("complex", n)
        print(f"speed complex n_envs={n}: ratio {s['ratio']:.3f} (median of per-decision pairs; thread CPU time "
              f"{s['ratio_cpu']:.3f}); raw mj_step {s['raw_mj_step_us_min']:.1f} us min / "
              f"{s['raw_mj_step_us_median']:.1f} median; WheeledSim.step {s['sim_step_us_min']:.0f} us min / "
              f"{s['sim_step_us_median']:.0f} median ({s['env_steps_per_s_min']:.0f} env-steps/s at best); "
              f"overhead {s['overhead_us']:.0f} us/call")

if __name__ == "__main__":
    _report()
