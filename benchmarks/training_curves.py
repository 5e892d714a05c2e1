"""Evaluation curves of training runs (success, collisions, formation error vs. env steps) from train_log.csv.

    python benchmarks/training_curves.py human=runs/h_s0,runs/h_s1,runs/h_s2 goal_only=runs/g_s0,... \
        --out docs/img/from_scratch_curves.png

Each argument is NAME=RUN[,RUN...]: the runs of one recipe over several training seeds. The curve is
their mean at each evaluation and the band their min-max (a single run draws a plain line). The
in-training evaluation uses 20 episodes by default (deterministic actor, the full scenario), so one
point moves by 5 points per episode; the band shows how much the seed matters.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import matplotlib
import numpy as np

from fcca_mj.task.metric_schema import METRICS

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

# train_log.csv's in-training evaluation columns and the metric each one logs
LOGGED = {"eval_success": "success_rate", "eval_collision": "collision_rate", "eval_formation": "formation_error"}
COLUMNS = tuple(LOGGED)


def read_log(run: Path) -> dict[str, np.ndarray]:
    rows = list(csv.DictReader(open(run / "train_log.csv")))
    return {k: np.array([float(r[k]) if r.get(k) not in ("", None) else np.nan for r in rows])
            for k in ("env_steps", *COLUMNS)}


def group(runs: list[Path]) -> dict[str, np.ndarray]:
    """The runs' logs on their common evaluation steps (the shortest run bounds the curve)."""
    logs = [read_log(r) for r in runs]
    n = min(len(log["env_steps"]) for log in logs)
    return {k: np.stack([log[k][:n] for log in logs]) for k in logs[0]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("groups", nargs="+", help="NAME=RUN[,RUN...] (training seeds of one recipe)")
    ap.add_argument("--out", default="training.png")
    args = ap.parse_args()
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
    for item in args.groups:
        name, _, runs = item.rpartition("=")
        paths = [Path(r) for r in runs.split(",")]
        g = group(paths)
        steps = g["env_steps"][0] / 1e3
        label = f"{name or paths[0].name} ({len(paths)} seed{'s' if len(paths) > 1 else ''})"
        for ax, col in zip(axes, COLUMNS):
            mean = np.nanmean(g[col], axis=0)
            line, = ax.plot(steps, mean, marker="o", markersize=3, label=label)
            if len(paths) > 1:
                ax.fill_between(steps, np.nanmin(g[col], axis=0), np.nanmax(g[col], axis=0), alpha=0.2,
                                color=line.get_color(), linewidth=0)
    for ax, col in zip(axes, COLUMNS):
        metric = METRICS[LOGGED[col]]
        ax.set_xlabel("environment steps [k]")
        ax.set_title(f"evaluation {metric.title}")
        ax.grid(alpha=0.3)
        if metric.rate:
            ax.set_ylim(-0.05, 1.05)
    axes[0].legend(fontsize=7, title="line: mean, band: min-max", title_fontsize=7)
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
