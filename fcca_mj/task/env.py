"""The three env APIs over one `FCCATask`.

- `FCCAEnv`: Gymnasium, registered as `fcca_mj/FCCA-v0` by `import fcca_mj`; the joint view (all
  agents' observations and actions, the team reward).
- `FCCAParallelEnv`: PettingZoo `ParallelEnv`, one entry per robot.
- `FCCAVecEnv`: an SB3 `VecEnv` with one slot per agent per environment, so one
  shared policy drives every robot. Time limits are truncations
  (`TimeLimit.truncated` in the info, `terminal_observation` set), which SB3's
  PPO bootstraps.

Observation of one agent (a Dict): `agent` (own and formation features),
`obstacles` (K nearest, [p_ox, p_oy, v_ox, v_oy, gap] normalized),
`obstacle_mask`, and `state` (the global state for the centralized critic; the
actor never reads it). Action of one agent: desired world velocity / max_speed
in [-1, 1]^2, norm capped at 1 (see `fcca_mj.task.fcca_task`).
"""

from __future__ import annotations

from typing import Any, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from fcca_mj.task.actions import ActionKind, action_space, discrete_command
from fcca_mj.task.fcca_task import FCCATask, RewardFn
from fcca_mj.task.metrics import EpisodeMetrics
from fcca_mj.task.observe import K_OBSTACLES, OBSTACLE_FEATURES, agent_feature_size, state_size
from fcca_mj.task.scenario import ScenarioConfig, load_scenario


def agent_observation_space(cfg: ScenarioConfig) -> spaces.Dict:
    n, m = cfg.n_robots, cfg.n_obstacles
    # inputs are normalized (positions / 10 m, velocities / max speed), so +-10 bounds every one of them
    box = lambda *shape: spaces.Box(-10.0, 10.0, shape=shape, dtype=np.float32)  # noqa: E731
    return spaces.Dict({
        "agent": box(agent_feature_size(n)),
        "obstacles": box(K_OBSTACLES, OBSTACLE_FEATURES),
        "obstacle_mask": spaces.Box(0.0, 1.0, shape=(K_OBSTACLES,), dtype=np.float32),
        "state": box(state_size(n, m)),
    })


def agent_action_space() -> spaces.Box:
    return action_space("continuous")


def _resolve(scenario: str | ScenarioConfig) -> ScenarioConfig:
    return scenario if isinstance(scenario, ScenarioConfig) else load_scenario(scenario)


class FCCAEnv(gym.Env):
    """Joint view: observations (N, ...) per key, actions (N, 2), the mean of the agents' rewards."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, scenario: str | ScenarioConfig = "complex", tier: str = "planar",
                 reward_fn: RewardFn | None = None, render_mode: str | None = None, **task_kwargs):
        self.cfg = _resolve(scenario)
        self.task = FCCATask(self.cfg, tier, n_envs=1, reward_fn=reward_fn, **task_kwargs)
        n = self.cfg.n_robots
        single = agent_observation_space(self.cfg)
        self.observation_space = spaces.Dict({
            k: spaces.Box(np.repeat(s.low[None], n, 0), np.repeat(s.high[None], n, 0), dtype=np.float32)
            for k, s in single.spaces.items()})
        self.action_space = spaces.Box(-1.0, 1.0, shape=(n, 2), dtype=np.float32)
        self.render_mode = render_mode
        self._renderer = None

    def _obs(self) -> dict[str, np.ndarray]:
        return {k: v[0] for k, v in self.task.policy_obs().items()}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        episode_seed = int(self.np_random.integers(2**31 - 1))
        self.task.reset(seeds=[episode_seed])
        return self._obs(), {"episode_seed": episode_seed}

    def step(self, action):
        rewards, comps, term, trunc, infos = self.task.step(np.asarray(action)[None])
        info = infos[0]
        info["rewards"] = rewards[0]
        info["reward_components"] = {k: v[0] for k, v in comps.items()}
        if term[0] or trunc[0]:
            info["episode_metrics"] = self.task.episode_metrics(0, bool(term[0]), bool(trunc[0]))
        return self._obs(), float(rewards[0].mean()), bool(term[0]), bool(trunc[0]), info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from fcca_mj.deploy.render import SceneRenderer

        if self._renderer is None:
            self._renderer = SceneRenderer(self.task)
        return self._renderer.frame(0)

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class FCCAParallelEnv(ParallelEnv):
    """PettingZoo view: agents `robot_0..robot_{N-1}`; all of them end together."""

    metadata = {"name": "fcca_v0", "render_modes": []}

    def __init__(self, scenario: str | ScenarioConfig = "complex", tier: str = "planar",
                 reward_fn: RewardFn | None = None, **task_kwargs):
        self.cfg = _resolve(scenario)
        self.task = FCCATask(self.cfg, tier, n_envs=1, reward_fn=reward_fn, **task_kwargs)
        self.possible_agents = [f"robot_{i}" for i in range(self.cfg.n_robots)]
        self.agents: list[str] = []
        self._obs_space = agent_observation_space(self.cfg)
        self._act_space = agent_action_space()

    def observation_space(self, agent):
        return self._obs_space

    def action_space(self, agent):
        return self._act_space

    def _obs(self):
        obs = self.task.policy_obs()
        return {a: {k: v[0, i] for k, v in obs.items()} for i, a in enumerate(self.possible_agents)}

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.task.rng = np.random.default_rng(seed)
        self.task.reset()
        self.agents = list(self.possible_agents)
        return self._obs(), {a: {} for a in self.agents}

    def step(self, actions: dict[str, np.ndarray]):
        joint = np.stack([np.asarray(actions.get(a, np.zeros(2)), dtype=float) for a in self.possible_agents])
        rewards, _, term, trunc, infos = self.task.step(joint[None])
        obs = self._obs()
        done_info = infos[0]
        if term[0] or trunc[0]:
            done_info["episode_metrics"] = self.task.episode_metrics(0, bool(term[0]), bool(trunc[0]))
        out = (obs, {a: float(rewards[0, i]) for i, a in enumerate(self.agents)},
               {a: bool(term[0]) for a in self.agents}, {a: bool(trunc[0]) for a in self.agents},
               {a: dict(done_info) for a in self.agents})
        if term[0] or trunc[0]:
            self.agents = []
        return out


class FCCAVecEnv(VecEnv):
    """SB3 VecEnv: slot e * N + i is robot i of environment e. Envs reset themselves when they end.

    `action_kind="discrete"` takes the paper's grid actions (`fcca_mj.task.actions`) and turns them into
    velocities here, with the authors' stop inside the goal tolerance.
    """

    def __init__(self, scenario: str | ScenarioConfig = "complex", tier: str = "planar", n_envs: int = 8,
                 reward_fn: RewardFn | None = None, seed: int | None = None,
                 episode_seeds: Sequence[int] | None = None, action_kind: ActionKind = "continuous",
                 **task_kwargs):
        self.cfg = _resolve(scenario)
        self.task = FCCATask(self.cfg, tier, n_envs=n_envs, reward_fn=reward_fn, seed=seed,
                             episode_seeds=episode_seeds, **task_kwargs)
        self.n_envs = n_envs
        self.n_agents = self.cfg.n_robots
        self.render_mode = None
        self.action_kind = action_kind
        super().__init__(n_envs * self.n_agents, agent_observation_space(self.cfg), action_space(action_kind))
        self._actions: np.ndarray | None = None
        self.finished: list[EpisodeMetrics] = []  # metrics of every episode ended so far
        self.component_sums: dict[str, float] = {}
        self.component_steps = 0

    def _flat_obs(self) -> dict[str, np.ndarray]:
        return {k: v.reshape(self.num_envs, *v.shape[2:]) for k, v in self.task.policy_obs().items()}

    def reset(self):
        self.task.reset()
        return self._flat_obs()

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions).reshape(self.n_envs, self.n_agents, 2)
        if self.action_kind == "discrete":
            actions = discrete_command(actions, self.task.last_obs.agent.goal_distance, self.cfg.goal_tolerance)
        self._actions = actions

    def step_wait(self):
        rewards, comps, term, trunc, task_infos = self.task.step(self._actions)
        for name, v in comps.items():
            self.component_sums[name] = self.component_sums.get(name, 0.0) + float(v.mean())
        self.component_steps += 1
        done = term | trunc
        obs = self._flat_obs()
        infos: list[dict[str, Any]] = [dict(task_infos[e]) for e in range(self.n_envs) for _ in range(self.n_agents)]
        ended = np.flatnonzero(done)
        if len(ended):
            for e in ended:
                metrics = self.task.episode_metrics(int(e), bool(term[e]), bool(trunc[e]))
                self.finished.append(metrics)
                for i in range(self.n_agents):
                    slot = e * self.n_agents + i
                    infos[slot]["terminal_observation"] = {k: v[slot].copy() for k, v in obs.items()}
                    infos[slot]["TimeLimit.truncated"] = bool(trunc[e] and not term[e])
                    infos[slot]["episode_metrics"] = metrics
            self.task.reset(ended)
            fresh = self._flat_obs()
            slots = (ended[:, None] * self.n_agents + np.arange(self.n_agents)).ravel()
            for k in obs:
                obs[k][slots] = fresh[k][slots]
        return (obs, rewards.reshape(-1).astype(np.float32), np.repeat(done, self.n_agents), infos)

    def pop_finished(self) -> list[EpisodeMetrics]:
        out, self.finished = self.finished, []
        return out

    def close(self) -> None:
        pass

    def seed(self, seed: int | None = None):
        self.task.rng = np.random.default_rng(seed)
        return [seed] * self.num_envs

    def get_attr(self, attr_name, indices=None):
        return [getattr(self, attr_name)] * len(self._get_indices(indices))

    def set_attr(self, attr_name, value, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
        return [getattr(self, method_name)(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * len(self._get_indices(indices))

    def _get_indices(self, indices):
        if indices is None:
            return range(self.num_envs)
        return [indices] if isinstance(indices, int) else indices
