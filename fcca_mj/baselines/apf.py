"""APF: an artificial-potential-field controller with formation consensus.

A classic, fully vectorized (numpy over envs x robots x obstacles) baseline.
The commanded world velocity of each robot is the sum of

- attraction to its goal: speed `goal_gain * distance`, capped at max_speed;
- formation consensus: `formation_gain * mean_j(teammate_j - desired_j)` (the
  teammates' offsets should equal their offsets in the goal triangle);
- repulsion from each observed obstacle, from its footprint gap g now and from
  the predicted gap at the time of closest approach (velocity-aware term for
  moving obstacles: constant-velocity prediction over `horizon` seconds, using
  the obstacle's observed world velocity and the robot's own velocity),
  magnitude `obstacle_gain * (1/g - 1/influence)` inside the influence gap;
- a tangential ("vortex") component of the obstacle repulsion, turning the push
  toward the side the goal lies on, so the robot slides around an obstacle
  straight ahead instead of stalling in the potential's local minimum;
- repulsion from teammates closer than `teammate_influence` (surface gap);

and is finally capped at max_speed. Each robot uses only its own observation.
"""

from __future__ import annotations

import numpy as np

from fcca_mj.task.observe import RewardObs


def _unit(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = np.linalg.norm(x, axis=-1, keepdims=True)
    return x / np.maximum(n, 1e-9), n[..., 0]


def _cap(v: np.ndarray, vmax: float) -> np.ndarray:
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    return v * np.minimum(1.0, vmax / np.maximum(s, 1e-9))


class APFController:
    name = "apf"

    def __init__(self, goal_gain: float = 2.0, formation_gain: float = 0.6, obstacle_gain: float = 0.5,
                 influence: float = 1.2, predictive_gain: float = 1.0, horizon: float = 2.0,
                 tangential_gain: float = 0.2, teammate_gain: float = 0.3, teammate_influence: float = 0.4,
                 robot_radius: float = 0.3, obstacle_radius: float = 0.3, min_gap: float = 0.02):
        """Gains of the repulsive terms are in m/s per (1/m); gaps and influences are surface gaps [m]."""
        if influence <= 0 or teammate_influence <= 0 or horizon <= 0:
            raise ValueError("influence, teammate_influence and horizon must be > 0")
        self.goal_gain = goal_gain
        self.formation_gain = formation_gain
        self.obstacle_gain = obstacle_gain
        self.influence = influence
        self.predictive_gain = predictive_gain
        self.horizon = horizon
        self.tangential_gain = tangential_gain
        self.teammate_gain = teammate_gain
        self.teammate_influence = teammate_influence
        self.robot_radius = robot_radius
        self.obstacle_radius = obstacle_radius
        self.min_gap = min_gap
        self.label = "apf"

    def _strength(self, gap: np.ndarray, influence: float) -> np.ndarray:
        g = np.maximum(gap, self.min_gap)
        return np.where(gap < influence, 1.0 / g - 1.0 / influence, 0.0)

    def act(self, obs: RewardObs) -> np.ndarray:
        """(..., N, 2) actions: desired world velocity / max_speed, norm <= 1 (leading axes as in obs)."""
        vmax = float(obs.max_speed)
        goal = np.nan_to_num(np.asarray(obs.agent.goal, dtype=float))
        v_own = np.nan_to_num(np.asarray(obs.agent.velocity, dtype=float))
        goal_dir, dist = _unit(goal)
        v = goal_dir * np.minimum(vmax, self.goal_gain * dist)[..., None]
        mates = np.nan_to_num(np.asarray(obs.formation.teammates, dtype=float))
        v = v + self.formation_gain * (mates - np.asarray(obs.formation.desired, dtype=float)).mean(axis=-2)
        v = _cap(v, vmax)

        # obstacles (..., K, 2): now and at the predicted closest approach
        o = obs.obstacles
        p = np.nan_to_num(np.asarray(o.position, dtype=float))
        mask = np.asarray(o.mask, dtype=bool)
        rr = self.robot_radius + self.obstacle_radius
        v_rel = np.nan_to_num(np.asarray(o.velocity, dtype=float)) - v_own[..., None, :]  # obstacle w.r.t. robot
        away, d = _unit(-p)
        push = self._strength(d - rr, self.influence)
        closing = -(p * v_rel).sum(-1)  # > 0 when the gap shrinks
        t_star = np.clip(closing / np.maximum((v_rel ** 2).sum(-1), 1e-9), 0.0, self.horizon)
        p_star = p + v_rel * t_star[..., None]
        away_star, d_star = _unit(-p_star)
        # a predicted pass straight through the robot gives no direction: step sideways of the obstacle's path
        side = np.stack([-v_rel[..., 1], v_rel[..., 0]], axis=-1)
        side = side * np.sign((side * away).sum(-1, keepdims=True) + 1e-12)
        away_star = np.where((d_star < 1e-3)[..., None], _unit(side)[0], away_star)
        weight = np.where(closing > 0, 1.0 - t_star / self.horizon, 0.0)
        push_star = self.predictive_gain * weight * self._strength(d_star - rr, self.influence)
        rep = push[..., None] * away + push_star[..., None] * away_star
        # tangential component: rotate the push by 90 degrees toward the goal's side
        tang = np.stack([-rep[..., 1], rep[..., 0]], axis=-1)
        toward_goal = np.sign((tang * goal_dir[..., None, :]).sum(-1, keepdims=True) + 1e-12)
        rep = rep + self.tangential_gain * toward_goal * tang
        v = v + self.obstacle_gain * vmax * np.where(mask[..., None], rep, 0.0).sum(-2)

        # teammates
        m_away, m_d = _unit(-mates)
        m_push = self._strength(m_d - 2 * self.robot_radius, self.teammate_influence)
        v = v + self.teammate_gain * vmax * (m_push[..., None] * m_away).sum(-2)
        return _cap(v, vmax) / vmax
