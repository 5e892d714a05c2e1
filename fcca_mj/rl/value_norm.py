"""Value normalization (MAPPO's ValueNorm, Yu et al. 2022): the critic learns returns in units of their
running mean and standard deviation.

VecNormalize already scales the reward by a running std of the discounted return; this also puts the
value head's own targets in units of the returns seen so far (about zero mean, unit variance). The
value head's last layer is followed by `ValueNorm`, which maps its output from normalized units back
to returns, so SB3's rollout collection and GAE see returns as before. `ValueNormPPO` updates the
running statistics from each rollout's returns before the update and divides the value loss by their
variance, which makes SB3's loss exactly the loss in normalized units:
mse(R, mu + sigma v) / sigma^2 = mse((R - mu) / sigma, v).
"""

from __future__ import annotations

import numpy as np
import torch
from stable_baselines3 import PPO
from torch import nn


class ValueNorm(nn.Module):
    """Normalized value -> return, with a debiased running mean and variance of the returns.

    MAPPO's defaults: an exponential average with beta = 0.99999 (over a run's few hundred updates, the
    mean of every return seen so far), the variance floored at 0.01. Before the first update it is the
    identity. The statistics are buffers, so policy.zip and the checkpoints keep them.
    """

    def __init__(self, beta: float = 0.99999, min_var: float = 1e-2):
        super().__init__()
        self.beta, self.min_var = beta, min_var
        self.register_buffer("running_mean", torch.zeros((), dtype=torch.float64))
        self.register_buffer("running_mean_sq", torch.zeros((), dtype=torch.float64))
        self.register_buffer("debiasing", torch.zeros((), dtype=torch.float64))

    def stats(self) -> tuple[float, float]:
        """(mean, variance) of the returns seen so far; (0, 1) before any."""
        weight = self.debiasing.item()  # 1 - beta after the first update, then growing
        if weight == 0.0:
            return 0.0, 1.0
        mean = self.running_mean.item() / weight
        return mean, max(self.running_mean_sq.item() / weight - mean ** 2, self.min_var)

    @torch.no_grad()
    def update(self, returns: np.ndarray) -> None:
        r = torch.as_tensor(np.asarray(returns), dtype=torch.float64)
        self.running_mean.mul_(self.beta).add_((1 - self.beta) * r.mean())
        self.running_mean_sq.mul_(self.beta).add_((1 - self.beta) * (r ** 2).mean())
        self.debiasing.mul_(self.beta).add_(1 - self.beta)

    def forward(self, normalized: torch.Tensor) -> torch.Tensor:
        mean, var = self.stats()
        return normalized * var ** 0.5 + mean


def value_normalizer(policy) -> ValueNorm | None:
    """The policy's ValueNorm, or None for a policy without value normalization."""
    net = policy.value_net
    return net[-1] if isinstance(net, nn.Sequential) and isinstance(net[-1], ValueNorm) else None


class ValueNormPPO(PPO):
    """SB3's PPO; for a policy with a ValueNorm, the value loss is taken in normalized units.

    A policy without one trains exactly as with PPO, so every policy file loads and resumes with this class.
    """

    def train(self) -> None:
        norm = value_normalizer(self.policy)
        if norm is None:
            return super().train()
        norm.update(self.rollout_buffer.returns)
        vf_coef = self.vf_coef
        self.vf_coef = vf_coef / norm.stats()[1]
        try:
            super().train()
        finally:
            self.vf_coef = vf_coef
