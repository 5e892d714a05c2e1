"""The shipped reward files: they pass the sandbox and rank situations the way their terms promise."""

import dataclasses

import numpy as np
import pytest

from fcca_mj import REWARDS
from fcca_mj.design import reward_api as ra
from fcca_mj.task.observe import sample_reward_obs

SHIPPED = ["human", "paper_llm", "goal_only", "template"]


def neutral_obs(seed=0, **events):
    """A mid-episode observation: nobody collided, nobody arrived, obstacles far; `events` override."""
    obs = sample_reward_obs(3, seed)
    n = 3
    ev = dict(collision=np.zeros(n, bool), team_collided=np.zeros(n, bool), reached=np.zeros(n, bool),
              all_reached=np.zeros(n, bool), hazard=np.zeros(n, bool), min_obstacle_distance=np.full(n, 3.0),
              min_teammate_distance=np.full(n, 1.0))
    ev.update(events)
    return dataclasses.replace(obs, events=dataclasses.replace(obs.events, **ev))


def with_progress(obs, delta):
    """The same step, the agents having moved `delta` metres toward (delta > 0) or away from their goals."""
    prev = dataclasses.replace(obs.previous, goal_distance=obs.agent.goal_distance + delta)
    return dataclasses.replace(obs, previous=prev)


@pytest.fixture(scope="module")
def rewards():
    return {name: ra.load_reward(REWARDS / name) for name in SHIPPED}


def test_shipped_rewards_compile_and_log_their_terms(rewards):
    for name, fn in rewards.items():
        weights = ra.template_weights((REWARDS / name / "reward.py").read_text())
        assert fn.component_names == list(weights), name  # Playground style: one component per weight
        r, comps = fn(sample_reward_obs(3, 11))
        np.testing.assert_allclose(r, sum(comps.values()), err_msg=name)
        assert (REWARDS / name / "README.md").is_file()


@pytest.mark.parametrize("name", SHIPPED)
def test_progress_beats_regress(rewards, name):
    obs = neutral_obs(1)
    r_fwd, _ = rewards[name](with_progress(obs, 0.1))
    r_back, _ = rewards[name](with_progress(obs, -0.1))
    assert (r_fwd > r_back).all()


@pytest.mark.parametrize("name", ["human", "paper_llm", "template"])
def test_collision_costs(rewards, name):
    obs = with_progress(neutral_obs(2), 0.05)
    hit = np.array([True, False, False])
    r_free, _ = rewards[name](obs)
    r_hit, _ = rewards[name](dataclasses.replace(obs, events=dataclasses.replace(
        obs.events, collision=hit, team_collided=np.ones(3, bool), min_obstacle_distance=np.array([-0.01, 3, 3]))))
    assert r_hit[0] < r_free[0] - 10


@pytest.mark.parametrize("name", ["human", "paper_llm", "template"])
def test_goal_pays_once_on_team_arrival_and_only_without_collision(rewards, name):
    everyone = np.ones(3, bool)
    arrived = neutral_obs(3, reached=everyone, all_reached=everyone)
    collided = neutral_obs(3, reached=everyone, all_reached=everyone, team_collided=everyone)
    one_in = neutral_obs(3, reached=np.array([True, False, False]))  # waiting on the goal pays nothing
    assert (rewards[name](arrived)[1]["goal"] > 0).all()
    assert rewards[name](collided)[1]["goal"].tolist() == [0, 0, 0]
    assert rewards[name](one_in)[1]["goal"].tolist() == [0, 0, 0]


def test_human_reward_terms():
    fn = ra.load_reward(REWARDS / "human")
    scale = 0.01
    # an arrived agent gets only its goal term, which pays 5 x 100 % on the team's arrival step
    obs = neutral_obs(4, reached=np.array([True, False, False]), min_obstacle_distance=np.array([0.1, 0.1, 3.0]))
    _, c = fn(obs)
    assert c["goal"][0] == 0 and c["avoidance"][0] == 0 and c["formation"][0] == 0
    done = np.ones(3, bool)
    assert fn(neutral_obs(4, reached=done, all_reached=done))[1]["goal"] == pytest.approx(np.full(3, 5.0))
    # inside 2 x 0.2 m: -exp(-d/3) x 100 %; outside: 0; collision: -60 x 100 %
    assert c["avoidance"][1] == pytest.approx(-np.exp(-0.1 / 3) * 100 * scale) and c["avoidance"][2] == 0
    hit = neutral_obs(4, collision=np.array([False, True, False]), team_collided=np.ones(3, bool))
    assert fn(hit)[1]["avoidance"][1] == pytest.approx(-60.0)
    f = obs.formation.error[1]
    assert c["formation"][1] == pytest.approx(-np.sqrt(f) * 60 * scale)
    d = obs.previous.goal_distance[1] - obs.agent.goal_distance[1]
    assert c["navigation"][1] == pytest.approx(5 * d * 20 * scale)


def test_paper_llm_proximity_is_finite_at_contact():
    fn = ra.load_reward(REWARDS / "paper_llm")
    obs = neutral_obs(5, min_obstacle_distance=np.array([0.0, -0.05, 0.1]))
    _, c = fn(obs)
    assert np.isfinite(c["proximity"]).all()
    assert c["proximity"].tolist() == pytest.approx([-100.0, -100.0, -10.0])


def test_render_template_rewrites_weights_only():
    base = ra.template_weights()
    assert set(base) >= {"goal", "collision", "progress", "formation", "proximity", "velocity_stability", "time"}
    new = ra.render_template({"formation": 3.5, "time": 0})
    w = ra.template_weights(new)
    assert w["formation"] == 3.5 and w["time"] == 0.0
    assert {k: v for k, v in w.items() if k not in ("formation", "time")} == \
        {k: v for k, v in base.items() if k not in ("formation", "time")}
    original = ra.TEMPLATE_PATH.read_text()
    assert len(new.splitlines()) == len(original.splitlines())  # comments and layout kept
    fn = ra.compile_reward(new)
    assert fn(sample_reward_obs(3, 0))[1]["time"].tolist() == [0.0, 0.0, 0.0]
    assert ra.render_template({}) == original


@pytest.mark.parametrize("weights", [{"nope": 1.0}, {"goal": float("nan")}, {"goal": "1"}, {"goal": True}])
def test_render_template_rejects_bad_weights(weights):
    with pytest.raises(ValueError):
        ra.render_template(weights)


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_reward_drives_the_task(rewards, name):
    from fcca_mj.task.fcca_task import FCCATask
    from fcca_mj.task.scenario import load_scenario

    task = FCCATask(load_scenario("complex"), n_envs=2, reward_fn=rewards[name], seed=0)
    task.reset(seeds=[0, 1])
    rng = np.random.default_rng(0)
    for _ in range(10):
        r, comps, *_ = task.step(rng.uniform(-1, 1, (2, 3, 2)))
        assert r.shape == (2, 3) and np.isfinite(r).all()
    assert list(comps) == rewards[name].component_names


EVERY_SHIPPED_FILE = sorted(p.relative_to(REWARDS).parent.as_posix() for p in REWARDS.rglob("reward.py"))


@pytest.mark.parametrize("name", EVERY_SHIPPED_FILE)
def test_every_shipped_reward_file_loads_and_gives_one_finite_reward_per_agent(name):
    """All reward.py files under rewards/, the tuning runs' versions included: each passes the loader's
    checks and the sandbox, and returns one finite reward per agent with components that sum to it."""
    fn = ra.load_reward(REWARDS / name)
    for seed in (0, 11):
        r, comps = fn(sample_reward_obs(3, seed))
        assert np.shape(r) == (3,) and np.all(np.isfinite(r)), name
        np.testing.assert_allclose(r, sum(comps.values()), err_msg=name)
