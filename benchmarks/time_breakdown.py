"""Where a method's time to the goal goes: path length, cruising speed and the final approach.

    python benchmarks/time_breakdown.py rewards/human/policy.zip orca-f [--seed 0] [--episodes 300] [--berth 0.4]
        [--scenario complex]

Runs the protocol's episodes 0..N-1 of one evaluation seed (the same episodes for every method) and,
over the successful ones, prints per method: the time to the goal, the straight-line distance from
start to goal and the path each robot drove (means over robots), the path of the team's centre (the
part of the robots' paths that is not spent moving relative to each other), its mean speed while not yet inside
its goal tolerance, and the final approach (from the first decision at which every robot is within
1 m of its goal to the team's arrival), and the robot-steps per episode with an obstacle's surface
closer than `--berth` (0.4 m: where `rewards/human`'s avoidance term charges every step; the hazard
gap of the metrics is 0.2 m). A method that is slower at the same speed drives further. `--scenario open`
(no obstacles) shows how much of a learned team's extra path is not avoidance at all.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from fcca_mj.baselines import make_controller
from fcca_mj.rl.evaluate import controller_actor, policy_actor
from fcca_mj.task.fcca_task import FCCATask
from fcca_mj.task.scenario import ScenarioError, episode_seed, load_scenario

NEAR = 1.0  # [m] every robot this close to its goal starts the final approach
BERTH = 0.4  # [m] twice the hazard gap: rewards/human's avoidance zone
ORCA_MARGIN = 0.1  # the tuned ORCA-F of the results tables
CONTROLLERS = ("orca-f", "apf", "scripted")


def make_actor(name: str):
    if name in CONTROLLERS:
        kwargs = {"safety_margin": ORCA_MARGIN} if name == "orca-f" else {}
        return controller_actor(make_controller(name, **kwargs))
    if not name.endswith(".zip") or not Path(name).is_file():
        raise ValueError(f"method {name!r}: give an existing policy.zip or one of {', '.join(CONTROLLERS)}")
    from fcca_mj.rl.train import load_policy

    return policy_actor(load_policy(name))


def breakdown(name: str, seed: int, episodes: int, n_envs: int = 32, berth: float = BERTH,
              scenario: str = "complex") -> dict:
    cfg = load_scenario(scenario)
    act = make_actor(name)
    rows = []
    for first in range(0, episodes, n_envs):
        batch = min(n_envs, episodes - first)
        task = FCCATask(cfg, "planar", n_envs=batch)
        task.reset(range(batch), [episode_seed(seed, k) for k in range(first, first + batch)])
        straight = task.last_obs.agent.goal_distance.mean(axis=1)
        path, centre_path = np.zeros(batch), np.zeros(batch)
        speed_sum, speed_n, near_steps = np.zeros(batch), np.zeros(batch), np.zeros(batch)
        hazard_steps = np.zeros(batch)
        near_at = np.full(batch, np.nan)
        done, success, ended_at = np.zeros(batch, bool), np.zeros(batch, bool), np.zeros(batch)
        while not done.all():
            _, _, term, trunc, _ = task.step(act(task))
            obs, live = task.last_obs, ~done
            velocity = obs.agent.velocity  # (E, N, 2)
            v = np.linalg.norm(velocity, axis=-1)
            path += np.where(live, v.mean(axis=1) * cfg.dt, 0.0)
            centre_path += np.where(live, np.linalg.norm(velocity.mean(axis=1), axis=-1) * cfg.dt, 0.0)
            moving = live[:, None] & ~obs.events.reached
            speed_sum += (v * moving).sum(axis=1)
            speed_n += moving.sum(axis=1)
            near_steps += np.where(live, (obs.events.min_obstacle_distance < berth).sum(axis=1), 0)
            near = live & (obs.agent.goal_distance < NEAR).all(axis=1) & np.isnan(near_at)
            near_at[near] = task.step_count[near] * cfg.dt
            for i in np.flatnonzero(live & (term | trunc)):
                metrics = task.episode_metrics(int(i), bool(term[i]), bool(trunc[i]))
                success[i], hazard_steps[i] = metrics.success, metrics.hazard_steps
                ended_at[i] = task.step_count[i] * cfg.dt
            done |= term | trunc
        for i in np.flatnonzero(success):
            rows.append((ended_at[i], straight[i], path[i], centre_path[i], speed_sum[i] / speed_n[i],
                         ended_at[i] - near_at[i], near_steps[i], hazard_steps[i]))
    if not rows:
        raise ValueError(f"method {name!r}: no successful episode in episodes 0-{episodes - 1} of seed {seed}")
    time, straight, path, centre_path, speed, final, near, hazard = np.mean(rows, axis=0)
    return {"method": name, "successes": len(rows), "time_s": time, "straight_m": straight, "path_m": path,
            "centre_path_m": centre_path, "speed_m_s": speed, "final_approach_s": final, "near_steps": near,
            "hazard_steps": hazard}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("methods", nargs="+", help="policy.zip files or controllers (orca-f, apf, scripted)")
    ap.add_argument("--seed", type=int, default=0, help="evaluation seed")
    ap.add_argument("--episodes", type=int, default=300, help="episodes 0..N-1 of that seed")
    ap.add_argument("--berth", type=float, default=BERTH, help="obstacle gap [m] counted as a near pass")
    ap.add_argument("--scenario", default="complex", help="built-in scenario or scenario file")
    args = ap.parse_args()
    try:
        load_scenario(args.scenario)  # a bad name is one error line before any table row
    except ScenarioError as err:
        ap.error(f"--scenario: {err}")
    print("| method | successes | time [s] | straight line [m] | path [m] | team centre path [m] | speed [m/s] "
          f"| final approach [s] | robot-steps within {args.berth:g} m / ep |")
    print("|---|---|---|---|---|---|---|---|---|")
    if args.episodes < 1:
        ap.error("--episodes must be at least 1")
    for name in args.methods:
        try:
            r = breakdown(name, args.seed, args.episodes, berth=args.berth, scenario=args.scenario)
        except ValueError as err:
            ap.error(str(err))
        print(f"| {r['method']} | {r['successes']} | {r['time_s']:.2f} | {r['straight_m']:.2f} | {r['path_m']:.2f} "
              f"| {r['centre_path_m']:.2f} | {r['speed_m_s']:.3f} | {r['final_approach_s']:.2f} "
              f"| {r['near_steps']:.1f} |")


if __name__ == "__main__":
    main()
