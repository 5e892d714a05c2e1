"""Evaluation curves of training runs (success and collision rate vs. environment steps) from train_log.csv.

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
            for k in ("env_steps", "eval_success", "eval_collision")}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--out", default="training.png")
    args = ap.parse_args()
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.6))
    for run in args.runs:
        log = read_log(Path(run))
        steps = [s / 1e3 for s in log["env_steps"]]
        a.plot(steps, log["eval_success"], marker="o", label=Path(run).name)
        b.plot(steps, log["eval_collision"], marker="o", label=Path(run).name)
    for ax, title in ((a, "evaluation success rate"), (b, "evaluation collision rate")):
        ax.set_xlabel("environment steps [k]")
        ax.set_title(title)
        ax.set_ylim(-0.05, 1.05)
        ax.grid(alpha=0.3)
    a.legend(fontsize=7)
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)


if __name__ == "__main__":
    main()
