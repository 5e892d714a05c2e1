"""Does a policy react to obstacles where it should? |a(obs) - a(obs, obstacles hidden)| per gap bin.

    python benchmarks/obstacle_sensitivity.py runs/A runs/B [--scenario complex] [--steps 150]

Drives each policy (deterministic) in 16 envs of the scenario and, at every decision, also asks it for
the action it would take with the obstacle slots masked out. The mean difference of the two (unit
actions, after the env's clip) is printed per bin of the nearest obstacle's surface gap. A policy that
avoids obstacles reacts strongly near them and hardly at all far away (the DAgger clone of ORCA-F: 0.23
under 0.3 m, 0.02 beyond 1.5 m); one that reacts alike at every distance uses the obstacle inputs as
generic state, not for avoidance.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from fcca_mj.rl.train import load_policy
from fcca_mj.task.env import FCCAVecEnv
from fcca_mj.task.observe import NEAR_SCALE, OBSTACLE_FEATURES

BINS = ((0.0, 0.3), (0.3, 0.7), (0.7, 1.5), (1.5, np.inf))


def sensitivity(policy_path: str, scenario: str, steps: int, seed: int) -> list[tuple[float, float, int, float]]:
    model = load_policy(policy_path)
    env = FCCAVecEnv(scenario, n_envs=16, seed=seed, end_on_collision=True)
    obs = env.reset()
    diffs, gaps = [], []
    for _ in range(steps):
        o = {k: torch.as_tensor(v) for k, v in obs.items()}
        blind = {**o, "obstacles": torch.zeros_like(o["obstacles"]), "obstacle_mask": torch.zeros_like(o["obstacle_mask"])}
        with torch.no_grad():
            seen = model.policy.get_distribution(o).distribution.mean.clamp(-1, 1)
            hidden = model.policy.get_distribution(blind).distribution.mean.clamp(-1, 1)
        diffs.append((seen - hidden).norm(dim=-1).numpy())
        gaps.append(np.where(obs["obstacle_mask"][:, 0] > 0, obs["obstacles"][:, 0, OBSTACLE_FEATURES - 1] * NEAR_SCALE,
                             np.inf))
        action, _ = model.predict(obs, deterministic=True)
        obs, _, _, _ = env.step(action)
    diffs, gaps = np.concatenate(diffs), np.concatenate(gaps)
    rows = []
    for lo, hi in BINS:
        sel = (gaps >= lo) & (gaps < hi)
        rows.append((lo, hi, int(sel.sum()), float(diffs[sel].mean()) if sel.any() else float("nan")))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("policies", nargs="+", help="run directories or policy.zip files")
    ap.add_argument("--scenario", default="complex")
    ap.add_argument("--steps", type=int, default=150, help="decisions per env")
    ap.add_argument("--seed", type=int, default=5)
    args = ap.parse_args()
    print("| policy | " + " | ".join(f"gap {lo:g}-{hi:g} m" for lo, hi in BINS) + " |")
    print("|---" * (len(BINS) + 1) + "|")
    for path in args.policies:
        rows = sensitivity(path, args.scenario, args.steps, args.seed)
        print(f"| {path} | " + " | ".join(f"{d:.3f} (n={n})" for _, _, n, d in rows) + " |")


if __name__ == "__main__":
    main()
