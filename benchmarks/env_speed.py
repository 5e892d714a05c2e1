"""Env step rate over the raw MuJoCo step rate, measured in one run on the same model.

ratio = achieved env-step rate / (1 / (substeps x raw mj_step time)), where the raw
time is one `mujoco.mj_step` of the same compiled model on one MjData. A ratio of 1
means the env costs nothing beyond its physics. Prints JSON; targets (issue #2):
planar_ratio >= 0.5 and planar_env_steps_per_s >= 5000 (complex: 3 robots, 7 obstacles),
wheeled_ratio >= 0.8.

    python benchmarks/env_speed.py [--seconds 3] [--n-envs 16] [--out benchmarks/env_speed.json]
"""

from __future__ import annotations

import argparse
import json
import time

import mujoco
import numpy as np

from fcca_mj.scenario import load_scenario
from fcca_mj.task import FCCATask


def raw_step_time(model: mujoco.MjModel, seconds: float) -> float:
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    data.ctrl[:] = rng.uniform(-0.5, 0.5, model.nu)
    mujoco.mj_step(model, data, 100)  # warm-up
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        mujoco.mj_step(model, data, 200)
        n += 200
    return (time.perf_counter() - t0) / n


def env_rate(task: FCCATask, seconds: float) -> float:
    """Env steps per second of the full env step: physics, events, observations, reward, policy inputs."""
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (64, task.n_envs, task.n, 2))
    task.reset()
    steps, t0, k = 0, time.perf_counter(), 0
    while time.perf_counter() - t0 < seconds:
        _, _, term, trunc, _ = task.step(actions[k % 64])
        task.policy_obs()
        done = np.flatnonzero(term | trunc)
        if len(done):
            task.reset(done)
        steps += task.n_envs
        k += 1
    return steps / (time.perf_counter() - t0)


def measure(tier: str, n_envs: int, seconds: float) -> dict:
    cfg = load_scenario("complex")
    task = FCCATask(cfg, tier, n_envs=n_envs, seed=0)
    raw = raw_step_time(task.sim.model, seconds)
    rate = env_rate(task, seconds)
    ideal = 1.0 / (task.sim.substeps * raw)
    return {"env_steps_per_s": rate, "raw_mj_step_us": raw * 1e6, "substeps": task.sim.substeps,
            "ideal_env_steps_per_s": ideal, "ratio": rate / ideal, "n_envs": n_envs}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--n-envs", type=int, default=16)
    ap.add_argument("--tiers", nargs="+", default=["planar", "wheeled"])
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    out: dict = {"scenario": "complex", "n_envs": args.n_envs}
    for tier in args.tiers:
        batched = measure(tier, args.n_envs, args.seconds)
        single = measure(tier, 1, args.seconds)
        out[f"{tier}_env_steps_per_s"] = batched["env_steps_per_s"]
        out[f"{tier}_ratio"] = batched["ratio"]
        out[f"{tier}_single_env_steps_per_s"] = single["env_steps_per_s"]
        out[f"{tier}_single_ratio"] = single["ratio"]
        out[f"{tier}_detail"] = {"batched": batched, "single": single}
    text = json.dumps(out, indent=2)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
