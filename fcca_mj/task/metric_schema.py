"""The one list of evaluation metrics: key, title, table format, which way is better, and which table shows what.

Every table, plot label, the designer's prompt and the tuning loop's selection read this module,
so a new metric is one `Metric` here (plus the `EpisodeMetrics` field it averages, computed by the
task) and a place in the groups below that should show it. Definitions: `fcca_mj.task.metrics` and
docs/scenario.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class Metric:
    key: str  # the key in an eval report's `metrics`
    title: str  # human title with its unit, for summaries and plot axes
    label: str  # short column header
    decimals: int  # digits after the point; a rate's are of the fraction (as a percent it has two fewer)
    better: Literal["higher", "lower"] | None  # None: a count that qualifies the others
    meaning: str  # one line for the reward designer's prompt
    field: str | None = None  # the EpisodeMetrics attribute averaged into it; None: not an episode mean
    rate: bool = False  # a fraction (of episodes, or of physics steps): drawn on [0, 1], shown in % in Table II
    required: bool = False  # every eval report carries it since fcca-mj/eval/v1 (validate_report checks)
    spread: bool = False  # the report also gives its std across evaluation seeds, `<key>_std`

    def format(self, value, percent: bool = False, signed: bool = False) -> str:
        """Table text of a value (signed: of a difference, with its sign); "-" for none (e.g. the time of a run
        that never arrived)."""
        if value is None or (isinstance(value, float) and not math.isfinite(value)):
            return "-"
        sign = "+" if signed else ""
        if percent and self.rate:
            return f"{100 * value:{sign}.{max(self.decimals - 2, 0)}f}"
        return f"{value:{sign}.{self.decimals}f}"

    @property
    def reaches(self) -> str:
        """The comparison by which a value reaches a target level: '>=' where higher is better, else '<='."""
        return ">=" if self.better == "higher" else "<="

    def heading(self, percent: bool = False) -> str:
        """The column header, with the unit a percent table adds."""
        return f"{self.label} [%]" if percent and self.rate else self.label

    def axis_label(self, percent: bool = False) -> str:
        return f"{self.title} [%]" if percent and self.rate else self.title


_METRICS = (
    Metric("success_rate", "success rate", "success", 3, "higher",
           "fraction of episodes where every robot arrived with no collision (higher is better)",
           field="success", rate=True, required=True, spread=True),
    Metric("collision_rate", "collision rate", "collision", 3, "lower",
           "fraction of episodes that ended in a collision (lower is better)",
           field="collision", rate=True, required=True),
    Metric("robot_collision_rate", "robot-robot collision rate", "robot coll.", 3, "lower",
           "fraction of episodes with a robot-robot collision", field="robot_collision", rate=True),
    Metric("obstacle_collision_rate", "robot-obstacle collision rate", "obstacle coll.", 3, "lower",
           "fraction of episodes with a robot-obstacle collision", field="obstacle_collision", rate=True),
    Metric("timeout_rate", "timeout rate", "timeout", 3, "lower",
           "fraction of episodes that hit the time limit without success",
           field="timeout", rate=True, required=True),
    Metric("out_of_bounds_rate", "out-of-bounds rate", "out of bounds", 3, "lower",
           "fraction of episodes where a robot left the arena", field="out_of_bounds", rate=True),
    Metric("unstable_rate", "unstable-physics rate", "unstable", 3, "lower",
           "fraction of episodes ended because the physics blew up", field="unstable", rate=True),
    Metric("hazard_incidents", "hazard-zone entries per episode", "hazard entries / ep", 2, "lower",
           "entries into an obstacle's hazard zone per episode (lower is better)",
           field="hazard_incidents", required=True, spread=True),
    Metric("hazard_steps", "robot-steps in a hazard zone per episode", "hazard robot-steps / ep", 2, "lower",
           "robot-decisions spent inside a hazard zone per episode", field="hazard_steps", spread=True),
    Metric("formation_error", "formation error (mean f)", "formation (mean f)", 4, "lower",
           "mean formation error f until arrival (0 = perfect triangle, lower is better)",
           field="formation_error", required=True, spread=True),
    Metric("formation_error_sum", "formation error (sum f)", "formation (sum f)", 1, "lower",
           "sum of f over the decisions until arrival", field="formation_error_sum", required=True, spread=True),
    Metric("avg_time_s", "time to goal [s], successful episodes", "time [s]", 2, "lower",
           "time until the last robot arrives, successful episodes only (lower is better)",
           field="time_s", required=True, spread=True),
    Metric("avg_accel", "mean |acceleration| [m/s^2]", "accel [m/s^2]", 3, "lower",
           "mean |acceleration| of the robots until arrival (lower is steadier)", field="avg_accel", required=True),
    Metric("episodes", "episodes", "episodes", 0, None, "evaluation episodes"),
    # the wheeled tier's diagnostics (`Sim.extra_metrics`), averaged over the episodes that report them
    Metric("wheel_tracking_error", "wheel-speed tracking error (mean |w - w*| / w_max)", "wheel tracking", 4,
           "lower", "mean |wheel speed - target| / max wheel speed over the physics steps (wheeled tier)"),
    Metric("torque_saturation", "physics steps with a motor at its torque limit", "torque saturated", 3, "lower",
           "fraction of physics steps in which any robot motor was at its torque limit (wheeled tier)", rate=True),
)
METRICS: dict[str, Metric] = {m.key: m for m in _METRICS}  # in the order of an eval report's `metrics`

# --- which metrics each table shows, in its column order ------------------------------------------------------
EVAL_SUMMARY = ("success_rate", "collision_rate", "timeout_rate", "hazard_incidents", "hazard_steps",
                "formation_error", "formation_error_sum", "avg_time_s", "avg_accel")  # `fcca-mj eval`'s summary
TABLE_II = ("success_rate", "collision_rate", "avg_time_s", "formation_error", "formation_error_sum",
            "hazard_incidents", "hazard_steps", "avg_accel")  # `fcca-mj compare`, the paper's Table II
TABLE_II_CHART = ("success_rate", "collision_rate", "avg_time_s", "formation_error_sum", "hazard_incidents")
# `fcca-mj report`'s Table I, one row per iteration (also benchmarks/tune_quality.py)
TABLE_I = ("success_rate", "collision_rate", "hazard_incidents", "formation_error", "formation_error_sum",
           "avg_time_s", "avg_accel")
# report's metrics.png: the four the task is judged by first, then the two secondary ones
TABLE_I_PLOT = ("success_rate", "collision_rate", "formation_error", "avg_time_s", "hazard_incidents", "avg_accel")
CANDIDATES = ("success_rate", "collision_rate", "formation_error", "avg_time_s")  # report's every-candidate table
# `fcca-mj tune`'s line per iteration: Table I without the sum, to fit a terminal
TUNING_LOG = ("success_rate", "collision_rate", "hazard_incidents", "formation_error", "avg_time_s", "avg_accel")
SIM2SIM_TABLE = ("success_rate", "collision_rate", "timeout_rate", "formation_error")  # `fcca-mj sim2sim`
# the designer's table of earlier iterations, in the priority order of the task's requirements
DESIGNER_HISTORY = ("success_rate", "collision_rate", "timeout_rate", "hazard_incidents", "formation_error",
                    "avg_time_s", "avg_accel")
# the tuning loop's lexicographic choice, each by its `better`; success is ranked by its 95 % Wilson lower
# bound (tune.SUCCESS_BOUND), hazard entries are the final tie-break before the lower candidate index
SELECTION = ("success_rate", "collision_rate", "formation_error", "avg_time_s", "hazard_incidents")

# the requirement of the designer's task (prompts/task.md, in its priority order) each metric measures: the
# metrics a tuning run can set a target level on (`TuneConfig.targets`)
REQUIREMENT = {"collision_rate": 1, "robot_collision_rate": 1, "obstacle_collision_rate": 1, "hazard_incidents": 1,
               "hazard_steps": 1, "formation_error": 2, "formation_error_sum": 2, "success_rate": 3,
               "timeout_rate": 3, "avg_accel": 4, "avg_time_s": 5}

REQUIRED = tuple(m.key for m in _METRICS if m.required)
SPREAD = tuple(m.key for m in _METRICS if m.spread)


def metrics_of(keys) -> list[Metric]:
    return [METRICS[k] for k in keys]
