"""Quality: trained policies against ORCA-F and APF with the paper's protocol, in one run.

    python benchmarks/train_quality.py --budget 2000000 --out benchmarks/results   # trains, then evaluates
    python benchmarks/train_quality.py --policy template=runs/template_complex --out benchmarks/results
    python benchmarks/train_quality.py --rewards human paper_llm progress --init-from runs/bc_orca \
        --budget 400000 --set encoder=deepset n_epochs=5 freeze_actor_steps=50000 learning_rate=2e-4 \
        progress:end_on_collision=true --policy "bc(orca-f)=runs/bc_orca"     # fine-tuned from a BC warm start

Trains each reward in --rewards at the same budget (unless a finished run is given with --policy
NAME=RUN_DIR), then evaluates every policy and the classic controllers on `complex` / `planar` with
3 seeds x 300 episodes (the same episodes for all), and writes one eval JSON per method plus
`table.md`, `table.json` and `table.png` (fcca_mj.rl.compare). Targets (issue #3): a trained policy with
>= 95 % success, lower average time and lower formation error than ORCA-F, within 2 M env steps.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from fcca_mj import REWARDS
from fcca_mj.baselines import make_controller
from fcca_mj.cli import _parse_sets
from fcca_mj.rl.compare import compare
from fcca_mj.rl.evaluate import controller_actor, evaluate, format_table, policy_actor
from fcca_mj.rl.train import load_policy, make_config, train
from fcca_mj.task.scenario import load_scenario


def settings_for(reward: str, items: list[str]) -> dict:
    """KEY=VALUE for every reward and REWARD:KEY=VALUE for one (values parsed as `fcca-mj train --set` does)."""
    mine = []
    for item in items:
        target = item.partition("=")[0].rpartition(":")[0]
        if target in ("", reward):
            mine.append(item.removeprefix(f"{target}:"))
    return _parse_sets(mine)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rewards", nargs="*", default=["human", "paper_llm"], help="rewards/<name> to train")
    ap.add_argument("--policy", nargs="*", default=[], metavar="NAME=RUN", help="already trained runs to include")
    ap.add_argument("--budget", type=int, default=2_000_000, help="env steps per training")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--init-from", default=None, help="warm-start every training from this run (e.g. fcca-mj imitate)")
    ap.add_argument("--set", nargs="*", default=[], metavar="[REWARD:]KEY=VALUE",
                    help="training settings for all rewards, or for one with a REWARD: prefix")
    ap.add_argument("--orca-margin", type=float, default=0.1)
    ap.add_argument("--out", default="runs/bench_train_quality")
    args = ap.parse_args()

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = load_scenario("complex")
    runs = dict(item.split("=", 1) for item in args.policy)
    for name in args.rewards:
        if name in runs:
            continue
        tag = "_from_bc" if args.init_from else ""
        run = Path("runs") / f"quality_{name}{tag}_s{args.seed}"
        if not (run / "eval.json").exists():
            settings = dict(reward=str(REWARDS / name), scenario="complex", total_steps=args.budget, seed=args.seed,
                            init_from=args.init_from, **settings_for(name, args.set))
            train(make_config(**settings), run, resume=(run / "checkpoints" / "policy.zip").exists())
        runs[f"{name} from BC" if args.init_from else name] = str(run)

    reports = []
    for name, run in runs.items():
        path = out / f"ppo_{name}.json"
        rep = evaluate(cfg, "planar", policy_actor(load_policy(run)), f"ppo:{name}", args.seeds, args.episodes,
                       out=path, extra={"run": run})
        print(format_table(rep))
        reports.append(path)
    for ctl in (make_controller("orca-f", safety_margin=args.orca_margin), make_controller("apf")):
        path = out / f"{ctl.name}.json"
        rep = evaluate(cfg, "planar", controller_actor(ctl), getattr(ctl, "label", ctl.name), args.seeds,
                       args.episodes, out=path)
        print(format_table(rep))
        reports.append(path)
    compare(reports, out / "table")
    print((out / "table.md").read_text())


if __name__ == "__main__":
    main()
