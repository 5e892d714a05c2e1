"""Obstacle drivers: unicycle (differential-drive) commands for every obstacle.

Moving obstacles patrol between their start and end point at their cruise
speed (or, with `stop_at_end`, drive to the end once and stay there) and never
yield to the robots; static ones stay put. The driver returns
(forward speed, yaw rate) per obstacle; each tier turns that into motion (the
planar tier into joint velocities, the wheeled tier into wheel speeds), so both
tiers see the same obstacle behaviour.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from fcca_mj.task.scenario import Episode

TURN_GAIN = 4.0  # yaw rate per rad of heading error [1/s]
MAX_YAW_RATE = 2.5  # TurtleBot3-like turn-rate limit [rad/s]
ARRIVE_RADIUS = 0.25  # switch to the other end point within this distance [m]


class PatrolDriver:
    """Batched patrol driver for (n_envs, M) obstacles.

    With `orca=True` the moving obstacles also avoid each other (not the robots: they still do not
    yield) through ORCA (`pyrvo`): the patrol's velocity is the preferred velocity, ORCA's answer is
    turned back into a unicycle command. Static obstacles are ORCA agents that never move.
    """

    def __init__(self, n_envs: int, n_obstacles: int, orca: bool = False, radius: float = 0.3,
                 time_horizon: float = 2.0, dt: float = 0.1, stop_at_end: bool = False):
        m = n_obstacles
        self.stop_at_end = stop_at_end
        self.parked = np.zeros((n_envs, m), dtype=bool)  # stop_at_end: reached the end, stays put
        self.start = np.zeros((n_envs, m, 2))
        self.end = np.zeros((n_envs, m, 2))
        self.speed = np.zeros((n_envs, m))
        self.to_end = np.ones((n_envs, m), dtype=bool)
        self.orca = orca and m > 1
        if self.orca:
            import pyrvo

            self._rvo = []
            for _ in range(n_envs):
                sim = pyrvo.RVOSimulator()
                sim.set_time_step(dt)
                # (neighbor_dist, max_neighbors, time_horizon, time_horizon_obst, radius, max_speed)
                sim.set_agent_defaults(5.0, m - 1, time_horizon, time_horizon, radius, 0.0)
                for _ in range(m):
                    sim.add_agent([0.0, 0.0])
                self._rvo.append(sim)

    def reset(self, env_ids: Sequence[int], episodes: Sequence[Episode]) -> None:
        for i, ep in zip(env_ids, episodes):
            self.start[i] = ep.obstacle_start
            self.end[i] = ep.obstacle_end
            self.speed[i] = ep.obstacle_speed
            self.to_end[i] = True
            self.parked[i] = False

    def initial_yaw(self, env_id: int) -> np.ndarray:
        d = self.end[env_id] - self.start[env_id]
        return np.arctan2(d[:, 1], d[:, 0])

    def command(self, pos: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unicycle commands (v, omega), each (n_envs, M), for positions (n_envs, M, 2) and yaw (n_envs, M)."""
        target = np.where(self.to_end[..., None], self.end, self.start)
        arrived = np.linalg.norm(target - pos, axis=-1) < ARRIVE_RADIUS
        if self.stop_at_end:
            self.parked |= arrived & self.to_end & (self.speed > 0)
        self.to_end ^= arrived & (self.speed > 0) & ~self.parked
        target = np.where(self.to_end[..., None], self.end, self.start)
        delta = target - pos
        err = np.angle(np.exp(1j * (np.arctan2(delta[..., 1], delta[..., 0]) - yaw)))
        if self.orca:
            heading = np.arctan2(delta[..., 1], delta[..., 0])
            preferred = self.speed[..., None] * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
            safe = self._orca(pos, yaw, preferred)
            err = np.angle(np.exp(1j * (np.arctan2(safe[..., 1], safe[..., 0]) - yaw)))
            speed = np.linalg.norm(safe, axis=-1)
        else:
            speed = self.speed
        omega = np.clip(TURN_GAIN * err, -MAX_YAW_RATE, MAX_YAW_RATE)
        v = speed * np.clip(np.cos(err), 0.0, 1.0)
        moving = (self.speed > 0) & ~self.parked
        return np.where(moving, v, 0.0), np.where(moving, omega, 0.0)

    def _orca(self, pos: np.ndarray, yaw: np.ndarray, preferred: np.ndarray) -> np.ndarray:
        """ORCA velocities (n_envs, M, 2) among the obstacles of each env."""
        out = np.zeros_like(preferred)
        current = self.speed[..., None] * np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)
        for e, sim in enumerate(self._rvo):
            for j in range(pos.shape[1]):
                sim.set_agent_position(j, pos[e, j].tolist())
                sim.set_agent_velocity(j, current[e, j].tolist())
                sim.set_agent_pref_velocity(j, preferred[e, j].tolist())
                sim.set_agent_max_speed(j, float(self.speed[e, j]))
            sim.do_step()
            out[e] = [sim.get_agent_velocity(j).to_tuple() for j in range(pos.shape[1])]
        return out
