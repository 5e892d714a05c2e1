"""Env step rate over the raw MuJoCo step rate, measured in one run on the same model.

ratio = achieved env-step rate / (1 / (substeps x raw mj_step time)), where the raw
time is one `mujoco.mj_step` of the same compiled model on one MjData, replaying the
states the env itself visited (held controls included), so both sides run the same
physics. A ratio of 1 means the env costs nothing beyond its physics. The env is
driven by the scripted controller so that episodes have their normal length. Prints JSON; targets (issue #2):
planar_ratio >= 0.5 and planar_env_steps_per_s >= 5000 (complex: 3 robots, 7 obstacles),
wheeled_ratio >= 0.8.

    python benchmarks/env_speed.py [--seconds 3] [--planar-envs 64] [--wheeled-envs 8] [--reward rewards/human]
"""

from __future__ import annotations

import argparse
import json
import time

import mujoco
import numpy as np

from fcca_mj.baselines.scripted import ScriptedController
from fcca_mj.design.reward_api import load_reward
from fcca_mj.task.fcca_task import FCCATask
from fcca_mj.task.scenario import load_scenario


def record_states(task: FCCATask, decisions: int, actor) -> list[np.ndarray]:
    """Integration states of env 0 (with its controls) at the start of each decision of a real rollout."""
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    states = []
    task.reset()
    for _ in range(decisions):
        _, _, term, trunc, _ = task.step(actor(task))
        data = task.sim.batch.get_data(0)  # the state after the decision = the start of the next one
        state = np.empty(mujoco.mj_stateSize(task.sim.model, spec))
        mujoco.mj_getState(task.sim.model, data, state, spec)
        states.append(state)
        done = np.flatnonzero(term | trunc)
        if len(done):
            task.reset(done)
    return states


def raw_step_time(model: mujoco.MjModel, states: list[np.ndarray], substeps: int, seconds: float) -> float:
    """Seconds per raw mj_step, replaying the recorded decisions: the same physics the env ran."""
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    data = mujoco.MjData(model)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for state in states:
            mujoco.mj_setState(model, data, state, spec)  # restores qpos, qvel, act and the held controls
            mujoco.mj_step(model, data, substeps)
        n += len(states) * substeps
    return (time.perf_counter() - t0) / n


def env_rate(task: FCCATask, seconds: float, actor) -> float:
    """Env steps per second of the full env step: physics, events, observations, reward, policy inputs."""
    task.reset()
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        _, _, term, trunc, _ = task.step(actor(task))
        task.policy_obs()
        done = np.flatnonzero(term | trunc)
        if len(done):
            task.reset(done)
        steps += task.n_envs
    return steps / (time.perf_counter() - t0)


def measure(tier: str, n_envs: int, seconds: float, reward: str | None) -> dict:
    """Rate of the env driven by the scripted controller (episodes of normal length), raw physics replayed."""
    cfg = load_scenario("complex")
    reward_fn = load_reward(reward) if reward else None
    task = FCCATask(cfg, tier, n_envs=n_envs, seed=0, reward_fn=reward_fn)
    ctl = ScriptedController()
    actor = lambda t: ctl.act(t.last_obs)  # noqa: E731
    states = record_states(task, 100, actor)
    rate = env_rate(task, seconds, actor)
    raw = raw_step_time(task.sim.model, states, task.sim.substeps, seconds)
    ideal = 1.0 / (task.sim.substeps * raw)
    return {"env_steps_per_s": rate, "raw_mj_step_us": raw * 1e6, "substeps": task.sim.substeps,
            "ideal_env_steps_per_s": ideal, "ratio": rate / ideal, "n_envs": n_envs}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--planar-envs", type=int, default=64, help="batched envs for the planar tier")
    ap.add_argument("--wheeled-envs", type=int, default=8, help="batched envs for the wheeled tier")
    ap.add_argument("--tiers", nargs="+", default=["planar", "wheeled"])
    ap.add_argument("--reward", default=None,
                    help="reward file to include in the env step (default: the task's built-in placeholder)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    out: dict = {"scenario": "complex", "reward": args.reward or "placeholder"}
    for tier in args.tiers:
        n_envs = args.planar_envs if tier == "planar" else args.wheeled_envs
        batched = measure(tier, n_envs, args.seconds, args.reward)
        single = measure(tier, 1, args.seconds, args.reward)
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
