"""The `wheeled` tier: velocity tracking, the wheel servo loop, reset, determinism, obstacles, blow-ups."""

import mujoco
import numpy as np
import pytest

from fcca_mj.sim import make_sim
from fcca_mj.sim.kinematics import MECANUM, mecanum_fk
from fcca_mj.sim.wheeled import (
    PHYSICS_HZ,
    WheeledSim,
    measure_step_response,
    measure_tracking,
    robot_prefix,
)
from fcca_mj.task.scenario import load_scenario


@pytest.fixture(scope="module")
def complex_cfg():
    return load_scenario("complex")


@pytest.fixture(scope="module")
def sim2(complex_cfg):
    return WheeledSim(complex_cfg, 2)


# ---------------------------------------------------------------- tracking

BODY_COMMANDS = {
    "forward": (0.8, 0.0, 0.0),
    "backward": (-0.5, 0.0, 0.0),
    "sideways": (0.0, 0.8, 0.0),
    "diagonal": (0.6, -0.6, 0.0),
    "turning": (0.0, 0.0, 1.5),
    "forward+turning": (0.5, 0.0, 0.5),
}


def test_body_velocity_tracking_within_5_percent():
    cmds = np.array(list(BODY_COMMANDS.values()))
    got = measure_tracking(cmds, settle=1.5, window=1.0)
    for name, c, g in zip(BODY_COMMANDS, cmds, got):
        scale = np.abs(c).max()
        for axis in range(3):
            if c[axis] != 0:
                assert g[axis] == pytest.approx(c[axis], rel=0.05), (name, c, g)
            else:  # no drift on the uncommanded axes (relative to the command's size)
                lim = 0.05 * (scale if axis < 2 else scale / MECANUM.lever)
                assert abs(g[axis]) < lim, (name, c, g)


def test_world_velocity_command_through_sim_api():
    """The Sim API (world frame + yaw hold) reaches the commanded world velocity; heading stays 0."""
    cfg = load_scenario("open")
    sim = make_sim(cfg, "wheeled", n_envs=3)
    sim.reset(range(3), [cfg.sample(0)] * 3)
    cmd = np.zeros((3, cfg.n_robots, 2))
    cmd[0, :, 0] = 1.0  # +x
    cmd[1, :, 1] = -0.7  # -y
    cmd[2, :] = [0.6, 0.6]  # diagonal
    for _ in range(15):
        sim.step(cmd)
    p0 = sim.robot_pos().copy()
    vel = []
    for _ in range(10):
        sim.step(cmd)
        vel.append(sim.robot_vel())
    mean_v = (sim.robot_pos() - p0) / (10 * cfg.dt)
    np.testing.assert_allclose(mean_v, cmd, atol=0.05 * 1.0)
    np.testing.assert_allclose(np.mean(vel, axis=0), cmd, atol=0.05)
    assert np.abs(sim.robot_yaw()).max() < 0.02
    assert not sim.unstable().any()
    m = sim.extra_metrics()
    assert set(m) == {"wheel_tracking_error", "torque_saturation"}
    assert (m["wheel_tracking_error"] >= 0).all() and (m["wheel_tracking_error"] < 0.05).all()
    assert ((0 <= m["torque_saturation"]) & (m["torque_saturation"] <= 1)).all()


def test_yaw_hold_recovers_heading():
    cfg = load_scenario("open")
    sim = WheeledSim(cfg, 1, record_metrics=False)
    sim.reset([0], [cfg.sample(0)])
    body = np.zeros((1, cfg.n_robots, 3))
    body[..., 2] = 1.0
    for _ in range(4):  # turn ~0.4 rad without yaw hold
        sim.step_body(body)
    assert np.abs(sim.robot_yaw()).min() > 0.25
    for _ in range(20):  # then hold position: yaw hold brings heading back to 0
        sim.step(np.zeros((1, cfg.n_robots, 2)))
    assert np.abs(sim.robot_yaw()).max() < 0.02


# ---------------------------------------------------------------- the wheel servo loop


@pytest.mark.parametrize("target,lifted", [(30.0, True), (60.0, True), (2.0, False), (6.25, False),
                                           ([-6.25, 6.25, 6.25, -6.25], False)],
                         ids=["bench-30", "bench-60", "ground-2", "ground-6.25", "ground-sideways-6.25"])
def test_wheel_speed_step_response(target, lifted):
    r = measure_step_response(target, lifted=lifted)
    assert (r["t95"] <= 0.100 + 1e-9).all(), r["t95"]
    assert (r["overshoot"] < 0.20).all(), r["overshoot"]
    assert np.allclose(r["final"], 1.0, atol=0.02), r["final"]


def test_wheel_servo_is_inside_mj_step():
    """The servo runs in C: every robot actuator is a velocity servo with a torque limit, timestep 1/240."""
    sim = WheeledSim(load_scenario("open"), 1)
    m = sim.model
    assert m.opt.timestep == pytest.approx(1 / PHYSICS_HZ) and sim.substeps == 24
    for a in sim._r_act.ravel():
        assert m.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_AFFINE
        assert m.actuator_gainprm[a, 0] == pytest.approx(-m.actuator_biasprm[a, 2])  # velocity servo
        assert m.actuator_forcelimited[a] and m.actuator_forcerange[a, 1] > 0


# ---------------------------------------------------------------- reset, determinism, obstacles


def test_reset_places_robots_and_obstacles_at_rest(sim2, complex_cfg):
    eps = [complex_cfg.sample(3), complex_cfg.sample(4)]
    sim2.reset([1, 0], eps[::-1])  # unsorted ids are fine
    for i, ep in enumerate(eps):
        np.testing.assert_allclose(sim2.robot_pos()[i], ep.starts, atol=1e-12)
        np.testing.assert_allclose(sim2.obstacle_pos()[i], ep.obstacle_start, atol=1e-12)
        np.testing.assert_allclose(sim2.robot_yaw()[i], 0.0, atol=1e-6)
        d = ep.obstacle_end - ep.obstacle_start
        moving = ep.obstacle_moving
        yaw_err = np.angle(np.exp(1j * (sim2.obstacle_yaw()[i] - np.arctan2(d[:, 1], d[:, 0]))))
        assert np.abs(yaw_err[moving]).max() < 1e-3
    assert np.abs(sim2.robot_vel()).max() == 0 and np.abs(sim2.obstacle_vel()).max() == 0
    z0 = sim2.qpos[:, sim2._free_pos[2::3]].copy()
    # at rest on the floor: standing still for 0.5 s moves nothing (no drop, no bounce)
    sim2.driver.speed[:] = 0.0  # hold the obstacles too
    for _ in range(5):
        sim2.step(np.zeros((2, complex_cfg.n_robots, 2)))
    z1 = sim2.qpos[:, sim2._free_pos[2::3]]
    assert np.abs(z1 - z0).max() < 2e-4
    np.testing.assert_allclose(sim2.robot_pos()[0], eps[0].starts, atol=1e-3)
    assert np.abs(sim2.robot_vel()).max() < 1e-3


def test_same_episode_same_trajectory(sim2, complex_cfg):
    ep = complex_cfg.sample(11)
    rng = np.random.default_rng(5)
    cmds = rng.uniform(-1, 1, size=(15, 1, complex_cfg.n_robots, 2)).repeat(2, axis=1)

    def run():
        sim2.reset([0, 1], [ep, ep])
        traj = []
        for c in cmds:
            sim2.step(c)
            traj.append(np.concatenate([sim2.robot_pos(), sim2.obstacle_pos()], axis=1))
        return np.array(traj)

    a, b = run(), run()
    np.testing.assert_array_equal(a[:, 0], a[:, 1])  # two envs, same episode: bit-identical
    np.testing.assert_array_equal(a, b)  # reset and replay: bit-identical
    assert np.abs(a[-1, 0] - a[0, 0]).max() > 0.1  # and something did move


def test_obstacles_patrol_toward_their_end(sim2, complex_cfg):
    ep = complex_cfg.sample(7)
    sim2.reset([0, 1], [ep, ep])
    start = sim2.obstacle_pos()[0].copy()
    d0 = np.linalg.norm(ep.obstacle_end - start, axis=1)
    t = 2.0
    for _ in range(int(t / complex_cfg.dt)):
        sim2.step(np.zeros((2, complex_cfg.n_robots, 2)))
    pos = sim2.obstacle_pos()[0]
    d1 = np.linalg.norm(ep.obstacle_end - pos, axis=1)
    moving = ep.obstacle_moving
    # moving obstacles closed in on their end point at a good fraction of their cruise speed
    expect = np.minimum(0.6 * ep.obstacle_speed * t, d0 - 0.3)
    assert ((d0 - d1)[moving] > expect[moving]).all(), (d0 - d1, expect)
    # those still far from their end cruise at their speed
    cruising = moving & (d0 > ep.obstacle_speed * t + 1.0)
    assert cruising.sum() >= 2
    speed = np.linalg.norm(sim2.obstacle_vel()[0], axis=1)
    np.testing.assert_allclose(speed[cruising], ep.obstacle_speed[cruising], rtol=0.1)
    # static ones stayed put
    assert np.abs(pos[~moving] - start[~moving]).max() < 5e-3
    assert not sim2.unstable().any()


# ---------------------------------------------------------------- blow-ups


@pytest.mark.parametrize("poison", [np.nan, 1e9], ids=["nan", "huge"])
def test_corrupted_state_is_flagged_and_contained(sim2, complex_cfg, poison):
    ep = complex_cfg.sample(2)
    sim2.reset([0, 1], [ep, ep])
    cmd = np.full((2, complex_cfg.n_robots, 2), 0.3)
    sim2.step(cmd)
    before = sim2.robot_pos()[0].copy()
    dof = sim2.model.jnt_dofadr[sim2.model.joint(robot_prefix(1) + "fl_wheel").id]
    sim2.qvel[0, dof] = poison
    for _ in range(3):
        sim2.step(cmd)
    flags = sim2.unstable()
    assert flags[0] and not flags[1]
    for get in (sim2.robot_pos, sim2.robot_vel, sim2.robot_yaw, sim2.obstacle_pos, sim2.obstacle_vel):
        assert np.isfinite(get()).all(), get.__name__
    np.testing.assert_allclose(sim2.robot_pos()[0], before, atol=0.05)  # frozen at its last finite state
    assert np.isfinite(sim2.extra_metrics()["wheel_tracking_error"]).all()
    d = sim2.data(0)
    assert np.isfinite(d.qpos).all()
    # the healthy env kept going; a reset clears the flag
    sim2.reset([0], [ep])
    assert not sim2.unstable().any()
    sim2.step(cmd)
    assert not sim2.unstable().any()


def test_data_materializes_one_env(sim2, complex_cfg):
    ep = complex_cfg.sample(1)
    sim2.reset([0, 1], [ep, complex_cfg.sample(2)])
    sim2.step(np.zeros((2, complex_cfg.n_robots, 2)))
    d = sim2.data(1)
    assert isinstance(d, mujoco.MjData)
    np.testing.assert_array_equal(d.qpos, sim2.qpos[1])
    body = sim2.model.body(robot_prefix(0) + "chassis").id
    np.testing.assert_allclose(d.xpos[body, :2], sim2.robot_pos()[1, 0], atol=1e-9)


def test_measured_wheel_speeds_match_fk():
    cfg = load_scenario("open")
    sim = WheeledSim(cfg, 1)
    sim.reset([0], [cfg.sample(0)])
    body = np.zeros((1, cfg.n_robots, 3))
    body[..., :] = [0.4, -0.2, 0.3]
    for _ in range(15):
        sim.step_body(body)
    np.testing.assert_allclose(mecanum_fk(sim.robot_wheel_speed(), sim.mecanum), body, atol=0.02)
