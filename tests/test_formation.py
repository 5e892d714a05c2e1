import numpy as np

from fcca_mj.task.formation import desired_laplacian, formation_error
from fcca_mj.task.scenario import load_scenario

TRI = load_scenario("complex").desired_offsets()
L_DES = desired_laplacian(TRI)


def _rot(a):
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


def test_zero_for_the_triangle_at_any_pose_and_scale():
    rng = np.random.default_rng(0)
    for _ in range(50):
        pts = rng.uniform(0.1, 5) * TRI @ _rot(rng.uniform(0, 2 * np.pi)).T + rng.uniform(-8, 8, 2)
        assert formation_error(pts, L_DES) < 1e-12


def test_straight_line_hand_computed():
    # w12 = 1, w13 = 4, w23 = 1; D = diag(5, 2, 5); off-diagonal of L_hat: -1/sqrt(10), -4/5, -1/sqrt(10)
    # equilateral: every off-diagonal entry -1/2, so f = 4 (1/sqrt(10) - 1/2)^2 + 2 (4/5 - 1/2)^2
    line = np.array([[0.0, 0.0], [0.0, 1.0], [0.0, 2.0]])
    expected = 4 * (1 / np.sqrt(10) - 0.5) ** 2 + 2 * (0.8 - 0.5) ** 2
    assert abs(formation_error(line, L_DES) - expected) < 1e-12
    assert abs(expected - 0.3150889) < 1e-6


def test_coincident_robots_are_finite_and_symmetric():
    two_same = np.array([[1.0, 1.0], [1.0, 1.0], [3.0, 0.0]])
    f = formation_error(two_same, L_DES)
    assert np.isfinite(f)
    perm = two_same[[2, 0, 1]]
    assert abs(formation_error(perm, desired_laplacian(TRI[[2, 0, 1]])) - f) < 1e-12
    assert np.isfinite(formation_error(np.zeros((3, 2)), L_DES))


def test_batched_shapes():
    pts = np.random.default_rng(1).normal(size=(4, 5, 3, 2))
    assert formation_error(pts, L_DES).shape == (4, 5)
