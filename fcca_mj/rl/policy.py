"""The shared SB3 policy: decentralized actor, centralized critic (CTDE).

One features extractor computes two disjoint halves: the actor half reads only
the agent's local observation (`agent`, `obstacles`, `obstacle_mask`), the
critic half only the global `state`. A split "mlp extractor" hands the first
half to the action head and the second to the value head, so the actor can be
exported and run on a robot without the global state.

Default networks are the paper's: obstacles through an LSTM (hidden 128) and
an MLP (128), the agent's own features through an MLP (128), concatenated, then
a linear layer with ReLU; value: an MLP (256) on the global state. `deepset`
(permutation-invariant sum pooling) and `mlp` (flattened obstacles) are options.

`critic_input="global+local"` gives the value MLP the agent's own local view
as well (MAPPO's agent-specific global state, Yu et al. 2022): world
coordinates alone make "this robot is 0.4 m from an obstacle and closing" a
hard function to fit, and a critic that cannot see an imminent collision gives
avoidance no advantage signal. The actor is unchanged and stays decentralized.
"""

from __future__ import annotations

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from fcca_mj.rl.value_norm import ValueNorm
from fcca_mj.task.actions import HEADING_ANGLES, HEADINGS, SPEED_FRACTIONS
from fcca_mj.task.observe import (ACTOR_INPUTS, AGENT_GOAL, AGENT_VELOCITY, GOAL_DISTANCE_FEATURE, NEAR_SCALE,
                                  OBSTACLE_VELOCITY)

ENCODERS = ("lstm", "deepset", "mlp")
CRITIC_INPUTS = ("global", "global+local")


class ObstacleEncoder(nn.Module):
    """(B, K, F) obstacle slots + (B, K) mask -> (B, hidden)."""

    def __init__(self, k: int, n_features: int, hidden: int, kind: str):
        super().__init__()
        if kind not in ENCODERS:
            raise ValueError(f"encoder must be one of {ENCODERS}, got {kind!r}")
        self.kind = kind
        inp = n_features + 1  # the mask is an input channel, so padding is never mistaken for an obstacle
        if kind == "lstm":
            self.rnn = nn.LSTM(inp, hidden, batch_first=True)
        elif kind == "deepset":
            self.phi = nn.Sequential(nn.Linear(inp, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())
        else:
            self.flat = nn.Sequential(nn.Linear(k * inp, hidden), nn.ReLU())
        self.mlp = nn.Sequential(nn.Linear(hidden, hidden), nn.ReLU())

    def forward(self, obstacles: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        x = torch.cat([obstacles, mask.unsqueeze(-1)], dim=-1)
        if self.kind == "lstm":
            # slots arrive nearest first; feed them farthest first so the nearest obstacle is read last
            _, (h, _) = self.rnn(torch.flip(x, dims=[1]))
            z = h[-1]
        elif self.kind == "deepset":
            z = (self.phi(x) * mask.unsqueeze(-1)).sum(dim=1)
        else:
            z = self.flat(x.flatten(1))
        return self.mlp(z)


class ActorEncoder(nn.Module):
    """The decentralized actor's trunk on the local observation.

    `obstacle_context=True` hands every obstacle slot the agent's own goal and velocity and the
    obstacle's velocity relative to the agent. Whether an obstacle is closing in depends on the
    robot's own motion (both move at up to the same speed), and a per-obstacle encoder that pools
    before it meets the agent's features (deep sets, the LSTM) cannot otherwise tell a threat from a
    bystander: the relative velocity is the input of every time-to-collision rule (ORCA, CADRL).
    """

    def __init__(self, agent_dim: int, k: int, n_obstacle_features: int, hidden: int = 128, encoder: str = "lstm",
                 obstacle_context: bool = False):
        super().__init__()
        self.obstacle_context = obstacle_context
        extra = 6 if obstacle_context else 0  # own goal (2), own velocity (2), relative velocity (2)
        self.obstacles = ObstacleEncoder(k, n_obstacle_features + extra, hidden, encoder)
        self.own = nn.Sequential(nn.Linear(agent_dim, hidden), nn.ReLU())
        self.head = nn.Sequential(nn.Linear(2 * hidden, hidden), nn.ReLU())
        self.out_dim = hidden

    def obstacle_inputs(self, agent: torch.Tensor, obstacles: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """The obstacle slots as the obstacle encoder reads them (with the agent's context if enabled)."""
        if not self.obstacle_context:
            return obstacles
        k = obstacles.shape[1]
        own_goal = agent[:, None, AGENT_GOAL].expand(-1, k, -1)
        own_vel = agent[:, None, AGENT_VELOCITY].expand(-1, k, -1)
        relative = (obstacles[..., OBSTACLE_VELOCITY] - own_vel) * mask.unsqueeze(-1)
        return torch.cat([obstacles, own_goal, own_vel, relative], dim=-1)

    def forward(self, agent: torch.Tensor, obstacles: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        encoded = self.obstacles(self.obstacle_inputs(agent, obstacles, mask), mask)
        return self.head(torch.cat([self.own(agent), encoded], dim=-1))


class CTDEExtractor(BaseFeaturesExtractor):
    """Features = [actor trunk (local obs) | critic trunk (global state)]."""

    def __init__(self, observation_space: spaces.Dict, hidden: int = 128, critic_hidden: int = 256,
                 encoder: str = "lstm", critic_input: str = "global", obstacle_context: bool = False):
        if critic_input not in CRITIC_INPUTS:
            raise ValueError(f"critic_input must be one of {CRITIC_INPUTS}, got {critic_input!r}")
        k, f = observation_space["obstacles"].shape
        agent_dim = observation_space["agent"].shape[0]
        self.actor_dim = hidden
        self.critic_local = critic_input == "global+local"
        super().__init__(observation_space, features_dim=hidden + critic_hidden)
        self.actor = ActorEncoder(agent_dim, k, f, hidden, encoder, obstacle_context)
        critic_in = observation_space["state"].shape[0] + (agent_dim + k * (f + 1) if self.critic_local else 0)
        self.critic = nn.Sequential(nn.Linear(critic_in, critic_hidden), nn.ReLU(),
                                    nn.Linear(critic_hidden, critic_hidden), nn.ReLU())

    def critic_view(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        if not self.critic_local:
            return obs["state"]
        return torch.cat([obs["state"], obs["agent"], obs["obstacles"].flatten(1), obs["obstacle_mask"]], dim=-1)

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        a = self.actor(obs["agent"], obs["obstacles"], obs["obstacle_mask"])
        return torch.cat([a, self.critic(self.critic_view(obs))], dim=-1)


class SplitLatent(nn.Module):
    """SB3's mlp_extractor slot: route the actor half to the policy head and the critic half to the value head."""

    def __init__(self, actor_dim: int, critic_dim: int):
        super().__init__()
        self.actor_dim = actor_dim
        self.latent_dim_pi = actor_dim
        self.latent_dim_vf = critic_dim

    def forward(self, features: torch.Tensor):
        return self.forward_actor(features), self.forward_critic(features)

    def forward_actor(self, features: torch.Tensor) -> torch.Tensor:
        return features[:, : self.actor_dim]

    def forward_critic(self, features: torch.Tensor) -> torch.Tensor:
        return features[:, self.actor_dim:]


class CTDEPolicy(ActorCriticPolicy):
    """ActorCriticPolicy with the CTDE split; pass encoder options through `features_extractor_kwargs`.

    `bounded_mean=True` puts a tanh on the Gaussian's mean. The env clips actions to [-1, 1], and a
    reward for speed pushes an unbounded mean far past the bound (1.4-2.3 after 700k steps of
    `rewards/progress`): then nearly every sample clips to the same corner and the robot can no longer
    explore a sideways step. A bounded mean keeps the samples spread across the box (measured: no gain
    in success by itself; docs/training.md).

    `value_norm=True` follows the value head with a `ValueNorm` (train with `ValueNormPPO`).
    """

    def __init__(self, observation_space, action_space, lr_schedule, bounded_mean: bool = False,
                 stop_radius: float = 0.3, value_norm: bool = False, **kwargs):
        kwargs.setdefault("features_extractor_class", CTDEExtractor)
        kwargs.setdefault("share_features_extractor", True)
        if bounded_mean and not isinstance(action_space, spaces.Box):
            raise ValueError("bounded_mean applies to the continuous action space only")
        self.bounded_mean = bounded_mean
        self.stop_radius = stop_radius  # discrete actions: the goal tolerance inside which a robot stops
        self.value_norm = value_norm
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)

    def _build(self, lr_schedule) -> None:
        super()._build(lr_schedule)
        if self.bounded_mean:  # the same Linear (already in the optimizer) followed by tanh
            self.action_net = nn.Sequential(self.action_net, nn.Tanh())
        if self.value_norm:  # the value head's Linear then speaks normalized units (`value_norm`)
            self.value_net = nn.Sequential(self.value_net, ValueNorm())

    def _get_constructor_parameters(self) -> dict:
        return {**super()._get_constructor_parameters(), "bounded_mean": self.bounded_mean,
                "stop_radius": self.stop_radius, "value_norm": self.value_norm}

    def _build_mlp_extractor(self) -> None:
        fx = self.features_extractor
        self.mlp_extractor = SplitLatent(fx.actor_dim, fx.features_dim - fx.actor_dim)


class DeterministicActor(nn.Module):
    """The deployable part: local observation -> velocity command in units of max_speed.

    Continuous policies give their mean action, clipped to [-1, 1]; discrete ones (`fcca_mj.task.actions`)
    their most likely heading and speed, mapped to a velocity with the env's tables and zero inside the
    goal tolerance, so every consumer (evaluation, ONNX export, the robot runner, sim-to-sim) reads one
    kind of output.
    """

    def __init__(self, policy: CTDEPolicy):
        super().__init__()
        self.trunk = policy.features_extractor.actor
        self.action_net = policy.action_net
        self.discrete = isinstance(policy.action_space, spaces.MultiDiscrete)
        if self.discrete:
            self.register_buffer("angles", torch.as_tensor(HEADING_ANGLES, dtype=torch.float32))
            self.register_buffer("speeds", torch.as_tensor(SPEED_FRACTIONS, dtype=torch.float32))
            self.stop_radius = float(policy.stop_radius)

    def forward(self, agent: torch.Tensor, obstacles: torch.Tensor, obstacle_mask: torch.Tensor) -> torch.Tensor:
        out = self.action_net(self.trunk(agent, obstacles, obstacle_mask))
        if not self.discrete:
            return torch.clamp(out, -1.0, 1.0)
        angle = self.angles[out[:, :HEADINGS].argmax(dim=-1)]
        speed = self.speeds[out[:, HEADINGS:].argmax(dim=-1)]
        moving = agent[:, GOAL_DISTANCE_FEATURE] * NEAR_SCALE >= self.stop_radius
        return torch.stack([torch.cos(angle), torch.sin(angle)], dim=-1) * (speed * moving).unsqueeze(-1)


class TorchActor:
    """`DeterministicActor` as a numpy function: actor inputs {name: (B, ...)} -> actions (B, 2).

    The one torch inference path of evaluation, sim-to-sim and export (the ONNX actor,
    `runner.OnnxActor`, has the same call signature).
    """

    def __init__(self, policy: CTDEPolicy):
        self.net = DeterministicActor(policy).eval()

    def __call__(self, inputs: dict) -> np.ndarray:
        with torch.no_grad():
            return self.net(*(torch.as_tensor(inputs[k]) for k in ACTOR_INPUTS)).numpy()
