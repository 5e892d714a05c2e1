"""Training throughput at `fcca-mj train`'s default settings, against this machine's compute ceiling.

    python benchmarks/train_speed.py [--iterations 8] [--set KEY=VALUE ...] [--out FILE]

End to end: PPO exactly as `fcca-mj train` builds it (same TrainConfig defaults, env, VecNormalize,
callbacks left out), timed over `--iterations` rollout + update cycles after one warm-up cycle.

Ceiling: the same network's forward + backward + Adam step on minibatches of the same size, the same
epochs and torch threads, with no env and no SB3 loop around it (inputs taken from a real rollout). It
is the rate the update could reach if nothing else cost time, so

    ceiling_ratio = agent_steps_per_s x n_epochs / ceiling_sample_passes_per_s

is the share of the machine's compute the whole training loop turns into learning (1.0: the env,
inference and bookkeeping are free). Prints one JSON object (and writes it to --out).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from stable_baselines3.common.vec_env import VecNormalize

from fcca_mj.cli import _parse_sets
from fcca_mj.design.reward_api import load_reward
from fcca_mj.rl.train import build_model, make_config
from fcca_mj.task.env import FCCAVecEnv
from fcca_mj.task.scenario import load_scenario


TARGETS = {"ceiling_ratio": 0.7, "env_steps_per_s": 2000.0}  # at the default settings, on a quiet machine


def ceiling(model, n_epochs: int, batch_size: int, seconds: float) -> float:
    """Sample-passes/s of forward + backward + optimizer step of model's policy on its last rollout."""
    policy, buf = model.policy, model.rollout_buffer
    data = next(buf.get(batch_size))  # one real minibatch (SB3 flattens and shuffles the buffer)
    obs, actions = data.observations, data.actions
    adv, returns, old_logp = data.advantages, data.returns, data.old_log_prob
    opt = policy.optimizer
    passes, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(n_epochs):
            values, logp, entropy = policy.evaluate_actions(obs, actions)
            ratio = torch.exp(logp - old_logp)
            clip = model.clip_range(1.0)
            loss = (-torch.min(adv * ratio, adv * torch.clamp(ratio, 1 - clip, 1 + clip)).mean()
                    + model.vf_coef * ((returns - values.flatten()) ** 2).mean() - model.ent_coef * entropy.mean())
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), 0.5)
            opt.step()
            passes += len(actions)
    return passes / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=8, help="timed PPO iterations (rollout + update)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a TrainConfig field")
    ap.add_argument("--ceiling-seconds", type=float, default=20.0)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    cfg = make_config(**_parse_sets(args.set))
    torch.set_num_threads(cfg.threads)

    vec = FCCAVecEnv(load_scenario(cfg.scenario), cfg.tier, n_envs=cfg.n_envs, reward_fn=load_reward(cfg.reward),
                     seed=cfg.seed, team_reward=cfg.team_reward, end_on_collision=cfg.end_on_collision,
                     action_kind=cfg.action_space)
    model = build_model(cfg, VecNormalize(vec, norm_obs=False, norm_reward=True, gamma=cfg.gamma))
    per_iteration = cfg.n_steps * vec.num_envs
    model.learn(total_timesteps=per_iteration)  # warm-up: allocations, first compile of kernels
    t0 = time.perf_counter()
    model.learn(total_timesteps=args.iterations * per_iteration, reset_num_timesteps=False)
    wall = time.perf_counter() - t0
    agent_steps = args.iterations * per_iteration / wall
    passes = ceiling(model, cfg.n_epochs, cfg.batch_size, args.ceiling_seconds)
    out = {
        "env_steps_per_s": agent_steps / vec.n_agents,
        "agent_steps_per_s": agent_steps,
        "ceiling_sample_passes_per_s": passes,
        "ceiling_ratio": agent_steps * cfg.n_epochs / passes,
        "ceiling_env_steps_per_s": passes / cfg.n_epochs / vec.n_agents,
        "wall_s": wall,
        "targets": TARGETS,
        "settings": {k: getattr(cfg, k) for k in ("encoder", "hidden", "n_envs", "n_steps", "batch_size", "n_epochs",
                                                 "scenario", "reward") if hasattr(cfg, k)}
        | {"torch_threads": cfg.threads},
        "torch": torch.__version__,
        "numpy": np.__version__,
    }
    out["targets_met"] = {k: out[k] >= v for k, v in TARGETS.items()}
    out["settings"]["reward"] = Path(cfg.reward).name
    text = json.dumps(out, indent=2)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
