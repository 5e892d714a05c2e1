"""Training throughput at `fcca-mj train`'s default settings, against this machine's compute ceiling.

    python benchmarks/train_speed.py [--iterations 8] [--rounds 4] [--set KEY=VALUE ...] [--out FILE]

End to end: PPO exactly as `fcca-mj train` builds it (same TrainConfig defaults, env, VecNormalize,
callbacks left out), timed over `--iterations` rollout + update cycles after one warm-up cycle.

Ceiling: the same network's forward + backward + Adam step on minibatches of the same size, the same
epochs and torch threads, with no env and no SB3 loop around it (inputs taken from a real rollout). It
is the rate the update could reach if nothing else cost time, so

    ceiling_ratio = agent_steps_per_s x n_epochs / ceiling_sample_passes_per_s

is the share of the machine's compute the whole training loop turns into learning (1.0: the env,
inference and bookkeeping are free). Prints one JSON object (and writes it to --out).

The two are measured in `--rounds` alternating blocks (iterations, then a share of the ceiling's
seconds, and again), because a machine's speed can drift within minutes: measured one after the
other, the ratio would compare a fast and a slow minute. Each round's own numbers are in
`rounds`; the top-level ones are over all rounds. `update_share` is the part of the end-to-end wall
time spent in PPO's update (the rest is the rollout), `env_step_share` the part spent stepping the
envs (physics, events, observations, reward, `VecNormalize`; what is left of the rollout is the
policy's inference and SB3's bookkeeping), and `update_vs_ceiling` the update's own rate against the
ceiling, so the gap to a ratio of 1 splits into the three.
"""

from __future__ import annotations

import argparse
import copy
import json
import time
from pathlib import Path

import numpy as np
import torch
from stable_baselines3.common.vec_env import VecNormalize

from fcca_mj.cli import _parse_sets
from fcca_mj.design.reward_api import load_reward
from fcca_mj.rl.train import build_model, make_config, training_vec_env
from fcca_mj.task.scenario import load_scenario


TARGETS = {"ceiling_ratio": 0.7, "env_steps_per_s": 2000.0}  # at the default settings, on a quiet machine


def ceiling(model, n_epochs: int, batch_size: int, seconds: float) -> tuple[int, float]:
    """(sample-passes, seconds) of forward + backward + optimizer steps of model's network on its last rollout.

    The network and optimizer are put back afterwards, so the training measured around it is unchanged.
    """
    policy, buf = model.policy, model.rollout_buffer
    saved = copy.deepcopy((policy.state_dict(), policy.optimizer.state_dict()))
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
    seconds = time.perf_counter() - t0
    policy.load_state_dict(saved[0])
    opt.load_state_dict(saved[1])
    return passes, seconds


class Clock:
    """Adds up the seconds of every call of `owner.method` from now on (the method is wrapped in place)."""

    def __init__(self, owner, method: str):
        self.seconds, self._call = 0.0, getattr(owner, method)
        setattr(owner, method, self._timed)

    def _timed(self, *args, **kwargs):
        t0 = time.perf_counter()
        try:
            return self._call(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - t0


def rates(agent_steps: int, wall: float, passes: int, seconds: float, n_epochs: int, n_agents: int) -> dict:
    """End-to-end and ceiling rates of one stretch of measurement, and their ratio."""
    agent_rate, ceiling_rate = agent_steps / wall, passes / seconds
    return {"env_steps_per_s": agent_rate / n_agents, "agent_steps_per_s": agent_rate,
            "ceiling_sample_passes_per_s": ceiling_rate, "ceiling_ratio": agent_rate * n_epochs / ceiling_rate,
            "ceiling_env_steps_per_s": ceiling_rate / n_epochs / n_agents, "wall_s": wall,
            "ceiling_passes": passes, "ceiling_s": seconds}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=8, help="timed PPO iterations (rollout + update)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a TrainConfig field")
    ap.add_argument("--rounds", type=int, default=4, help="alternating blocks of iterations and ceiling")
    ap.add_argument("--ceiling-seconds", type=float, default=20.0, help="the ceiling's time over all rounds")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    if not 1 <= args.rounds <= args.iterations:
        ap.error(f"--rounds must be between 1 and --iterations ({args.iterations}), got {args.rounds}")
    cfg = make_config(**_parse_sets(args.set))
    torch.set_num_threads(cfg.threads)

    vec = training_vec_env(cfg, load_scenario(cfg.scenario), load_reward(cfg.reward))
    model = build_model(cfg, VecNormalize(vec, norm_obs=False, norm_reward=True, gamma=cfg.gamma))
    per_iteration = cfg.n_steps * vec.num_envs
    model.learn(total_timesteps=per_iteration)  # warm-up: allocations, first compile of kernels
    update, env_step = Clock(model, "train"), Clock(model.env, "step_wait")
    blocks = [len(b) for b in np.array_split(np.arange(args.iterations), args.rounds)]
    rounds, updates, env_steps = [], [], []
    for iterations in blocks:
        update.seconds = env_step.seconds = 0.0
        t0 = time.perf_counter()
        model.learn(total_timesteps=iterations * per_iteration, reset_num_timesteps=False)
        wall = time.perf_counter() - t0
        updates.append(update.seconds)
        env_steps.append(env_step.seconds)
        passes, seconds = ceiling(model, cfg.n_epochs, cfg.batch_size, args.ceiling_seconds / args.rounds)
        rounds.append(rates(iterations * per_iteration, wall, passes, seconds, cfg.n_epochs, vec.n_agents))
    total = rates(args.iterations * per_iteration, sum(r["wall_s"] for r in rounds),
                  sum(r["ceiling_passes"] for r in rounds), sum(r["ceiling_s"] for r in rounds), cfg.n_epochs,
                  vec.n_agents)
    out = {
        **{k: total[k] for k in ("env_steps_per_s", "agent_steps_per_s", "ceiling_sample_passes_per_s",
                                 "ceiling_ratio", "ceiling_env_steps_per_s", "wall_s")},
        "update_share": sum(updates) / total["wall_s"],
        "env_step_share": sum(env_steps) / total["wall_s"],
        "update_vs_ceiling": args.iterations * per_iteration * cfg.n_epochs / sum(updates)
        / total["ceiling_sample_passes_per_s"],
        "rounds": [{k: r[k] for k in ("env_steps_per_s", "ceiling_sample_passes_per_s", "ceiling_ratio")}
                   for r in rounds],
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
