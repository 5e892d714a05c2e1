"""Matplotlib figures: scenario layouts and episode trajectories (headless, Agg backend).

Colours are shared with the videos (`fcca_mj.deploy.render`): one colour per robot (its start, path and
goal), moving obstacles red, static ones grey, the goal triangle dotted black.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from fcca_mj.task.scenario import Episode, ScenarioConfig  # noqa: E402

ROBOT_COLORS = ("tab:blue", "tab:green", "tab:purple", "tab:cyan", "tab:olive")
MOVING, STATIC = "tab:red", "dimgray"


def _arena(ax, cfg: ScenarioConfig, title: str) -> None:
    h = cfg.arena_half
    ax.set_xlim(-h, h)
    ax.set_ylim(-h, h)
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title, fontsize=10)


def _triangle(ax, pts: np.ndarray, **kw) -> None:
    closed = np.vstack([pts, pts[:1]])
    ax.plot(closed[:, 0], closed[:, 1], **kw)


def _disc(color, **kw) -> Line2D:
    """A legend entry drawn as a round marker."""
    return Line2D([], [], **{"ls": "none", "marker": "o", "markersize": 8, "color": color, **kw})


def _legend(ax, handles: list) -> list[str]:
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, borderaxespad=0)
    return [h.get_label() for h in handles]


def plot_layout(cfg: ScenarioConfig, ep: Episode, out: str | Path) -> list[str]:
    """One sampled episode: robot starts with their straight line to the goal, goals, the goal triangle,
    moving obstacles (start, arrow to the end of their patrol, speed) and static ones, hazard zones.
    -> the legend's labels."""
    fig, ax = plt.subplots(figsize=(9.0, 6.5), constrained_layout=True)
    _arena(ax, cfg, f"{cfg.name}, seed {ep.seed}: {len(ep.starts)} robots, {int(ep.obstacle_moving.sum())} moving "
                    f"and {int((~ep.obstacle_moving).sum())} static obstacles")
    handles = []
    for i, (s, g) in enumerate(zip(ep.starts, ep.goals)):
        c = ROBOT_COLORS[i % len(ROBOT_COLORS)]
        ax.add_patch(plt.Circle(s, cfg.robot_radius, color=c, alpha=0.9))
        ax.add_patch(plt.Circle(g, cfg.goal_tolerance, color=c, fill=False, ls="--"))
        ax.annotate("", g, s, arrowprops=dict(arrowstyle="->", color=c, alpha=0.4))
        handles.append(_disc(c, label=f"robot {i}: start, straight line to its goal"))
    _triangle(ax, ep.goals, color="k", lw=1, ls=":")
    handles += [_disc("0.5", fillstyle="none", label=f"goal (tolerance {cfg.goal_tolerance:g} m)"),
                Line2D([], [], color="k", lw=1, ls=":", label="goal triangle")]
    hazard = cfg.obstacle_radius + cfg.robot_radius + cfg.hazard_distance
    for j in range(len(ep.obstacle_speed)):
        a, b = ep.obstacle_start[j], ep.obstacle_end[j]
        moving = bool(ep.obstacle_moving[j])
        color = MOVING if moving else STATIC
        ax.add_patch(plt.Circle(a, cfg.obstacle_radius, color=color, alpha=0.85))
        ax.add_patch(plt.Circle(a, hazard, color=color, fill=False, alpha=0.25))
        if moving:
            ax.add_patch(plt.Circle(b, cfg.obstacle_radius, color=color, fill=False, ls="--", alpha=0.7))
            ax.annotate("", b, a, arrowprops=dict(arrowstyle="-|>", color=color, alpha=0.7, lw=1.0,
                                                  shrinkA=6, shrinkB=6))
            ax.text(a[0], a[1] + 0.45, f"{ep.obstacle_speed[j]:.2f} m/s", fontsize=7, color=color, ha="center")
    if len(ep.obstacle_speed):
        if ep.obstacle_moving.any():
            handles += [_disc(MOVING, label="moving obstacle (start)"),
                        Line2D([], [], color=MOVING, marker=">", markersize=5, lw=1,
                               label="its patrol: start to end and back, speed"),
                        _disc(MOVING, fillstyle="none", label="end of its patrol")]
        if (~ep.obstacle_moving).any():
            handles.append(_disc(STATIC, label="static obstacle"))
        handles.append(_disc("0.6", fillstyle="none", alpha=0.5,
                             label=f"hazard zone (surface gap < {cfg.hazard_distance:g} m)"))
    if cfg.obstacle_region is not None:
        x0, x1, y0, y1 = cfg.obstacle_region
        ax.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ls="-.", color="gray"))
        handles.append(Patch(fill=False, ls="-.", edgecolor="gray", label="obstacle region"))
    labels = _legend(ax, handles)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return labels


def plot_trajectory(cfg: ScenarioConfig, ep: Episode, robot_xy: np.ndarray, obstacle_xy: np.ndarray,
                    out: str | Path, title: str = "", every: int = 10) -> list[str]:
    """robot_xy (T, N, 2) and obstacle_xy (T, M, 2) per decision; the formation is drawn every `every` decisions.
    -> the legend's labels."""
    fig, ax = plt.subplots(figsize=(9.0, 6.5), constrained_layout=True)
    _arena(ax, cfg, title or f"{cfg.name}, seed {ep.seed}")
    handles = []
    for t in range(0, len(robot_xy), every):
        _triangle(ax, robot_xy[t], color="gray", lw=0.6, alpha=0.6)
    for i in range(robot_xy.shape[1]):
        c = ROBOT_COLORS[i % len(ROBOT_COLORS)]
        ax.plot(robot_xy[:, i, 0], robot_xy[:, i, 1], color=c, lw=1.5)
        ax.plot(*robot_xy[0, i], "o", color=c, fillstyle="none", markersize=6)
        ax.add_patch(plt.Circle(robot_xy[-1, i], cfg.robot_radius, color=c, alpha=0.8))
        ax.add_patch(plt.Circle(ep.goals[i], cfg.goal_tolerance, color=c, fill=False, ls="--"))
        handles.append(Line2D([], [], color=c, lw=1.5, label=f"robot {i}: path, end position"))
    _triangle(ax, ep.goals, color="k", lw=1, ls=":")
    dt = every * cfg.dt
    handles += [_disc("0.4", fillstyle="none", markersize=6, label="start"),
                _disc("0.5", fillstyle="none", label=f"goal (tolerance {cfg.goal_tolerance:g} m)"),
                Line2D([], [], color="k", lw=1, ls=":", label="goal triangle"),
                Line2D([], [], color="gray", lw=0.6, label=f"formation every {dt:g} s")]
    moving = ep.obstacle_moving
    for j in range(obstacle_xy.shape[1]):
        color = MOVING if moving[j] else STATIC
        ax.plot(obstacle_xy[:, j, 0], obstacle_xy[:, j, 1], color=color, alpha=0.5, lw=1)
        ax.add_patch(plt.Circle(obstacle_xy[-1, j], cfg.obstacle_radius, color=color, alpha=0.6))
    if moving.any():
        handles.append(Line2D([], [], color=MOVING, marker="o", alpha=0.6, label="moving obstacle: path, end"))
    if (~moving).any():
        handles.append(_disc(STATIC, alpha=0.6, label="static obstacle"))
    labels = _legend(ax, handles)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return labels
