"""Matplotlib figures: scenario layouts and episode trajectories (headless, Agg backend)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from fcca_mj.scenario import Episode, ScenarioConfig  # noqa: E402

ROBOT_COLORS = ("tab:blue", "tab:green", "tab:purple", "tab:cyan", "tab:olive")


def _arena(ax, cfg: ScenarioConfig, title: str) -> None:
    h = cfg.arena_half
    ax.set_xlim(-h, h)
    ax.set_ylim(-h, h)
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)


def _triangle(ax, pts: np.ndarray, **kw) -> None:
    closed = np.vstack([pts, pts[:1]])
    ax.plot(closed[:, 0], closed[:, 1], **kw)


def plot_layout(cfg: ScenarioConfig, ep: Episode, out: str | Path) -> None:
    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    _arena(ax, cfg, f"{cfg.name}, seed {ep.seed}")
    for i, (s, g) in enumerate(zip(ep.starts, ep.goals)):
        c = ROBOT_COLORS[i % len(ROBOT_COLORS)]
        ax.add_patch(plt.Circle(s, cfg.robot_radius, color=c, alpha=0.8))
        ax.add_patch(plt.Circle(g, cfg.goal_tolerance, color=c, fill=False, ls="--"))
        ax.annotate("", g, s, arrowprops=dict(arrowstyle="->", color=c, alpha=0.4))
    _triangle(ax, ep.goals, color="k", lw=1, ls=":", label="goal triangle")
    for j in range(len(ep.obstacle_speed)):
        a, b = ep.obstacle_start[j], ep.obstacle_end[j]
        moving = ep.obstacle_speed[j] > 0
        ax.add_patch(plt.Circle(a, cfg.obstacle_radius, color="tab:red" if moving else "dimgray", alpha=0.8))
        ax.add_patch(plt.Circle(a, cfg.obstacle_radius + cfg.robot_radius + cfg.hazard_distance, color="tab:red",
                                fill=False, alpha=0.2))
        if moving:
            ax.plot([a[0], b[0]], [a[1], b[1]], color="tab:red", ls="--", lw=0.8, alpha=0.6)
            ax.text(*a, f"{ep.obstacle_speed[j]:.2f} m/s", fontsize=7)
    if cfg.obstacle_region is not None:
        x0, x1, y0, y1 = cfg.obstacle_region
        ax.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ls="-.", color="gray"))
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def plot_trajectory(cfg: ScenarioConfig, ep: Episode, robot_xy: np.ndarray, obstacle_xy: np.ndarray,
                    out: str | Path, title: str = "", every: int = 10) -> None:
    """robot_xy (T, N, 2) and obstacle_xy (T, M, 2) per decision; the formation is drawn every `every` decisions."""
    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    _arena(ax, cfg, title or f"{cfg.name}, seed {ep.seed}")
    for j in range(obstacle_xy.shape[1]):
        ax.plot(obstacle_xy[:, j, 0], obstacle_xy[:, j, 1], color="tab:red", alpha=0.5, lw=1)
        ax.add_patch(plt.Circle(obstacle_xy[-1, j], cfg.obstacle_radius, color="tab:red", alpha=0.5))
    for t in range(0, len(robot_xy), every):
        _triangle(ax, robot_xy[t], color="gray", lw=0.6, alpha=0.6)
    for i in range(robot_xy.shape[1]):
        c = ROBOT_COLORS[i % len(ROBOT_COLORS)]
        ax.plot(robot_xy[:, i, 0], robot_xy[:, i, 1], color=c, lw=1.5, label=f"robot {i}")
        ax.add_patch(plt.Circle(ep.goals[i], cfg.goal_tolerance, color=c, fill=False, ls="--"))
    _triangle(ax, ep.goals, color="k", lw=1, ls=":")
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
