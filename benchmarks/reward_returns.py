"""Which behaviour does a reward prefer? Discounted returns of controllers and policies under it.

    python benchmarks/reward_returns.py --reward rewards/human --scenario open \
        --actors orca-f apf scripted hold runs/some_policy [--reach-and-stay] [--episodes 32]

For each actor: the mean discounted return per agent (gamma and the team mix of training), the
success rate, and the discounted sum of each reward component, over the same episodes. PPO
maximizes exactly this return, so if a policy that never succeeds scores above ORCA-F's near-perfect
success, no training recipe can be expected to find success with that reward under those episode
semantics. `--reach-and-stay` scores episodes that go on after the team has arrived (training's
`end_on_success=false`); `hold` is the policy that commands zero velocity.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from fcca_mj.baselines import make_controller
from fcca_mj.config import TrainConfig
from fcca_mj.design.reward_api import load_reward
from fcca_mj.rl.evaluate import controller_actor, policy_actor
from fcca_mj.rl.train import load_policy
from fcca_mj.task.fcca_task import FCCATask
from fcca_mj.task.scenario import load_scenario

CONTROLLERS = ("orca-f", "apf", "scripted")


def make_actor(name: str):
    if name in CONTROLLERS:
        return controller_actor(make_controller(name))
    if name == "hold":
        return lambda task: np.zeros((task.n_envs, task.n, 2))
    return policy_actor(load_policy(name))


def discounted_returns(actor, scenario, reward_fn, episodes: int, gamma: float, team_reward: float,
                       reach_and_stay: bool, seed: int) -> dict:
    task = FCCATask(scenario, "planar", n_envs=episodes, reward_fn=reward_fn, seed=seed, team_reward=team_reward,
                    end_on_collision=True, end_on_success=not reach_and_stay)
    task.reset()
    ret = np.zeros((episodes, task.n))
    parts: dict[str, float] = {}
    weight, alive = np.ones(episodes), np.ones(episodes, dtype=bool)
    success = np.zeros(episodes, dtype=bool)
    for _ in range(scenario.n_steps):
        rewards, components, term, trunc, infos = task.step(actor(task))
        w = (weight * alive)[:, None]
        ret += w * rewards
        for name, value in components.items():
            parts[name] = parts.get(name, 0.0) + float((w * value).mean())
        success |= alive & np.array([info["success"] for info in infos])
        weight *= gamma
        alive &= ~(term | trunc)
        if not alive.any():
            break
    return {"return": float(ret.mean()), "success_rate": float(success.mean()),
            "components": {k: round(v, 3) for k, v in parts.items()}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reward", default="rewards/human")
    ap.add_argument("--scenario", default="complex")
    ap.add_argument("--actors", nargs="+", default=["orca-f", "apf", "scripted", "hold"])
    ap.add_argument("--episodes", type=int, default=32)
    defaults = TrainConfig()  # score with the discount and team mix that training uses
    ap.add_argument("--gamma", type=float, default=defaults.gamma)
    ap.add_argument("--team-reward", type=float, default=defaults.team_reward)
    ap.add_argument("--reach-and-stay", action="store_true")
    ap.add_argument("--seed", type=int, default=5)
    args = ap.parse_args()
    scenario, reward_fn = load_scenario(args.scenario), load_reward(args.reward)
    out = {name: discounted_returns(make_actor(name), scenario, reward_fn, args.episodes, args.gamma,
                                    args.team_reward, args.reach_and_stay, args.seed) for name in args.actors}
    print(json.dumps({"reward": args.reward, "scenario": args.scenario, "reach_and_stay": args.reach_and_stay,
                      "gamma": args.gamma, "episodes": args.episodes, "actors": out}, indent=2))


if __name__ == "__main__":
    main()
