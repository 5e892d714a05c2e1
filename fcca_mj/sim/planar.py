"""The `planar` tier: fast training physics.

Each robot and obstacle is a rigid body on slide-x, slide-y and hinge-yaw
joints. `velocity` actuators track the commanded planar velocity; their force
range is mass x max_accel, which is the acceleration limit (with the scenario's
`instant_velocity` the robots' velocity is set to the command at each decision instead). Obstacles follow
unicycle kinematics (forward speed along their heading plus a yaw rate). No
gravity and no contacts: collisions are judged from positions on the scenario
radii (docs/scenario.md), identically in both tiers.

Physics runs at 50 Hz (5 substeps per 0.1 s decision) with the implicitfast
integrator, which treats the actuator damping implicitly and so stays stable
for any gain. All envs are stepped by one `mujoco.batch.Batch` call.
"""

from __future__ import annotations

import functools
from typing import Sequence

import mujoco
import numpy as np
from mujoco import batch as mjbatch

from fcca_mj import MODELS
from fcca_mj.sim.base import Sim
from fcca_mj.sim.kinematics import YAW_HOLD_GAIN
from fcca_mj.sim.obstacles import PatrolDriver
from fcca_mj.task.scenario import Episode, ScenarioConfig

PHYSICS_DT = 0.02  # [s]
TIME_CONSTANT = 0.05  # velocity-tracking time constant of the actuators [s]
ROBOT_HALF_SIZE = 0.125  # chassis half edge: footprint diagonal 0.35 m
OBSTACLE_RADIUS = 0.175  # physical radius [m]
HEIGHT = 0.1
MAX_SPEED_SANITY = 50.0  # any body faster than this has blown up [m/s]


@functools.lru_cache(maxsize=None)
def model_mass(name: str) -> float:
    """Total mass of models/<name>/robot.xml: the MJCF stays the one source of truth for both tiers."""
    return float(mujoco.MjModel.from_xml_path(str(MODELS / name / "robot.xml")).body_mass.sum())


def _add_planar_body(spec: mujoco.MjSpec, name: str, mass: float, geom: dict, max_force: float,
                     max_torque: float, inertia_z: float) -> None:
    body = spec.worldbody.add_body(name=name, pos=[0, 0, HEIGHT])
    for axis_name, jtype, axis in (("x", mujoco.mjtJoint.mjJNT_SLIDE, [1, 0, 0]),
                                   ("y", mujoco.mjtJoint.mjJNT_SLIDE, [0, 1, 0]),
                                   ("yaw", mujoco.mjtJoint.mjJNT_HINGE, [0, 0, 1])):
        joint = f"{name}/{axis_name}"
        body.add_joint(name=joint, type=jtype, axis=axis)
        act = spec.add_actuator(name=joint, target=joint, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        inertia = mass if axis_name != "yaw" else inertia_z
        act.set_to_velocity(kv=inertia / TIME_CONSTANT)
        limit = max_force if axis_name != "yaw" else max_torque
        act.forcerange = [-limit, limit]
        act.ctrlrange = [-1e3, 1e3]
    body.add_geom(mass=mass, contype=0, conaffinity=0, **geom)


def build_planar_model(cfg: ScenarioConfig) -> mujoco.MjModel:
    spec = mujoco.MjSpec()
    spec.modelname = f"fcca_planar_{cfg.name}"
    spec.option.timestep = PHYSICS_DT
    spec.option.gravity = [0, 0, 0]
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT | mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[cfg.arena_half, cfg.arena_half, 0.1],
                            rgba=[0.85, 0.85, 0.85, 1], contype=0, conaffinity=0)
    h = ROBOT_HALF_SIZE
    robot_mass, obstacle_mass = model_mass("mecanum"), model_mass("turtlebot")
    robot_izz = robot_mass * (2 * h) ** 2 / 6
    for i in range(cfg.n_robots):
        _add_planar_body(spec, f"robot{i}", robot_mass,
                         dict(type=mujoco.mjtGeom.mjGEOM_BOX, size=[h, h, 0.05], rgba=[0.2, 0.4, 0.9, 1]),
                         max_force=robot_mass * cfg.max_accel, max_torque=robot_izz * 20.0, inertia_z=robot_izz)
    r = OBSTACLE_RADIUS
    obstacle_izz = obstacle_mass * r**2 / 2
    for j in range(cfg.n_obstacles):
        # obstacles: acceleration limited like the robots, turning as the unicycle driver commands
        _add_planar_body(spec, f"obstacle{j}", obstacle_mass,
                         dict(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[r, 0.1, 0], rgba=[0.9, 0.3, 0.2, 1]),
                         max_force=obstacle_mass * 2.5, max_torque=obstacle_izz * 20.0, inertia_z=obstacle_izz)
    return spec.compile()


class PlanarSim(Sim):
    tier = "planar"

    def __init__(self, cfg: ScenarioConfig, n_envs: int):
        super().__init__(cfg, n_envs)
        self.model = build_planar_model(cfg)
        self.substeps = int(round(cfg.dt / PHYSICS_DT))
        self.batch = mjbatch.Batch(self.model, n_envs, nthread=1)
        self.qpos = self.batch.bind("qpos")  # live (n_envs, nq) views of the state rows
        self.qvel = self.batch.bind("qvel")
        self.ctrl = self.batch.bind("ctrl")
        n, m = cfg.n_robots, cfg.n_obstacles
        # joints are laid out body by body as (x, y, yaw); robots first, then obstacles
        self._robot = np.arange(n) * 3
        self._obstacle = (n + np.arange(m)) * 3
        self.driver = PatrolDriver(n_envs, m, orca=cfg.obstacle_orca, radius=cfg.obstacle_radius, dt=cfg.dt,
                                   stop_at_end=cfg.obstacle_motion == "stop")
        self._unstable = np.zeros(n_envs, dtype=bool)
        self._data = mujoco.MjData(self.model)

    def reset(self, env_ids: Sequence[int], episodes: Sequence[Episode]) -> None:
        ids = np.asarray(env_ids, dtype=int)
        self.batch.reset(ids, stage=mujoco.mjtStage.mjSTAGE_NONE.value)
        self.driver.reset(ids, episodes)
        for i, ep in zip(ids, episodes):
            q = self.qpos[i]
            q[self._robot] = ep.starts[:, 0]
            q[self._robot + 1] = ep.starts[:, 1]
            q[self._robot + 2] = 0.0
            q[self._obstacle] = ep.obstacle_start[:, 0]
            q[self._obstacle + 1] = ep.obstacle_start[:, 1]
            q[self._obstacle + 2] = self.driver.initial_yaw(i)
            self.qvel[i] = 0.0
            self.ctrl[i] = 0.0
        self._unstable[ids] = False

    def step(self, robot_cmd: np.ndarray) -> None:
        c = self.ctrl
        c[:, self._robot] = robot_cmd[..., 0]
        c[:, self._robot + 1] = robot_cmd[..., 1]
        c[:, self._robot + 2] = -YAW_HOLD_GAIN * self.qpos[:, self._robot + 2]
        if self.cfg.instant_velocity:
            # the velocity actuators then hold the commanded velocity: zero tracking error, zero force
            self.qvel[:, self._robot] = robot_cmd[..., 0]
            self.qvel[:, self._robot + 1] = robot_cmd[..., 1]
        if self.n_obstacles:
            yaw = self.qpos[:, self._obstacle + 2]
            v, omega = self.driver.command(self.obstacle_pos(), yaw)
            c[:, self._obstacle] = v * np.cos(yaw)
            c[:, self._obstacle + 1] = v * np.sin(yaw)
            c[:, self._obstacle + 2] = omega
        last_good = self.qpos.copy()
        try:
            self.batch.step(nstep=self.substeps)
        except mjbatch.SimulationError as err:  # those sims kept their previous state
            self._unstable[err.ids] = True
        bad = ~np.isfinite(self.qvel).all(axis=1) | (np.abs(self.qvel).max(axis=1) > MAX_SPEED_SANITY)
        bad |= ~np.isfinite(self.qpos).all(axis=1)
        if bad.any():
            self._unstable |= bad
            self.qvel[bad] = 0.0
            self.qpos[bad] = last_good[bad]  # accessors keep returning the last finite state

    def robot_pos(self) -> np.ndarray:
        return np.stack([self.qpos[:, self._robot], self.qpos[:, self._robot + 1]], axis=-1)

    def robot_vel(self) -> np.ndarray:
        return np.stack([self.qvel[:, self._robot], self.qvel[:, self._robot + 1]], axis=-1)

    def robot_yaw(self) -> np.ndarray:
        return self.qpos[:, self._robot + 2].copy()

    def obstacle_pos(self) -> np.ndarray:
        return np.stack([self.qpos[:, self._obstacle], self.qpos[:, self._obstacle + 1]], axis=-1)

    def obstacle_vel(self) -> np.ndarray:
        return np.stack([self.qvel[:, self._obstacle], self.qvel[:, self._obstacle + 1]], axis=-1)

    def unstable(self) -> np.ndarray:
        return self._unstable.copy()

    def data(self, env_id: int) -> mujoco.MjData:
        self._data.qpos[:] = self.qpos[env_id]
        self._data.qvel[:] = self.qvel[env_id]
        mujoco.mj_forward(self.model, self._data)
        return self._data
