"""Where today's plateau rule would have stopped logged training runs.

    python benchmarks/plateau_replay.py runs/M3_s0 runs/M3_s1 ... [--patience 6] [--min-delta 0.05]

The stopping rule only ends a run; it never changes what PPO does before that. So feeding a run's
logged in-training evaluations (train_log.csv: eval_success, policy_loss, curriculum_level) to
`fcca_mj.rl.callbacks.PlateauRule` in order says exactly where the rule would have stopped it. The
rule's settings are today's defaults (`min_delta`, `loss_tolerance`; the patience of the run, or 6 for a run
trained without the rule) unless given here, and its episodes per
evaluation are the run's. Prints one line per run: the steps it trained, why it stopped (status.json),
and where the rule stops it ("-": not before the run's end).
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

from fcca_mj.config import make_config
from fcca_mj.rl.callbacks import PlateauRule
from fcca_mj.task.fcca_task import curriculum_levels
from fcca_mj.task.scenario import load_scenario

PATIENCE = 6  # for a run trained without the rule: the patience `tune` candidates once had


def replay(run: Path, patience: int | None = None, min_delta: float | None = None) -> int | None:
    """Env steps of the evaluation at which the rule stops `run`, or None if it never does."""
    cfg = json.loads((run / "config.json").read_text())
    defaults = make_config()
    rule = PlateauRule(patience or cfg["patience"] or PATIENCE, min_delta or defaults.min_delta,
                       defaults.loss_tolerance, cfg["eval_episodes"])
    full = curriculum_levels(cfg.get("curriculum", "none"), load_scenario(cfg["scenario"]).n_obstacles)
    for row in csv.DictReader(open(run / "train_log.csv")):
        if row["eval_success"] in ("", None) or int(row["curriculum_level"]) < full:
            continue
        if rule.update(float(row["eval_success"]), float(row["policy_loss"])):
            return int(row["env_steps"])
    return None


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="training run directories")
    ap.add_argument("--patience", type=int, default=None, help="override the runs' patience")
    ap.add_argument("--min-delta", type=float, default=None, help="override the default min_delta")
    args = ap.parse_args(argv)
    for run in args.runs:
        status = json.loads((run / "status.json").read_text())
        stop = replay(run, args.patience, args.min_delta)
        print(f"{run}: trained {status['env_steps']} steps ({status.get('stop_reason', status['state'])}); "
              f"this rule stops it at {stop if stop is not None else '-'}")


if __name__ == "__main__":
    main()
