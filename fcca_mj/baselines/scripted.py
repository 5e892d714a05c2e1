"""Scripted formation-keeping go-to-goal with obstacle repulsion.

Not a competitive method: it exists to show that every scenario is solvable
and to check the metrics by hand. Each robot steers toward its goal, adds a
consensus term that pulls the team toward the goal triangle's shape, and is
pushed away from footprints closer than `influence` metres.
"""

from __future__ import annotations

import numpy as np

from fcca_mj.task.observe import RewardObs


class ScriptedController:
    name = "scripted"

    def __init__(self, goal_gain: float = 1.5, formation_gain: float = 0.6, repulsion_gain: float = 0.6,
                 influence: float = 0.8, robot_radius: float = 0.3):
        self.goal_gain = goal_gain
        self.formation_gain = formation_gain
        self.repulsion_gain = repulsion_gain
        self.influence = influence
        self.robot_radius = robot_radius

    def act(self, obs: RewardObs) -> np.ndarray:
        vmax = obs.max_speed
        v = self.goal_gain * obs.agent.goal
        # consensus on the shape: teammate offsets should equal the goal triangle's offsets
        v = v + self.formation_gain * (obs.formation.teammates - obs.formation.desired).mean(axis=-2)
        speed = np.linalg.norm(v, axis=-1, keepdims=True)
        v = v * np.minimum(1.0, vmax / np.maximum(speed, 1e-9))
        o = obs.obstacles
        mates = obs.formation.teammates
        mate_gap = np.linalg.norm(mates, axis=-1) - 2 * self.robot_radius
        v = v + self._repulsion(o.position, o.distance, o.mask) * vmax
        v = v + self._repulsion(mates, mate_gap, np.ones(mate_gap.shape, dtype=bool)) * vmax
        return v / vmax

    def _repulsion(self, rel: np.ndarray, gap: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """Push away from each masked neighbour whose footprint gap is under `influence`."""
        gap = np.maximum(gap, 0.02)
        strength = np.where(mask & (gap < self.influence), 1.0 / gap - 1.0 / self.influence, 0.0)
        away = -rel / np.maximum(np.linalg.norm(rel, axis=-1, keepdims=True), 1e-9)
        return self.repulsion_gain * (strength[..., None] * away).sum(axis=-2)
