"""End-to-end training throughput and where the time goes (env vs. policy inference vs. PPO updates).

    python benchmarks/train_speed.py [--iterations 4] [--reward rewards/human] [--n-envs 16] [--batch-size 1024]

Prints JSON: agent_steps_per_s, env_steps_per_s (team decisions) and the share of wall time spent
in the env's step, in rollout-time policy inference, and in PPO's update epochs.
"""

from __future__ import annotations

import argparse
import json
import time

import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecNormalize

from fcca_mj.env import FCCAVecEnv
from fcca_mj.policy import CTDEPolicy
from fcca_mj.reward_api import load_reward
from fcca_mj.scenario import load_scenario


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--iterations", type=int, default=4, help="PPO iterations (rollout + update)")
    ap.add_argument("--reward", default="rewards/human")
    ap.add_argument("--scenario", default="complex")
    ap.add_argument("--n-envs", type=int, default=16)
    ap.add_argument("--n-steps", type=int, default=128)
    ap.add_argument("--batch-size", type=int, default=1024)
    ap.add_argument("--n-epochs", type=int, default=15)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    vec = FCCAVecEnv(load_scenario(args.scenario), n_envs=args.n_envs, reward_fn=load_reward(args.reward), seed=0)
    timers = {"env": 0.0, "update": 0.0}
    step_wait = vec.step_wait

    def timed_step_wait():
        t = time.perf_counter()
        out = step_wait()
        timers["env"] += time.perf_counter() - t
        return out

    vec.step_wait = timed_step_wait
    env = VecNormalize(vec, norm_obs=False, norm_reward=True)
    model = PPO(CTDEPolicy, env, n_steps=args.n_steps, batch_size=args.batch_size, n_epochs=args.n_epochs,
                device="cpu", seed=0)
    train = model.train

    def timed_train():
        t = time.perf_counter()
        train()
        timers["update"] += time.perf_counter() - t

    model.train = timed_train
    samples = args.iterations * args.n_steps * vec.num_envs
    t0 = time.perf_counter()
    model.learn(total_timesteps=samples)
    wall = time.perf_counter() - t0
    rollout = wall - timers["update"]
    out = {
        "agent_steps_per_s": samples / wall,
        "env_steps_per_s": samples / vec.n_agents / wall,
        "share_env_step": timers["env"] / wall,
        "share_policy_inference_and_buffer": (rollout - timers["env"]) / wall,
        "share_ppo_update": timers["update"] / wall,
        "wall_s": wall,
        "config": vars(args),
    }
    text = json.dumps(out, indent=2)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
