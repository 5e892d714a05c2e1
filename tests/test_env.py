import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test

from fcca_mj.task.env import FCCAEnv, FCCAParallelEnv, FCCAVecEnv
from fcca_mj.task.fcca_task import FCCATask
from fcca_mj.task.scenario import load_scenario


def test_gymnasium_check_env():
    env = gym.make("fcca_mj/FCCA-v0", scenario="complex")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env.unwrapped)


def test_pettingzoo_parallel_api():
    parallel_api_test(FCCAParallelEnv("complex"), num_cycles=300)


def test_vecenv_shapes_and_time_limit_truncation():
    cfg = load_scenario("open", time_limit=2.0)  # 20 decisions
    vec = FCCAVecEnv(cfg, n_envs=2, seed=0)
    obs = vec.reset()
    assert vec.num_envs == 6 and obs["agent"].shape[0] == 6 and obs["state"].shape[0] == 6
    for t in range(20):
        obs, rew, done, infos = vec.step(np.zeros((6, 2)))  # standing still: never arrives
    assert done.all()
    for info in infos:
        assert info["TimeLimit.truncated"] is True
        assert set(info["terminal_observation"]) == set(obs)
    # the terminal observation is the final state (time fraction 1), the returned one the fresh episode (0)
    t_index = 6 * cfg.n_robots  # open: no obstacles, the time fraction follows the robots' block
    assert infos[0]["terminal_observation"]["state"][t_index] == pytest.approx(1.0)
    assert obs["state"][0][t_index] == 0.0
    assert len(vec.finished) == 2 and all(m.timeout for m in vec.finished)


def test_success_terminates_not_truncates():
    cfg = load_scenario("open")
    task = FCCATask(cfg, n_envs=1, seed=0)
    task.reset(seeds=[0])
    from fcca_mj.baselines.scripted import ScriptedController

    ctl = ScriptedController()
    for _ in range(cfg.n_steps):
        _, _, term, trunc, info = task.step(ctl.act(task.last_obs))
        if term[0] or trunc[0]:
            break
    assert term[0] and not trunc[0] and info[0]["success"]
    m = task.episode_metrics(0, True, False)
    assert m.success and m.time_s is not None and 5.0 < m.time_s < 30.0


def test_bad_actions_are_cleaned_never_nan():
    env = FCCAEnv("complex")
    obs, _ = env.reset(seed=0)
    bad = np.array([[np.nan, 0.5], [np.inf, -np.inf], [5.0, -7.0]], dtype=np.float32)
    for _ in range(5):
        obs, r, term, trunc, info = env.step(bad)
        assert info["invalid_actions"] == 3
        assert all(np.isfinite(v).all() for v in obs.values()) and np.isfinite(r)
    # clipped to the unit disc: the third robot moves at most at max_speed
    speed = np.linalg.norm(env.task.sim.robot_vel()[0], axis=-1)
    assert speed.max() <= env.cfg.max_speed * 1.01


def test_clean_actions_caps_the_norm():
    task = FCCATask(load_scenario("open"), n_envs=1)
    cmd, invalid = task.clean_actions(np.array([[[1.0, 1.0], [0.3, 0.4], [-2.0, 0.0]]]))
    np.testing.assert_allclose(np.linalg.norm(cmd[0], axis=-1), [1.25, 0.625, 1.25])
    assert invalid[0] == 0


def test_physics_blowup_ends_the_episode_with_a_flag():
    task = FCCATask(load_scenario("complex"), n_envs=2, seed=0)
    task.reset(seeds=[0, 1])
    task.sim.qvel[1, 0] = 1e9  # corrupt env 1
    _, _, term, _, info = task.step(np.zeros((2, 3, 2)))
    assert term[1] and info[1]["unstable"] and not info[0]["unstable"]
    obs = task.policy_obs()
    assert all(np.isfinite(v).all() for v in obs.values())
    assert task.episode_metrics(1, True, False).unstable


def test_same_seed_same_episode():
    def run(seed):
        task = FCCATask(load_scenario("complex"), n_envs=1)
        task.reset(seeds=[seed])
        rng = np.random.default_rng(3)
        for _ in range(40):
            task.step(rng.uniform(-1, 1, (1, 3, 2)))
        return task.sim.robot_pos().copy(), task.sim.obstacle_pos().copy()

    a, b, c = run(11), run(11), run(12)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.allclose(a[1], c[1])


def test_reward_components_and_team_mix():
    seen = {}

    def reward(obs):
        seen["shape"] = obs.agent.goal.shape
        r = np.arange(3, dtype=float)
        return r, {"idx": r}

    task = FCCATask(load_scenario("open"), n_envs=2, reward_fn=reward, team_reward=0.5)
    task.reset(seeds=[0, 1])
    rewards, comps, *_ = task.step(np.zeros((2, 3, 2)))
    assert seen["shape"] == (3, 2)
    np.testing.assert_allclose(rewards[0], 0.5 * np.arange(3) + 0.5 * 1.0)
    np.testing.assert_allclose(comps["idx"][1], np.arange(3))


def test_reward_cannot_write_into_observations():
    def writer(obs):
        obs.agent.goal_distance[:] = 0.0
        return np.zeros(3), {}

    from fcca_mj.task.fcca_task import RewardFailure

    task = FCCATask(load_scenario("open"), n_envs=1, reward_fn=writer)
    task.reset(seeds=[0])
    with pytest.raises(RewardFailure, match="read-only"):
        task.step(np.zeros((1, 3, 2)))


def test_hazard_and_collision_judged_on_scenario_radii():
    cfg = load_scenario("complex")
    task = FCCATask(cfg, n_envs=1)
    task.reset(seeds=[0])
    # park obstacle 0 so that its surface is 0.1 m from robot 0's footprint: a hazard, not a collision
    robot = task.sim.robot_pos()[0, 0]
    q = task.sim.qpos[0]
    j = task.sim._obstacle[0]
    q[j], q[j + 1] = robot[0] + 0.3 + 0.3 + 0.1, robot[1]
    task.sim.driver.speed[0, 0] = 0.0
    _, _, term, _, _ = task.step(np.zeros((1, 3, 2)))
    ev = task.last_obs.events
    assert ev.hazard[0, 0] and not ev.collision[0, 0] and not term[0]
    assert abs(ev.min_obstacle_distance[0, 0] - 0.1) < 1e-6
    q[j] = robot[0] + 0.5  # now the footprints overlap
    _, _, term, _, _ = task.step(np.zeros((1, 3, 2)))
    assert task.last_obs.events.collision[0, 0] and term[0]
    m = task.episode_metrics(0, True, False)
    assert m.collision and m.obstacle_collision and not m.success and m.hazard_incidents == 1


def test_per_agent_rewards_match_the_per_env_path():
    from fcca_mj.design.reward_api import load_reward

    fn = load_reward("rewards/human")
    assert fn.per_agent
    out = []
    for per_agent in (True, False):
        fn.per_agent = per_agent
        task = FCCATask(load_scenario("complex"), n_envs=3, reward_fn=fn, seed=0, team_reward=0.5)
        task.reset(seeds=[0, 1, 2])
        rng = np.random.default_rng(0)
        out.append([task.step(rng.uniform(-1, 1, (3, 3, 2)))[:2] for _ in range(30)])
    for (ra, ca), (rb, cb) in zip(*out):
        np.testing.assert_allclose(ra, rb)
        for k in ca:
            np.testing.assert_allclose(ca[k], cb[k])


def test_obstacles_can_avoid_each_other_with_orca():
    """Two obstacles driven head-on: plain patrol collides, obstacle_orca keeps them apart."""
    from fcca_mj.task.scenario import Episode

    def min_gap(orca: bool) -> float:
        cfg = load_scenario("simple", n_obstacles=2, obstacle_orca=orca)
        task = FCCATask(cfg, n_envs=1)
        ep = cfg.sample(0)
        ep = Episode(seed=0, starts=ep.starts, goals=ep.goals, obstacle_start=np.array([[-4.0, 2.0], [4.0, 2.0]]),
                     obstacle_end=np.array([[4.0, 2.0], [-4.0, 2.0]]), obstacle_speed=np.array([1.0, 1.0]))
        task.sim.reset([0], [ep])
        gaps = []
        for _ in range(80):
            task.sim.step(np.zeros((1, 3, 2)))
            o = task.sim.obstacle_pos()[0]
            gaps.append(np.linalg.norm(o[0] - o[1]) - 2 * cfg.obstacle_radius)
        return min(gaps)

    assert min_gap(False) < 0
    assert min_gap(True) > 0


def test_leaving_the_arena_is_a_collision():
    task = FCCATask(load_scenario("open"), n_envs=1)
    task.reset(seeds=[0])
    task.sim.qpos[0, task.sim._robot[0]] = -10.2  # robot 0 just outside the left boundary
    _, _, term, _, info = task.step(np.zeros((1, 3, 2)))
    ev = task.last_obs.events
    assert term[0] and info[0]["out_of_bounds"] and ev.collision[0, 0] and not ev.collision[0, 1]
    m = task.episode_metrics(0, True, False)
    assert m.out_of_bounds and m.collision and not m.success


def test_discrete_actions_move_at_the_grid_speed_and_stop_inside_the_goal_tolerance():
    from fcca_mj.task.actions import HEADINGS, SPEEDS, grid_velocity

    v = grid_velocity(np.array([[0, SPEEDS - 1], [HEADINGS // 2, 0], [3, 2]]))  # 0, 180 and 60 degrees
    np.testing.assert_allclose(v, [[1.0, 0.0], [-0.2, 0.0], [0.3, 0.6 * np.sqrt(3) / 2]], atol=1e-12)
    vec = FCCAVecEnv("open", n_envs=2, seed=0, action_kind="discrete")
    assert vec.action_space.nvec.tolist() == [HEADINGS, SPEEDS]
    vec.reset()
    start = vec.task.sim.robot_pos().copy()
    east_slow = np.tile([0, 0], (vec.num_envs, 1))  # heading 0 (+x), the slowest speed 0.25 m/s
    for _ in range(10):
        vec.step(east_slow)
    moved = vec.task.sim.robot_pos() - start
    assert (moved[..., 0] > 0.15).all() and (np.abs(moved[..., 1]) < 0.05).all()  # ~0.25 m/s for 1 s
    # a robot inside its goal tolerance stops whatever it is told
    vec.task.sim.reset([0], [vec.task.episodes[0]])
    pos = vec.task.sim.robot_pos()[0]
    vec.task.last_obs.agent.goal_distance.flags.writeable = True
    vec.task.last_obs.agent.goal_distance[0] = [0.1, 5.0, 5.0]
    vec.step(np.tile([0, SPEEDS - 1], (vec.num_envs, 1)))
    after = vec.task.sim.robot_pos()[0]
    assert np.linalg.norm(after[0] - pos[0]) < 1e-4 < 5e-3 < np.linalg.norm(after[1] - pos[1])  # accel-limited


def test_reach_and_stay_episodes_go_on_after_success_and_the_start_curriculum_eases_them():
    from fcca_mj.task.scenario import with_start_fraction

    cfg = load_scenario("open")
    ep = cfg.sample(3)
    half = with_start_fraction(ep, 0.5)
    np.testing.assert_allclose(half.starts, (ep.starts + ep.goals) / 2)
    assert with_start_fraction(ep, 1.0) is ep
    stay = FCCATask(cfg, n_envs=2, seed=0, end_on_success=False)
    stay.set_curriculum("distance")  # level 0: the team starts on its goals
    stay.reset()
    assert stay.level == 0 and stay.levels == 10
    for _ in range(3):
        _, comps, term, trunc, infos = stay.step(np.zeros((2, cfg.n_robots, 2)))
        assert all(i["success"] for i in infos) and not term.any() and not trunc.any()
    assert stay.episode_metrics(0, False, False).success
    ends = FCCATask(cfg, n_envs=2, seed=0)  # the default: success is the last step
    ends.set_curriculum("distance")
    ends.reset()
    _, _, term, _, _ = ends.step(np.zeros((2, cfg.n_robots, 2)))
    assert term.all()
    stay.set_curriculum("distance", level=10)  # the last level is the scenario itself
    stay.reset()
    first = stay.episodes[0]
    np.testing.assert_allclose(first.starts, cfg.sample(first.seed).starts)
