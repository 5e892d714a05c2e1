"""What another simulator or a lab changes, one option each: every one changes what it should and nothing else."""

import numpy as np
import pytest

from fcca_mj.deploy.runner import ObsParams, build_inputs
from fcca_mj.sim import make_sim
from fcca_mj.task.fcca_task import FCCATask
from fcca_mj.task.scenario import ScenarioError, episode_seed, load_scenario, make_scenario


def _variant(name: str, **changes):
    return make_scenario({**load_scenario(name).model_dump(), **changes})


def _same_world(a, b, skip=()):
    for key in ("starts", "goals", "obstacle_start", "obstacle_end", "obstacle_speed"):
        if key not in skip:
            np.testing.assert_array_equal(getattr(a, key), getattr(b, key))


def _crossing(p0, p1, q0, q1) -> bool:
    """Do the segments p0-p1 and q0-q1 cross?"""
    cross = lambda o, a, b: (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])  # noqa: E731
    return cross(p0, p1, q0) * cross(p0, p1, q1) < 0 and cross(q0, q1, p0) * cross(q0, q1, p1) < 0


def test_arrival_stop_freezes_a_robot_inside_its_tolerance():
    cfg = load_scenario("open")

    def run(arrival_stop: bool):
        task = FCCATask(cfg, "planar", n_envs=1, arrival_stop=arrival_stop)
        task.set_curriculum("distance", level=0)  # the team starts on its goals
        task.reset([0], [episode_seed(0, 0)])
        task.step(np.zeros((1, 3, 2)))  # arrived
        for _ in range(20):  # then the policy drives away at full speed
            task.step(np.tile([1.0, 0.0], (1, 3, 1)))
        return np.linalg.norm(task.sim.robot_pos()[0] - task.goals[0], axis=-1), task.sim.robot_vel()[0]

    dist, vel = run(arrival_stop=True)
    assert dist.max() < 1e-6 and np.abs(vel).max() < 1e-6
    dist, _ = run(arrival_stop=False)
    assert dist.min() > 1.5  # about 2.2 m: half a second of acceleration, then 1.25 m/s


def test_index_goals_give_vertex_i_to_robot_i_and_paths_cross():
    nominal, index = load_scenario("open"), _variant("open", goal_assignment="index")
    a, b = nominal.sample(0), index.sample(0)
    _same_world(a, b, skip=("goals",))
    offsets = nominal.desired_offsets()
    np.testing.assert_allclose(b.goals - b.goals[0], offsets, atol=1e-12)  # robot i -> vertex i
    assert sorted(map(tuple, a.goals)) == sorted(map(tuple, b.goals))  # the same triangle
    pairs = [(i, j) for i in range(3) for j in range(i + 1, 3)]
    assert any(_crossing(b.starts[i], b.goals[i], b.starts[j], b.goals[j]) for i, j in pairs)
    assert not any(_crossing(a.starts[i], a.goals[i], a.starts[j], a.goals[j]) for i, j in pairs)


def test_large_obstacles_are_judged_on_their_drawn_size_while_the_actor_assumes_the_nominal_one():
    nominal, large = load_scenario("complex"), _variant("complex", obstacle_radius_range=(0.35, 0.40))
    a, b = nominal.sample(3), large.sample(3)
    _same_world(a, b)
    assert a.obstacle_radius is None and np.all((b.obstacle_radius >= 0.35) & (b.obstacle_radius <= 0.40))
    tasks = []
    for cfg in (nominal, large):
        task = FCCATask(cfg, "planar", n_envs=1)
        task.reset([0], [3])
        tasks.append(task)
    pos, opos = tasks[0].sim.robot_pos()[0], tasks[0].sim.obstacle_pos()[0]
    centre = np.linalg.norm(pos[:, None] - opos[None], axis=-1)
    for task, radius in zip(tasks, (np.full(7, 0.3), b.obstacle_radius)):
        expected = (centre - 0.3 - radius[None]).min(axis=1)
        np.testing.assert_allclose(task.last_obs.events.min_obstacle_distance[0], expected, atol=1e-12)
    # the deployed actor's observation keeps the radius its file was exported with
    s = tasks[1].sim
    seen = build_inputs(s.robot_pos(), s.robot_vel(), tasks[1].goals, s.obstacle_pos(), s.obstacle_vel(),
                        ObsParams.from_scenario(large))
    np.testing.assert_array_equal(seen["obstacles"], tasks[0].policy_obs()["obstacles"])
    with pytest.raises(ScenarioError, match="obstacle_radius_range"):
        _variant("complex", obstacle_radius_range=(0.4, 0.35))


def test_obstacles_that_stop_stay_at_their_destination():
    def run(motion: str, decisions: int = 450):
        cfg = _variant("simple", obstacle_motion=motion, time_limit=60.0)  # 3 moving obstacles
        ep = cfg.sample(episode_seed(0, 1))
        sim = make_sim(cfg, "planar", 1)
        sim.reset([0], [ep])
        for _ in range(decisions):
            sim.step(np.zeros((1, 3, 2)))
        return np.linalg.norm(sim.obstacle_pos()[0] - ep.obstacle_end, axis=-1), sim.obstacle_vel()[0], ep

    gap, vel, ep = run("stop")
    travel = np.linalg.norm(ep.obstacle_end - ep.obstacle_start, axis=-1) / ep.obstacle_speed
    assert travel.max() < 40.0  # every obstacle has had the time to arrive (45 s simulated)
    assert gap.max() < 0.7 and np.abs(vel).max() < 1e-3  # arrival radius 0.25 m plus braking
    gap, vel, _ = run("patrol")
    assert gap.max() > 1.0 and np.linalg.norm(vel, axis=-1).max() > 0.3  # patrolling ones turn back


def test_instant_velocity_follows_the_command_at_once():
    cmd = np.tile([1.0, -0.5], (1, 3, 1))

    def one_step(cfg):
        sim = make_sim(cfg, "planar", 1)
        sim.reset([0], [cfg.sample(0)])
        start = sim.robot_pos().copy()
        sim.step(cmd)
        return sim.robot_vel(), sim.robot_pos() - start

    vel, moved = one_step(_variant("open", instant_velocity=True))
    np.testing.assert_allclose(vel, cmd, atol=1e-9)
    np.testing.assert_allclose(moved, cmd * 0.1, atol=1e-9)
    vel, _ = one_step(load_scenario("open"))
    assert np.abs(vel).max() <= 0.25 + 1e-6  # acceleration limited: 2.5 m/s^2 per axis for 0.1 s
    with pytest.raises(ValueError, match="instant_velocity"):
        make_sim(_variant("open", instant_velocity=True), "wheeled", 1)
