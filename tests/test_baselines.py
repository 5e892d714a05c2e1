"""ORCA-F (pyrvo) and APF baselines: action contract, solvability, the safety margin, the pyrvo path."""

import dataclasses

import numpy as np
import pyrvo
import pytest

from fcca_mj.baselines import make_controller
from fcca_mj.baselines.apf import APFController
from fcca_mj.baselines.orca import OrcaFController
from fcca_mj.rl.evaluate import controller_actor, run_episodes
from fcca_mj.task.fcca_task import FCCATask
from fcca_mj.task.metrics import aggregate
from fcca_mj.task.observe import sample_reward_obs
from fcca_mj.task.scenario import load_scenario

CONTROLLERS = {"orca-f": lambda: OrcaFController(safety_margin=0.1), "apf": APFController}


def _check_actions(a, shape):
    assert a.shape == shape
    assert np.isfinite(a).all()
    assert (np.linalg.norm(a, axis=-1) <= 1.0 + 1e-9).all()


@pytest.mark.parametrize("name", CONTROLLERS)
def test_actions_on_task_observations(name):
    ctl = CONTROLLERS[name]()
    task = FCCATask(load_scenario("complex"), "planar", n_envs=4, seed=3)
    task.reset()
    for _ in range(30):
        a = ctl.act(task.last_obs)
        _check_actions(a, (4, 3, 2))
        _, _, term, trunc, _ = task.step(a)
        done = np.flatnonzero(term | trunc)
        if len(done):
            task.reset(done.tolist())


@pytest.mark.parametrize("name", CONTROLLERS)
def test_actions_on_one_env_observation(name):
    """A single env's RewardObs (leading axis N), e.g. the prompt's sample, also works."""
    obs = sample_reward_obs(n_agents=3, seed=1)
    _check_actions(CONTROLLERS[name]().act(obs), (3, 2))


def test_make_controller_and_label():
    ctl = make_controller("orca-f", safety_margin=0.05)
    assert ctl.name == "orca-f" and ctl.label == "orca-f(margin=0.05)"
    assert make_controller("apf").name == "apf"
    with pytest.raises(ValueError):
        OrcaFController(safety_margin=-0.1)


@pytest.mark.parametrize("name", CONTROLLERS)
def test_open_scenario_is_solved(name):
    per_seed = run_episodes(load_scenario("open"), "planar", controller_actor(CONTROLLERS[name]()), [0], 20,
                            n_envs=20, progress=False)
    m = aggregate(per_seed[0])
    assert m["success_rate"] >= 0.95
    assert m["collision_rate"] == 0


def test_safety_margin_reduces_collisions_on_complex():
    """Measured (planar, seed 1, these 40 episodes): margin 0 -> 5 collisions, margin 0.1 -> 0."""
    cfg = load_scenario("complex")
    counts = {}
    for margin in (0.0, 0.1):
        per_seed = run_episodes(cfg, "planar", controller_actor(OrcaFController(safety_margin=margin)), [1], 40,
                                n_envs=20, progress=False)
        counts[margin] = sum(e.collision for e in per_seed[1])
    assert counts[0.1] < counts[0.0], counts
    assert counts[0.1] <= 1, counts


# -- the pyrvo path, one robot against one head-on obstacle -------------------------------------------------

def _head_on_obs(obstacle=True, v_robot=(1.25, 0.0), p_obs=(2.5, 0.0), v_obs=(-1.0, 0.0)):
    """One env, 3 robots; robot 0 at the origin heading for (6, 0), an obstacle coming straight at it.

    The teammates sit 7+ m behind, exactly where the goal triangle wants them (no consensus pull), so
    they are out of ORCA's neighbour range.
    """
    obs = sample_reward_obs(n_agents=3, seed=0)
    n, k = 3, obs.obstacles.mask.shape[1]
    mates = np.array([[[-5.0, -5.0], [-5.0, 5.0]], [[5.0, 5.0], [0.0, 10.0]], [[5.0, -5.0], [0.0, -10.0]]])
    goal = np.array([[6.0, 0.0], [6.0, 0.0], [6.0, 0.0]])
    pos = np.zeros((n, k, 2))
    vel = np.zeros((n, k, 2))
    mask = np.zeros((n, k), dtype=bool)
    pos[:] = (30.0, 30.0)
    if obstacle:
        pos[0, 0], vel[0, 0], mask[0, 0] = p_obs, v_obs, True
    v = np.tile(np.asarray(v_robot, dtype=float), (n, 1))
    return dataclasses.replace(
        obs,
        agent=dataclasses.replace(obs.agent, goal=goal, goal_distance=np.linalg.norm(goal, axis=1), velocity=v,
                                  speed=np.linalg.norm(v, axis=1)),
        formation=dataclasses.replace(obs.formation, teammates=mates, desired=mates.copy()),
        obstacles=dataclasses.replace(obs.obstacles, position=pos, velocity=vel, mask=mask,
                                      distance=np.linalg.norm(pos, axis=-1) - 0.6),
        previous=dataclasses.replace(obs.previous, velocity=v.copy()),
        max_speed=1.25, dt=0.1,
    )


def test_head_on_obstacle_is_avoided_through_pyrvo():
    ctl = OrcaFController(safety_margin=0.1)
    free = ctl.act(_head_on_obs(obstacle=False))[0]
    np.testing.assert_allclose(free, [1.0, 0.0], atol=1e-5)  # no neighbour: straight to the goal at full speed
    passes = ctl.passes
    a = ctl.act(_head_on_obs())[0]
    assert ctl.passes == passes + 2  # the plain RVO2 step and the full-responsibility step both ran
    angle = np.degrees(abs(np.arctan2(a[1], a[0])))
    assert angle > 10.0 or np.linalg.norm(a) < 0.5, a  # it swerves (or brakes hard), it does not hold course


def _min_distance(p, w, horizon):
    """Smallest distance from the robot to an obstacle at relative position p moving at -w, over [0, horizon]."""
    t = np.clip(np.dot(p, w) / max(np.dot(w, w), 1e-12), 0.0, horizon)
    return np.linalg.norm(p - w * t)


@pytest.mark.parametrize("p_obs, v_obs", [((2.5, 0.0), (-1.0, 0.0)), ((2.0, 0.3), (-0.8, 0.2)),
                                          ((1.5, -1.5), (0.0, 1.0)), ((3.0, 0.0), (0.0, 0.0))])
def test_full_responsibility_leaves_the_velocity_obstacle(p_obs, v_obs):
    """Against an obstacle that keeps its velocity, the chosen velocity is collision-free for tau (responsibility
    1), whereas RVO2's reciprocal half (responsibility 0.5, ORCA as shipped) still leads into the obstacle."""
    margin, tau = 0.1, 2.0
    r = 0.3 + 0.3 + margin
    obs = _head_on_obs(p_obs=p_obs, v_obs=v_obs)
    p, vb = np.asarray(p_obs), np.asarray(v_obs)
    full = OrcaFController(safety_margin=margin, time_horizon=tau).act(obs)[0] * 1.25
    half = OrcaFController(safety_margin=margin, time_horizon=tau, obstacle_responsibility=0.5).act(obs)[0] * 1.25
    assert _min_distance(p, full - vb, tau) >= r - 2e-3
    if _min_distance(p, np.array([1.25, 0.0]) - vb, tau) < r:  # the straight course would collide
        assert _min_distance(p, half - vb, tau) < r - 0.01


def test_reciprocal_share_is_plain_rvo2():
    """With responsibility 0.5 the controller is exactly one RVO2 agent with its neighbours (ORCA as shipped)."""
    obs = _head_on_obs(p_obs=(2.0, 0.3), v_obs=(-0.8, 0.2))
    got = OrcaFController(safety_margin=0.1, obstacle_responsibility=0.5).act(obs)[0] * 1.25
    sim = pyrvo.RVOSimulator()
    sim.set_time_step(0.1)
    robot = sim.add_agent((0.0, 0.0), 6.0, 10, 2.0, 2.0, 0.4, 1.25, (1.25, 0.0))
    sim.add_agent((2.0, 0.3), 6.0, 0, 2.0, 2.0, 0.3, 0.0, (-0.8, 0.2))
    sim.set_agent_pref_velocity(robot, (1.25, 0.0))
    sim.do_step()
    np.testing.assert_allclose(got, sim.get_agent_velocity(robot).to_tuple(), atol=1e-5)


def test_teammate_velocity_estimate():
    """Teammates' velocities come from the robot's own observation history; a restart forgets it."""
    ctl = OrcaFController()
    obs0 = _head_on_obs(obstacle=False, v_robot=(0.5, 0.0))
    obs0.formation.teammates[:] = 0.0
    est0 = ctl._teammate_velocity(_batch(obs0))
    assert (est0 == 0).all()  # no history yet
    obs1 = _head_on_obs(obstacle=False, v_robot=(0.5, 0.0))
    obs1.formation.teammates[:] = 0.02  # each teammate moved (0.02, 0.02) relative to the robot in 0.1 s
    est1 = ctl._teammate_velocity(_batch(obs1))
    np.testing.assert_allclose(est1, np.broadcast_to([0.7, 0.2], est1.shape), atol=1e-9)
    obs2 = _head_on_obs(obstacle=False, v_robot=(0.0, 0.0))  # at rest now and before: an episode restart
    est2 = ctl._teammate_velocity(_batch(obs2))
    assert (est2 == 0).all()


def _batch(obs):
    from fcca_mj.baselines.orca import _add_env_axis

    return _add_env_axis(obs)
