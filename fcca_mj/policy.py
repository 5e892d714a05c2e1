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
"""

from __future__ import annotations

import torch
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

ENCODERS = ("lstm", "deepset", "mlp")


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
    """The decentralized actor's trunk on the local observation."""

    def __init__(self, agent_dim: int, k: int, n_obstacle_features: int, hidden: int = 128, encoder: str = "lstm"):
        super().__init__()
        self.obstacles = ObstacleEncoder(k, n_obstacle_features, hidden, encoder)
        self.own = nn.Sequential(nn.Linear(agent_dim, hidden), nn.ReLU())
        self.head = nn.Sequential(nn.Linear(2 * hidden, hidden), nn.ReLU())
        self.out_dim = hidden

    def forward(self, agent: torch.Tensor, obstacles: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return self.head(torch.cat([self.own(agent), self.obstacles(obstacles, mask)], dim=-1))


class CTDEExtractor(BaseFeaturesExtractor):
    """Features = [actor trunk (local obs) | critic trunk (global state)]."""

    def __init__(self, observation_space: spaces.Dict, hidden: int = 128, critic_hidden: int = 256,
                 encoder: str = "lstm"):
        k, f = observation_space["obstacles"].shape
        self.actor_dim = hidden
        super().__init__(observation_space, features_dim=hidden + critic_hidden)
        self.actor = ActorEncoder(observation_space["agent"].shape[0], k, f, hidden, encoder)
        self.critic = nn.Sequential(nn.Linear(observation_space["state"].shape[0], critic_hidden), nn.ReLU(),
                                    nn.Linear(critic_hidden, critic_hidden), nn.ReLU())

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        a = self.actor(obs["agent"], obs["obstacles"], obs["obstacle_mask"])
        return torch.cat([a, self.critic(obs["state"])], dim=-1)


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
    """ActorCriticPolicy with the CTDE split; pass encoder options through `features_extractor_kwargs`."""

    def __init__(self, observation_space, action_space, lr_schedule, **kwargs):
        kwargs.setdefault("features_extractor_class", CTDEExtractor)
        kwargs.setdefault("share_features_extractor", True)
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)

    def _build_mlp_extractor(self) -> None:
        fx = self.features_extractor
        self.mlp_extractor = SplitLatent(fx.actor_dim, fx.features_dim - fx.actor_dim)


class DeterministicActor(nn.Module):
    """The deployable part: local observation -> mean action in [-1, 1] (for ONNX export and deployment)."""

    def __init__(self, policy: CTDEPolicy):
        super().__init__()
        self.trunk = policy.features_extractor.actor
        self.action_net = policy.action_net

    def forward(self, agent: torch.Tensor, obstacles: torch.Tensor, obstacle_mask: torch.Tensor) -> torch.Tensor:
        return torch.clamp(self.action_net(self.trunk(agent, obstacles, obstacle_mask)), -1.0, 1.0)
