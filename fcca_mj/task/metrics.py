"""Episode metrics, their aggregation over episodes and seeds, and the JSON schema.

Definitions (docs/scenario.md):
- success: every robot within the goal tolerance at once, with no collision, before the limit;
- hazard incidents: entries of a (robot, obstacle) pair into the hazard zone (surface gap < hazard_distance);
- formation error: mean of f over the decisions until the team arrives (or the episode ends),
  `formation_error_sum` its sum (the paper's scale);
- time: time until the last robot arrives (successful episodes only);
- average acceleration: mean |a| over robots and decisions until arrival, a from differenced velocities.

Which report key averages which episode field, and how each is titled and shown: `fcca_mj.task.metric_schema`.
"""

from __future__ import annotations

import subprocess
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from fcca_mj.task.metric_schema import METRICS, REQUIRED, SPREAD

SCHEMA = "fcca-mj/eval/v1"


@dataclass
class EpisodeMetrics:
    seed: int  # episode seed
    success: bool
    collision: bool  # robot-obstacle or robot-robot contact of the footprints
    robot_collision: bool
    obstacle_collision: bool
    timeout: bool
    out_of_bounds: bool
    unstable: bool  # the physics blew up; the episode was ended
    hazard_incidents: int
    hazard_steps: int  # robot-decisions spent inside a hazard zone
    formation_error: float
    formation_error_sum: float
    time_s: float | None  # None unless success
    avg_accel: float
    steps: int
    extra: dict | None = None  # tier diagnostics (wheel tracking, torque saturation)


def _mean(xs) -> float | None:
    xs = [x for x in xs if x is not None]
    return float(np.mean(xs)) if xs else None


def aggregate(episodes: Sequence[EpisodeMetrics]) -> dict:
    """Rates and means over episodes. Time is averaged over successful episodes only."""
    if not episodes:
        raise ValueError("aggregate() needs at least one episode")
    out = {m.key: _mean(getattr(e, m.field) for e in episodes) for m in METRICS.values() if m.field}
    out["episodes"] = len(episodes)
    extras = [e.extra for e in episodes if e.extra]
    for key in sorted({k for x in extras for k in x}):
        out[key] = _mean(x.get(key) for x in extras)
    return out


def aggregate_seeds(per_seed: dict[int, Sequence[EpisodeMetrics]]) -> dict:
    """Pooled metrics over all episodes plus the spread (std) of each metric across seeds."""
    pooled = aggregate([e for eps in per_seed.values() for e in eps])
    seed_tables = {s: aggregate(eps) for s, eps in per_seed.items()}
    if len(seed_tables) > 1:
        for key in SPREAD:
            vals = [t[key] for t in seed_tables.values() if t[key] is not None]
            pooled[f"{key}_std"] = float(np.std(vals)) if vals else None
    return {"metrics": pooled, "per_seed": {str(s): t for s, t in seed_tables.items()}}


def git_revision() -> str | None:
    try:
        # asked in the folder above the package (the checkout, for a source or editable install)
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              check=True, cwd=Path(__file__).parents[2]).stdout.strip() or None
    except (OSError, subprocess.CalledProcessError):
        return None


def eval_report(*, scenario: str, tier: str, controller: str, seeds: Iterable[int], episodes_per_seed: int,
                per_seed: dict[int, Sequence[EpisodeMetrics]], wall_time_s: float, extra: dict | None = None,
                include_episodes: bool = False) -> dict:
    """The versioned evaluation JSON (same schema for `rollout`, `eval` and tuning)."""
    agg = aggregate_seeds(per_seed)
    report = {
        "schema": SCHEMA,
        "scenario": scenario,
        "tier": tier,
        "controller": controller,
        "episodes": episodes_per_seed,
        "seeds": list(seeds),
        "metrics": agg["metrics"],
        "per_seed": agg["per_seed"],
        "wall_time_s": wall_time_s,
        "git_revision": git_revision(),
        **(extra or {}),
    }
    if include_episodes:
        report["episode_metrics"] = {str(s): [asdict(e) for e in eps] for s, eps in per_seed.items()}
    return report


REQUIRED_KEYS = ("schema", "scenario", "tier", "controller", "episodes", "seeds", "metrics", "per_seed",
                 "wall_time_s")


def validate_report(report: dict) -> None:
    """Raise ValueError naming the first missing or malformed field of an eval JSON."""
    for key in REQUIRED_KEYS:
        if key not in report:
            raise ValueError(f"eval report: missing key {key!r}")
    if report["schema"] != SCHEMA:
        raise ValueError(f"eval report: schema {report['schema']!r} is not {SCHEMA!r}")
    for key in REQUIRED:
        if key not in report["metrics"]:
            raise ValueError(f"eval report: metrics lack {key!r}")
    for key in (k for k in REQUIRED if METRICS[k].rate):
        v = report["metrics"][key]
        if not (0.0 <= v <= 1.0):
            raise ValueError(f"eval report: metrics.{key} = {v} is not a rate in [0, 1]")
