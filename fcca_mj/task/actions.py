"""A robot's action: a desired world velocity, from a box or from the paper's 18 x 5 grid.

- `continuous`: (vx, vy) / max_speed in [-1, 1]^2, norm capped at 1 (`FCCATask.clean_actions`).
- `discrete`: the action space the paper's authors train their MAPPO with, `MultiDiscrete([18, 5])`:
  heading k x 20 degrees and speed (j + 1) / 5 of max_speed (0.25-1.25 m/s at 1.25 m/s). The slowest
  speed is not zero, so a robot cannot stand still away from its goal; as in the authors' environment,
  a robot inside its goal tolerance stops (`stop_inside`).

Policies always hand on velocities in units of max_speed (`policy.DeterministicActor` maps the grid
with the same tables), so evaluation, export, deployment and sim-to-sim do not depend on the kind.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from gymnasium import spaces

ActionKind = Literal["continuous", "discrete"]
ACTION_KINDS = ("continuous", "discrete")
HEADINGS = 18
SPEEDS = 5

HEADING_ANGLES = 2 * np.pi * np.arange(HEADINGS) / HEADINGS
SPEED_FRACTIONS = np.arange(1, SPEEDS + 1) / SPEEDS  # of max_speed


def action_space(kind: ActionKind = "continuous") -> spaces.Space:
    if kind == "continuous":
        return spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
    if kind == "discrete":
        return spaces.MultiDiscrete([HEADINGS, SPEEDS])
    raise ValueError(f"action kind must be one of {ACTION_KINDS}, got {kind!r}")


def grid_velocity(index: np.ndarray) -> np.ndarray:
    """(..., 2) integer [heading, speed] indices -> (..., 2) velocity in units of max_speed."""
    index = np.asarray(index).astype(int)
    angle = HEADING_ANGLES[index[..., 0] % HEADINGS]
    speed = SPEED_FRACTIONS[np.clip(index[..., 1], 0, SPEEDS - 1)]
    return np.stack([speed * np.cos(angle), speed * np.sin(angle)], axis=-1)


def stop_inside(velocity: np.ndarray, goal_distance: np.ndarray, radius: float) -> np.ndarray:
    """Zero the command of every robot within `radius` of its goal (the discrete space has no 'stop')."""
    return np.where((goal_distance < radius)[..., None], 0.0, velocity)


def discrete_command(index: np.ndarray, goal_distance: np.ndarray, radius: float) -> np.ndarray:
    """(E, N, 2) grid indices -> velocity in units of max_speed, stopped inside the goal tolerance."""
    return stop_inside(grid_velocity(index), goal_distance, radius)
