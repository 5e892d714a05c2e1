"""The FCCA task over a batch of environments: episodes, events, observations, rewards, metrics.

`FCCATask` owns one `Sim` (n_envs worlds) and everything the three env APIs
in `env.py` share: sampling an episode per reset, cleaning actions, judging
collisions, arrival and hazards from positions on the scenario radii (the same
way in both tiers), building `RewardObs`, calling the reward function and
accumulating the episode metrics.

Collisions: a robot's footprint touching an obstacle's, a teammate's, or the arena boundary (leaving
the arena; also reported as `out_of_bounds`).

Actions are desired world velocities in units of max_speed: components in
[-1, 1] and the norm capped at 1. NaN or inf components are replaced by 0 (the
robot is told to stop) and counted in `info["invalid_actions"]`; values outside
[-1, 1] are clipped. An env whose physics blows up ends its episode with
`info["unstable"] = True` and finite observations.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from fcca_mj.sim import make_sim
from fcca_mj.task import formation as fm
from fcca_mj.task.metrics import EpisodeMetrics
from fcca_mj.task.observe import (EventObs, PreviousObs, RewardObs, global_state, local_view, policy_inputs,
                                  surface_gaps)
from fcca_mj.task.scenario import Episode, ScenarioConfig, with_active_obstacles, with_start_fraction

RewardFn = Callable[[RewardObs], tuple[np.ndarray, dict[str, np.ndarray]]]


def progress_reward(obs: RewardObs) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """A minimal placeholder: progress toward the goal, a collision penalty, a goal bonus."""
    progress = 5.0 * (obs.previous.goal_distance - obs.agent.goal_distance)
    collision = -50.0 * obs.events.collision
    goal = 20.0 * obs.events.all_reached
    return progress + collision + goal, {"progress": progress, "collision": collision, "goal": goal}


progress_reward.per_agent = True  # every agent's reward depends only on its own rows of obs


DISTANCE_LEVELS = 10  # the distance curriculum starts the team 0, 10 %, ..., 100 % of the way out


def curriculum_levels(kind: str, n_obstacles: int) -> int:
    """The last level of a curriculum ("none", "obstacles", "distance"): the full scenario."""
    return {"none": 0, "obstacles": n_obstacles, "distance": DISTANCE_LEVELS}[kind]


class RewardFailure(RuntimeError):
    """The reward function raised or returned something unusable; the run should end cleanly."""


class _GroupView:
    """One env's slice of a batched observation group, taken field by field on access."""

    __slots__ = ("_group", "_i")

    def __init__(self, group, i: int):
        self._group, self._i = group, i

    def __getattr__(self, name: str):
        return getattr(self._group, name)[self._i]

    def __dir__(self):
        return list(vars(self._group))


class EnvObsView:
    """The RewardObs of env i: the same fields, as read-only views (a reward must not write to them).

    Slicing lazily keeps the per-env cost to the fields a reward actually reads.
    """

    __slots__ = ("agent", "formation", "obstacles", "events", "previous", "dt", "max_speed", "goal_tolerance",
                 "hazard_distance", "step")

    def __init__(self, obs: RewardObs, i: int, step: int):
        self.agent, self.formation = _GroupView(obs.agent, i), _GroupView(obs.formation, i)
        self.obstacles, self.events = _GroupView(obs.obstacles, i), _GroupView(obs.events, i)
        self.previous = _GroupView(obs.previous, i)
        self.dt, self.max_speed, self.goal_tolerance = obs.dt, obs.max_speed, obs.goal_tolerance
        self.hazard_distance, self.step = obs.hazard_distance, step


def _flatten(obs: RewardObs, step: np.ndarray) -> RewardObs:
    """All envs' agents along one agent axis (E x N); `step` per agent."""
    parts = {}
    for name in ("agent", "formation", "obstacles", "events", "previous"):
        group = getattr(obs, name)
        parts[name] = type(group)(**{k: v.reshape(-1, *v.shape[2:]) for k, v in vars(group).items()})
    return RewardObs(**parts, dt=obs.dt, max_speed=obs.max_speed, goal_tolerance=obs.goal_tolerance,
                     hazard_distance=obs.hazard_distance, step=step)


def _freeze(obs: RewardObs) -> RewardObs:
    for name in ("agent", "formation", "obstacles", "events", "previous"):
        for v in vars(getattr(obs, name)).values():
            v.flags.writeable = False
    return obs


class FCCATask:
    def __init__(self, cfg: ScenarioConfig, tier: str = "planar", n_envs: int = 1, reward_fn: RewardFn | None = None,
                 seed: int | None = None, team_reward: float = 1.0, end_on_collision: bool = True,
                 episode_seeds: Sequence[int] | None = None, end_on_success: bool = True, arrival_stop: bool = False):
        """team_reward: weight of the team mean in each agent's reward (1: fully shared, 0: individual).

        arrival_stop: a robot that has come within the goal tolerance is commanded zero velocity for the
        rest of the episode, whatever the policy says (as many real robot stacks do); it brakes within
        the tier's acceleration limit, so a fast arrival can come to rest outside the tolerance.
        """
        if not 0.0 <= team_reward <= 1.0:
            raise ValueError(f"team_reward must be in [0, 1], got {team_reward}")
        self.cfg = cfg
        self.tier = tier
        self.n_envs = n_envs
        self.n = cfg.n_robots
        self.m = cfg.n_obstacles
        self.sim = make_sim(cfg, tier, n_envs)
        self.reward_fn = reward_fn or progress_reward
        self.team_reward = team_reward
        self.end_on_collision = end_on_collision
        self.end_on_success = end_on_success  # False: the team reaches its goals and stays (training only)
        self.arrival_stop = arrival_stop
        # a training curriculum (`fcca_mj.rl.callbacks.Curriculum`) eases new episodes below its last level:
        # "obstacles" parks all but `level` obstacles, "distance" starts the team level / levels of the way
        self.curriculum = "none"
        self.levels = self.level = 0
        self.episode_level = np.zeros(n_envs, dtype=int)  # the level each env's current episode started at
        self.rng = np.random.default_rng(seed)
        self._episode_seeds = list(episode_seeds) if episode_seeds is not None else None
        # per env: the goal shape in the robots' assigned order (goals are matched to robots per episode)
        self._desired_lap = np.broadcast_to(fm.desired_laplacian(cfg.desired_offsets()), (n_envs, self.n, self.n)).copy()
        e, n, m = n_envs, self.n, self.m
        self.episodes: list[Episode | None] = [None] * e
        self.goals = np.zeros((e, n, 2))
        self.step_count = np.zeros(e, dtype=int)
        self._prev_dist = np.zeros((e, n))
        self._prev_vel = np.zeros((e, n, 2))
        self._prev_f = np.zeros((e, n))
        self._in_hazard = np.zeros((e, n, m), dtype=bool)
        self._collided = np.zeros(e, dtype=bool)
        self._arrived_at = np.full(e, -1)
        self._acc = {k: np.zeros(e) for k in ("f_sum", "accel_sum", "hazard_incidents", "hazard_steps")}
        self._rob_coll = np.zeros(e, dtype=bool)
        self._obs_coll = np.zeros(e, dtype=bool)
        self._out = np.zeros(e, dtype=bool)
        self._others = ~np.eye(n, dtype=bool)  # (i, j) pairs with j != i, row by row
        self.obstacle_radius = np.full((e, m), cfg.obstacle_radius)  # per episode (a scenario may draw them)
        self._stopped = np.zeros((e, n), dtype=bool)  # arrival_stop: robots held at rest
        self._desired_rel = np.zeros((e, n, n - 1, 2))  # teammates' goal offsets: fixed for an episode
        self.last_obs: RewardObs | None = None

    # -- episodes ---------------------------------------------------------------------------------------
    def next_episode_seed(self) -> int:
        if self._episode_seeds is not None:
            if not self._episode_seeds:
                raise RuntimeError("FCCATask ran out of the episode seeds it was given")
            return int(self._episode_seeds.pop(0))
        return int(self.rng.integers(2**31 - 1))

    def reset(self, env_ids: Sequence[int] | None = None, seeds: Sequence[int] | None = None) -> None:
        ids = list(range(self.n_envs)) if env_ids is None else list(env_ids)
        seeds = [self.next_episode_seed() for _ in ids] if seeds is None else list(seeds)
        eps = [self.cfg.sample(s) for s in seeds]
        if self.level < self.levels:
            eps = [self._eased(ep) for ep in eps]
        self.sim.reset(ids, eps)
        for i, ep in zip(ids, eps):
            self.episodes[i] = ep
            self.goals[i] = ep.goals
            self.obstacle_radius[i] = self.cfg.obstacle_radius if ep.obstacle_radius is None else ep.obstacle_radius
            self._desired_lap[i] = fm.desired_laplacian(ep.goals)
            self._desired_rel[i] = (ep.goals[None] - ep.goals[:, None])[self._others].reshape(self.n, self.n - 1, 2)
        idx = np.asarray(ids)
        self.episode_level[idx] = self.level
        self.step_count[idx] = 0
        pos = self.sim.robot_pos()[idx]
        self._prev_dist[idx] = np.linalg.norm(self.goals[idx] - pos, axis=-1)
        self._prev_vel[idx] = 0.0
        self._prev_f[idx] = fm.formation_error(pos, self._desired_lap[idx])[:, None]
        self._in_hazard[idx] = False
        self._collided[idx] = False
        self._rob_coll[idx] = False
        self._obs_coll[idx] = False
        self._out[idx] = False
        self._arrived_at[idx] = -1
        self._stopped[idx] = False
        for v in self._acc.values():
            v[idx] = 0.0
        self.last_obs = self._observe(np.zeros((self.n_envs, self.n), dtype=bool), self._in_hazard.any(-1))

    def set_curriculum(self, kind: str, level: int | None = None) -> None:
        """Choose the curriculum ("none", "obstacles", "distance") and its level (None: the first)."""
        self.curriculum = kind
        self.levels = curriculum_levels(kind, self.m)
        self.level = 0 if level is None else min(level, self.levels)

    def _eased(self, ep: Episode) -> Episode:
        if self.curriculum == "obstacles":
            return with_active_obstacles(self.cfg, ep, self.level)
        return with_start_fraction(ep, self.level / self.levels)

    # -- actions ----------------------------------------------------------------------------------------
    def clean_actions(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(E, N, 2) raw actions -> world velocity commands [m/s], and the count of invalid values per env."""
        a = np.asarray(actions, dtype=float).reshape(self.n_envs, self.n, 2)
        bad = ~np.isfinite(a)
        a = np.clip(np.where(bad, 0.0, a), -1.0, 1.0)
        norm = np.linalg.norm(a, axis=-1, keepdims=True)
        a = a / np.maximum(norm, 1.0)
        return a * self.cfg.max_speed, bad.reshape(self.n_envs, -1).sum(axis=1)

    # -- one decision -----------------------------------------------------------------------------------
    def step(self, actions: np.ndarray):
        """Advance all envs by one decision.

        Returns (rewards (E, N), components {name: (E, N)}, terminated (E,), truncated (E,), infos list[dict]).
        Envs that end are NOT reset here; the caller reads `episode_metrics(i)` and then resets them.
        """
        cmd, invalid = self.clean_actions(actions)
        if self.arrival_stop:
            cmd[self._stopped] = 0.0
        self.sim.step(cmd)
        self.step_count += 1
        cfg = self.cfg
        pos, vel = self.sim.robot_pos(), self.sim.robot_vel()
        opos = self.sim.obstacle_pos()

        # events, judged from positions on the scenario radii
        ogap = surface_gaps(pos, opos, cfg.robot_radius, self.obstacle_radius)
        rgap = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1) - 2 * cfg.robot_radius
        rgap[:, np.arange(self.n), np.arange(self.n)] = np.inf
        hit_obstacle = (ogap < 0).any(-1) if self.m else np.zeros((self.n_envs, self.n), dtype=bool)
        hit_robot = (rgap < 0).any(-1)
        # leaving the arena is a collision with its boundary: a free termination would let a reward with
        # per-step penalties be escaped by driving off the map (measured: PPO on rewards/human learned it)
        left_arena = (np.abs(pos) > cfg.arena_half).any(-1)
        collision = hit_obstacle | hit_robot | left_arena
        hazard_pairs = ogap < cfg.hazard_distance
        self._acc["hazard_incidents"] += (hazard_pairs & ~self._in_hazard).sum(axis=(1, 2))
        self._in_hazard = hazard_pairs
        hazard = hazard_pairs.any(-1) if self.m else np.zeros((self.n_envs, self.n), dtype=bool)
        self._rob_coll |= hit_robot.any(-1)
        self._obs_coll |= hit_obstacle.any(-1)
        self._collided |= collision.any(-1)

        obs = self._observe(collision, hazard, pos=pos, vel=vel, opos=opos, ogap=ogap, rgap=rgap)
        if self.arrival_stop:
            self._stopped |= obs.events.reached
        all_reached = obs.events.all_reached[:, 0] & ~self._collided
        f = obs.formation.error[:, 0]
        accel = np.linalg.norm(vel - self._prev_vel, axis=-1).mean(-1) / cfg.dt
        not_arrived = self._arrived_at < 0
        self._acc["f_sum"] += np.where(not_arrived, f, 0.0)
        self._acc["accel_sum"] += np.where(not_arrived, accel, 0.0)
        self._acc["hazard_steps"] += hazard.sum(-1)
        self._arrived_at = np.where(not_arrived & all_reached, self.step_count, self._arrived_at)

        rewards, components = self._rewards(obs)

        unstable = self.sim.unstable()
        out = left_arena.any(-1)
        terminated = ((all_reached if self.end_on_success else False) | unstable | out
                      | (self._collided if self.end_on_collision else False))
        truncated = ~terminated & (self.step_count >= cfg.n_steps)
        infos = [{"invalid_actions": int(invalid[i]), "unstable": bool(unstable[i]), "success": bool(all_reached[i]),
                  "out_of_bounds": bool(out[i])} for i in range(self.n_envs)]
        self._out = out
        self._prev_dist = obs.agent.goal_distance.copy()
        self._prev_vel = vel.copy()
        self._prev_f = obs.formation.error.copy()
        self.last_obs = obs
        return rewards, components, terminated, truncated, infos

    def _rewards(self, obs: RewardObs):
        if getattr(self.reward_fn, "per_agent", False):
            rewards, components = self._rewards_all_agents(obs)
        else:
            rewards, components = self._rewards_per_env(obs)
        if self.team_reward > 0:
            rewards = (1 - self.team_reward) * rewards + self.team_reward * rewards.mean(axis=1, keepdims=True)
        return rewards, components

    def _rewards_all_agents(self, obs: RewardObs):
        """One call over the E x N agents of all envs, for rewards that declare (and were checked) PER_AGENT."""
        e, n = self.n_envs, self.n
        flat = _flatten(obs, np.repeat(self.step_count, n))
        try:
            r, comp = self.reward_fn(flat)
            r = np.asarray(r, dtype=float)
        except Exception as err:
            raise RewardFailure(f"reward function raised {type(err).__name__}: {err}") from err
        if r.shape != (e * n,) or not np.isfinite(r).all():
            raise RewardFailure(f"reward function returned shape {r.shape} or non-finite values; expected "
                                f"({e * n},) finite")
        return r.reshape(e, n), {k: np.broadcast_to(np.asarray(v, float), (e * n,)).reshape(e, n)
                                 for k, v in comp.items()}

    def _rewards_per_env(self, obs: RewardObs):
        e, n = self.n_envs, self.n
        rewards = np.zeros((e, n))
        components: dict[str, np.ndarray] = {}
        for i in range(e):
            try:
                r, comp = self.reward_fn(EnvObsView(obs, i, int(self.step_count[i])))
                r = np.asarray(r, dtype=float)
            except Exception as err:  # an untrusted reward must not take the process down
                raise RewardFailure(f"reward function raised {type(err).__name__}: {err}") from err
            if r.shape != (n,) or not np.isfinite(r).all():
                raise RewardFailure(f"reward function returned shape {r.shape} or non-finite values; expected ({n},) finite")
            rewards[i] = r
            for name, value in comp.items():
                components.setdefault(name, np.zeros((e, n)))[i] = value  # numpy broadcasts scalars
        return rewards, components

    # -- observations -----------------------------------------------------------------------------------
    def _observe(self, collision, hazard, pos=None, vel=None, opos=None, ogap=None, rgap=None) -> RewardObs:
        cfg, n = self.cfg, self.n
        pos = self.sim.robot_pos() if pos is None else pos
        vel = self.sim.robot_vel() if vel is None else vel
        opos = self.sim.obstacle_pos() if opos is None else opos
        ovel = self.sim.obstacle_vel()
        if ogap is None:
            ogap = surface_gaps(pos, opos, cfg.robot_radius, self.obstacle_radius)
        if rgap is None:
            rgap = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1) - 2 * cfg.robot_radius
            rgap[:, np.arange(n), np.arange(n)] = np.inf
        e = self.n_envs
        # the desired offsets are cached per episode; the observation freezes its view, not the cache
        view = local_view(pos, vel, self.goals, opos, ovel, ogap, self._desired_lap, self._desired_rel.view())
        reached = view.agent.goal_distance < cfg.goal_tolerance
        all_reached = np.broadcast_to(reached.all(-1, keepdims=True), (e, n))
        ones = np.ones((e, n), dtype=bool)
        return _freeze(RewardObs(
            agent=view.agent, formation=view.formation, obstacles=view.obstacles,
            events=EventObs(collision=collision, team_collided=self._collided[:, None] & ones, reached=reached,
                            all_reached=all_reached.copy(), hazard=hazard,
                            min_obstacle_distance=ogap.min(-1) if self.m else np.full((e, n), np.inf),
                            min_teammate_distance=rgap.min(-1)),
            previous=PreviousObs(goal_distance=self._prev_dist.copy(), velocity=self._prev_vel.copy(),
                                 speed=np.linalg.norm(self._prev_vel, axis=-1), formation_error=self._prev_f.copy()),
            dt=cfg.dt, max_speed=cfg.max_speed, goal_tolerance=cfg.goal_tolerance,
            hazard_distance=cfg.hazard_distance, step=0,
        ))

    def policy_obs(self) -> dict[str, np.ndarray]:
        """Network inputs for every (env, agent): the local actor view plus the critic's global `state`."""
        obs = self.last_obs
        out = policy_inputs(obs, self.cfg.max_speed)
        out["state"] = global_state(self.sim.robot_pos(), self.sim.robot_vel(), self.goals, self.sim.obstacle_pos(),
                                    self.sim.obstacle_vel(), self.step_count / self.cfg.n_steps, self.cfg.max_speed)
        return out

    # -- metrics ----------------------------------------------------------------------------------------
    def outcome(self, i: int) -> str:
        """Env i's episode so far, in words: running, success, collision (robot/obstacle), out of bounds, timeout."""
        if self._arrived_at[i] >= 0:
            return "success"
        if self._out[i]:
            return "out of bounds"
        if self._obs_coll[i] or self._rob_coll[i]:
            return "collision (" + ("obstacle" if self._obs_coll[i] else "robot") + ")"
        return "timeout" if self.step_count[i] >= self.cfg.n_steps else "running"

    def episode_metrics(self, i: int, terminated: bool, truncated: bool) -> EpisodeMetrics:
        success = bool(self._arrived_at[i] >= 0)
        steps = int(self.step_count[i])
        until = int(self._arrived_at[i]) if success else steps
        extra = {k: float(v[i]) for k, v in self.sim.extra_metrics().items()} or None
        return EpisodeMetrics(
            seed=self.episodes[i].seed, success=success, collision=bool(self._collided[i]),
            robot_collision=bool(self._rob_coll[i]), obstacle_collision=bool(self._obs_coll[i]),
            timeout=bool(truncated and not success), out_of_bounds=bool(self._out[i]),
            unstable=bool(self.sim.unstable()[i]), hazard_incidents=int(self._acc["hazard_incidents"][i]),
            hazard_steps=int(self._acc["hazard_steps"][i]),
            formation_error=float(self._acc["f_sum"][i] / max(until, 1)),
            formation_error_sum=float(self._acc["f_sum"][i]),
            time_s=float(self._arrived_at[i] * self.cfg.dt) if success else None,
            avg_accel=float(self._acc["accel_sum"][i] / max(until, 1)), steps=steps, extra=extra,
        )
