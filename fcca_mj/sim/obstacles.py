"""Obstacle drivers: unicycle (differential-drive) commands for every obstacle.

Moving obstacles patrol between their start and end point at their cruise
speed and never yield to the robots; static ones stay put. The driver returns
(forward speed, yaw rate) per obstacle; each tier turns that into motion (the
planar tier into joint velocities, the wheeled tier into wheel speeds), so both
tiers see the same obstacle behaviour.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from fcca_mj.scenario import Episode

TURN_GAIN = 4.0  # yaw rate per rad of heading error [1/s]
MAX_YAW_RATE = 2.5  # TurtleBot3-like turn-rate limit [rad/s]
ARRIVE_RADIUS = 0.25  # switch to the other end point within this distance [m]


class PatrolDriver:
    """Batched patrol driver for (n_envs, M) obstacles."""

    def __init__(self, n_envs: int, n_obstacles: int):
        m = n_obstacles
        self.start = np.zeros((n_envs, m, 2))
        self.end = np.zeros((n_envs, m, 2))
        self.speed = np.zeros((n_envs, m))
        self.to_end = np.ones((n_envs, m), dtype=bool)

    def reset(self, env_ids: Sequence[int], episodes: Sequence[Episode]) -> None:
        for i, ep in zip(env_ids, episodes):
            self.start[i] = ep.obstacle_start
            self.end[i] = ep.obstacle_end
            self.speed[i] = ep.obstacle_speed
            self.to_end[i] = True

    def initial_yaw(self, env_id: int) -> np.ndarray:
        d = self.end[env_id] - self.start[env_id]
        return np.arctan2(d[:, 1], d[:, 0])

    def command(self, pos: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unicycle commands (v, omega), each (n_envs, M), for positions (n_envs, M, 2) and yaw (n_envs, M)."""
        target = np.where(self.to_end[..., None], self.end, self.start)
        arrived = np.linalg.norm(target - pos, axis=-1) < ARRIVE_RADIUS
        self.to_end ^= arrived & (self.speed > 0)
        target = np.where(self.to_end[..., None], self.end, self.start)
        delta = target - pos
        err = np.angle(np.exp(1j * (np.arctan2(delta[..., 1], delta[..., 0]) - yaw)))
        omega = np.clip(TURN_GAIN * err, -MAX_YAW_RATE, MAX_YAW_RATE)
        v = self.speed * np.clip(np.cos(err), 0.0, 1.0)
        moving = self.speed > 0
        return np.where(moving, v, 0.0), np.where(moving, omega, 0.0)
