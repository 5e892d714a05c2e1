"""Evaluation curves of training runs (success, collision rate, formation error vs. env steps) from train_log.csv.

    python benchmarks/training_curves.py runs/human_complex runs/paper_llm_complex --out docs/img/training.png
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def read_log(run: Path) -> dict[str, list[float]]:
    rows = list(csv.DictReader(open(run / "train_log.csv")))
    return {k: [float(r[k]) if r[k] not in ("", None) else float("nan") for r in rows]
            for k in ("env_steps", "eval_success", "eval_collision", "eval_formation")}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+", help="run directories, optionally NAME=DIR for the legend")
    ap.add_argument("--out", default="training.png")
    args = ap.parse_args()
    fig, (a, b, c) = plt.subplots(1, 3, figsize=(14, 3.8))
    for item in args.runs:
        name, _, run = item.rpartition("=")
        log = read_log(Path(run))
        name = name or Path(run).name
        steps = [s / 1e3 for s in log["env_steps"]]
        a.plot(steps, log["eval_success"], marker="o", label=name)
        b.plot(steps, log["eval_collision"], marker="o", label=name)
        c.plot(steps, log["eval_formation"], marker="o", label=name)
    for ax, title in ((a, "evaluation success rate"), (b, "evaluation collision rate")):
        ax.set_xlabel("environment steps [k]")
        ax.set_title(title)
        ax.set_ylim(-0.05, 1.05)
    for ax in (a, b, c):
        ax.grid(alpha=0.3)
    c.set_xlabel("environment steps [k]")
    c.set_title("formation error (mean f)")
    a.legend(fontsize=7)
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)


if __name__ == "__main__":
    main()
