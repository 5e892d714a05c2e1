"""The interface both fidelity tiers implement.

A simulation holds `n_envs` independent copies of one scenario's world (one
MuJoCo model, stepped as a `mujoco.batch.Batch` so the per-step loop stays in
C). Everything is batched: positions are (n_envs, N, 2) arrays in the world
frame, metres and m/s. One `step` is one decision (`scenario.dt`, 0.1 s).
"""

from __future__ import annotations

import abc
from typing import Sequence

import mujoco
import numpy as np

from fcca_mj.task.scenario import Episode, ScenarioConfig


class Sim(abc.ABC):
    tier: str
    model: mujoco.MjModel
    substeps: int  # physics steps per decision

    def __init__(self, cfg: ScenarioConfig, n_envs: int):
        self.cfg = cfg
        self.n_envs = n_envs
        self.n_robots = cfg.n_robots
        self.n_obstacles = cfg.n_obstacles

    @abc.abstractmethod
    def reset(self, env_ids: Sequence[int], episodes: Sequence[Episode]) -> None:
        """Put the robots and obstacles of env_ids at their episode's start, at rest."""

    @abc.abstractmethod
    def step(self, robot_cmd: np.ndarray) -> None:
        """Advance every env by one decision; robot_cmd is the (n_envs, N, 2) world velocity [m/s].

        The caller has already made it finite and capped its norm at max_speed.
        Obstacles are driven by the sim's own driver.
        """

    @abc.abstractmethod
    def robot_pos(self) -> np.ndarray:
        """(n_envs, N, 2) chassis positions."""

    @abc.abstractmethod
    def robot_vel(self) -> np.ndarray:
        """(n_envs, N, 2) chassis world velocities."""

    @abc.abstractmethod
    def robot_yaw(self) -> np.ndarray:
        """(n_envs, N) chassis yaw [rad]."""

    @abc.abstractmethod
    def obstacle_pos(self) -> np.ndarray:
        """(n_envs, M, 2)."""

    @abc.abstractmethod
    def obstacle_vel(self) -> np.ndarray:
        """(n_envs, M, 2) world velocities."""

    @abc.abstractmethod
    def unstable(self) -> np.ndarray:
        """(n_envs,) bool: the physics of this env blew up since its last reset."""

    @abc.abstractmethod
    def data(self, env_id: int) -> mujoco.MjData:
        """A materialized MjData of one env (for rendering and inspection)."""

    def extra_metrics(self) -> dict[str, np.ndarray]:
        """Tier-specific per-env diagnostics accumulated since reset (e.g. wheel tracking)."""
        return {}
