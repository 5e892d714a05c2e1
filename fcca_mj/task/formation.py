"""Normalized-Laplacian formation error (docs/scenario.md).

Edge weights w_ij = ||p_i - p_j||^2, L = D - A, L_hat = D^-1/2 L D^-1/2 and
f = ||L_hat - L_hat_des||_F^2. Normalizing by the degrees makes f invariant to
the formation's scale, rotation and position. All functions take any leading
batch axes: positions are (..., N, 2).
"""

from __future__ import annotations

import numpy as np

_EPS = 1e-12


def normalized_laplacian(pos: np.ndarray) -> np.ndarray:
    """L_hat for positions (..., N, 2) -> (..., N, N).

    A robot whose degree is zero (all robots on one point) gets a zero row and
    column instead of a division by zero, so f stays finite.
    """
    diff = pos[..., :, None, :] - pos[..., None, :, :]
    w = np.einsum("...ijk,...ijk->...ij", diff, diff)
    deg = w.sum(axis=-1)
    inv_sqrt = np.where(deg > _EPS, 1.0 / np.sqrt(np.maximum(deg, _EPS)), 0.0)
    n = pos.shape[-2]
    laplacian = deg[..., :, None] * np.eye(n) - w
    return inv_sqrt[..., :, None] * laplacian * inv_sqrt[..., None, :]


def formation_error(pos: np.ndarray, desired_laplacian: np.ndarray) -> np.ndarray:
    """f = ||L_hat(pos) - L_hat_des||_F^2 for positions (..., N, 2) -> (...)."""
    d = normalized_laplacian(pos) - desired_laplacian
    return np.einsum("...ij,...ij->...", d, d)


def desired_laplacian(offsets: np.ndarray) -> np.ndarray:
    """L_hat of the target shape given by its vertices (N, 2)."""
    return normalized_laplacian(np.asarray(offsets, dtype=float))


def assign_goals(starts: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """Reorder goals (N, 2) so that the robots' straight paths from starts (N, 2) do not cross.

    Both point sets are sorted along the normal of the travel direction and matched in that
    order (robot i gets the i-th goal from the same side). Episodes are drawn this way
    (`scenario.sample_episode`) and the robot runner assigns its goals the same way: a policy
    trained on non-crossing assignments has never learned to untangle crossing ones.
    """
    starts, goals = np.asarray(starts, dtype=float), np.asarray(goals, dtype=float)
    travel = goals.mean(axis=0) - starts.mean(axis=0)
    normal = np.array([-travel[1], travel[0]])
    out = np.empty_like(goals)
    out[np.argsort(starts @ normal)] = goals[np.argsort(goals @ normal)]
    return out
