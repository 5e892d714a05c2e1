"""Wheel kinematics of the robots, vectorized numpy (no MuJoCo needed).

Mecanum robot (X configuration, 45 degree rollers), wheels ordered
``fl, fr, rl, rr`` (front-left, front-right, rear-left, rear-right) as the
actuators in ``models/mecanum/robot.xml``. Body frame: x forward, y left, z up;
wheel speeds in rad/s about the wheel axle (+y), positive drives the robot
forward. Seen from above, the rollers touching the floor lie along (1, -1) for
FL and RR and along (1, 1) for FR and RL, so

    w_fl = (vx - vy - (lx + ly) wz) / r
    w_fr = (vx + vy + (lx + ly) wz) / r
    w_rl = (vx + vy - (lx + ly) wz) / r
    w_rr = (vx - vy + (lx + ly) wz) / r

Differential drive (TurtleBot): wheels ordered ``left, right`` (left at +y).

``body_twist`` is the step before the Mecanum inverse kinematics: a world-frame velocity
command into the chassis frame plus the heading hold. The wheeled tier and the robot runner
(``fcca_mj.deploy.runner``) both call it, so the simulated robots obey what the real ones do;
it lives here, at the bottom of the package, so that the simulator need not import the runner.

Geometry has one source of truth, the MJCF: ``MecanumGeometry.from_model`` and
``DiffDriveGeometry.from_model`` read it from a compiled model (the wheeled tier
does this); ``MECANUM`` and ``TURTLEBOT`` are the same numbers as constants for
code that has no model at hand, and ``tests/test_models.py`` checks that they
equal what the MJCF says.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MECANUM_WHEELS = ("fl_wheel", "fr_wheel", "rl_wheel", "rr_wheel")
DIFF_DRIVE_WHEELS = ("left_wheel", "right_wheel")
YAW_HOLD_GAIN = 5.0  # robots hold heading 0: yaw-rate command = -gain * yaw [1/s]; both tiers use it
MAX_YAW_RATE_CMD = 2.0  # cap of the yaw-hold command [rad/s] (the planar tier limits the yaw torque instead)


@dataclass(frozen=True)
class MecanumGeometry:
    wheel_radius: float  # r [m]
    half_length: float  # lx: wheel-centre distance from the centre along x [m]
    half_width: float  # ly: wheel-centre distance from the centre along y [m]

    @property
    def lever(self) -> float:
        """lx + ly [m], the yaw-rate lever of a 45 degree Mecanum wheel."""
        return self.half_length + self.half_width

    @classmethod
    def from_model(cls, model, prefix: str = "") -> "MecanumGeometry":
        """Read r, lx, ly from a compiled MjModel (wheel bodies and their contact spheres)."""
        pos = np.array([model.body(prefix + w).pos for w in MECANUM_WHEELS])
        radius = np.array([model.geom(prefix + w).size[0] for w in MECANUM_WHEELS])
        if not np.allclose(np.abs(pos[:, :2]), np.abs(pos[0, :2]), atol=1e-9) or np.ptp(radius) > 1e-12:
            raise ValueError(f"Mecanum wheels of {prefix!r} are not symmetric: {pos[:, :2]}, radii {radius}")
        return cls(float(radius[0]), float(abs(pos[0, 0])), float(abs(pos[0, 1])))


@dataclass(frozen=True)
class DiffDriveGeometry:
    wheel_radius: float  # r [m]
    track: float  # distance between the wheel contact points [m]

    @classmethod
    def from_model(cls, model, prefix: str = "") -> "DiffDriveGeometry":
        pos = np.array([model.body(prefix + w).pos for w in DIFF_DRIVE_WHEELS])
        radius = np.array([model.geom(prefix + w).size[0] for w in DIFF_DRIVE_WHEELS])
        if np.ptp(radius) > 1e-12 or abs(pos[0, 1] + pos[1, 1]) > 1e-9 or pos[0, 1] <= 0:
            raise ValueError(f"differential-drive wheels of {prefix!r} are not symmetric (left at +y): {pos}")
        return cls(float(radius[0]), float(pos[0, 1] - pos[1, 1]))


# The numbers of models/mecanum/robot.xml and models/turtlebot/robot.xml.
MECANUM = MecanumGeometry(wheel_radius=0.04, half_length=0.085, half_width=0.105)
TURTLEBOT = DiffDriveGeometry(wheel_radius=0.035, track=0.23)


def mecanum_ik(vx, vy, wz, geom: MecanumGeometry = MECANUM) -> np.ndarray:
    """Body velocity (vx, vy [m/s], wz [rad/s]), broadcastable arrays -> wheel speeds (..., 4) [rad/s]."""
    vx, vy, wz = np.asarray(vx, float), np.asarray(vy, float), np.asarray(wz, float)
    lw = geom.lever * wz
    diff, summ = vx - vy, vx + vy
    out = np.stack(np.broadcast_arrays(diff - lw, summ + lw, summ - lw, diff + lw), axis=-1)
    out /= geom.wheel_radius
    return out


def mecanum_fk(wheels, geom: MecanumGeometry = MECANUM) -> np.ndarray:
    """Wheel speeds (..., 4) [rad/s] -> body velocity (..., 3) = (vx, vy, wz): least-squares inverse of mecanum_ik."""
    w = np.asarray(wheels, float)
    fl, fr, rl, rr = w[..., 0], w[..., 1], w[..., 2], w[..., 3]
    r = geom.wheel_radius
    vx = r / 4 * (fl + fr + rl + rr)
    vy = r / 4 * (-fl + fr + rl - rr)
    wz = r / (4 * geom.lever) * (-fl + fr - rl + rr)
    return np.stack([vx, vy, wz], axis=-1)


def diff_drive_ik(v, omega, geom: DiffDriveGeometry = TURTLEBOT) -> np.ndarray:
    """Unicycle command (v [m/s], omega [rad/s]) -> wheel speeds (..., 2) = (left, right) [rad/s]."""
    v, omega = np.asarray(v, float), np.asarray(omega, float)
    half = 0.5 * geom.track * omega
    out = np.stack(np.broadcast_arrays(v - half, v + half), axis=-1)
    out /= geom.wheel_radius
    return out


def diff_drive_fk(wheels, geom: DiffDriveGeometry = TURTLEBOT) -> np.ndarray:
    """Wheel speeds (..., 2) = (left, right) -> (..., 2) = (v, omega)."""
    w = np.asarray(wheels, float)
    r = geom.wheel_radius
    return np.stack([r * (w[..., 0] + w[..., 1]) / 2, r * (w[..., 1] - w[..., 0]) / geom.track], axis=-1)


def body_twist(cmd_world: np.ndarray, yaw: np.ndarray, yaw_gain: float = YAW_HOLD_GAIN,
               max_yaw_rate: float = MAX_YAW_RATE_CMD) -> np.ndarray:
    """World velocity commands (N, 2) and chassis yaws (N,) -> body twists (N, 3) = (vx, vy, wz).

    The same transform and yaw hold as `WheeledSim.step`: the policy commands world-frame
    velocities and the robots keep heading 0.
    """
    cmd = np.asarray(cmd_world, dtype=float)
    yaw = np.asarray(yaw, dtype=float)
    c, s = np.cos(yaw), np.sin(yaw)
    vx = c * cmd[..., 0] + s * cmd[..., 1]
    vy = -s * cmd[..., 0] + c * cmd[..., 1]
    wz = np.clip(-yaw_gain * yaw, -max_yaw_rate, max_yaw_rate)
    return np.stack([vx, vy, wz], axis=-1)
