import hashlib

import numpy as np
import pytest

from fcca_mj.task.scenario import BUILTIN, ScenarioError, load_scenario, make_scenario


def test_builtin_numbers_match_the_paper():
    c = load_scenario("complex")
    assert (c.arena_half, c.dt, c.time_limit, c.n_steps) == (10.0, 0.1, 30.0, 300)
    assert (c.n_robots, c.n_obstacles, c.n_moving) == (3, 7, 5)  # about 70 % moving
    assert c.max_speed == 1.25 and c.robot_radius == 0.3 and c.obstacle_radius == 0.3
    assert load_scenario("simple").n_obstacles == 3 and load_scenario("simple").n_moving == 3
    assert load_scenario("open").n_obstacles == 0


@pytest.mark.parametrize("name", list(BUILTIN))
def test_sampled_episodes_are_valid(name):
    cfg = load_scenario(name)
    for seed in range(30):
        ep = cfg.sample(seed)
        np.testing.assert_allclose(ep.starts[:, 0], -5.0)
        assert sorted(ep.starts[:, 1]) == [-5.0, -4.0, -3.0]
        edges = np.linalg.norm(ep.goals[:, None] - ep.goals[None], axis=-1)[np.triu_indices(3, 1)]
        np.testing.assert_allclose(edges, 2.0)  # equilateral, edge 2 m
        top = ep.goals[np.argmax(ep.goals[:, 1])]
        assert any(np.all((top - a >= 0) & (top - a < 0.5)) for a in np.asarray(cfg.goal_anchors))
        if cfg.n_obstacles:
            clear = np.concatenate([ep.starts, ep.goals])
            gap = np.linalg.norm(ep.obstacle_start[:, None] - clear[None], axis=-1).min()
            assert gap >= cfg.robot_radius + cfg.obstacle_radius
            pair = np.linalg.norm(ep.obstacle_start[:, None] - ep.obstacle_start[None], axis=-1)
            assert pair[np.triu_indices(cfg.n_obstacles, 1)].min() >= 2 * cfg.obstacle_radius
            assert np.all(ep.obstacle_speed <= cfg.obstacle_max_speed)
        if cfg.obstacle_region is not None:
            x0, x1, y0, y1 = cfg.obstacle_region
            assert np.all((ep.obstacle_start[:, 0] >= x0) & (ep.obstacle_start[:, 0] <= x1))
            assert np.all((ep.obstacle_start[:, 1] >= y0) & (ep.obstacle_start[:, 1] <= y1))


def test_same_seed_same_episode_different_seed_different_episode():
    cfg = load_scenario("complex")
    a, b, c = cfg.sample(7), cfg.sample(7), cfg.sample(8)
    np.testing.assert_array_equal(a.obstacle_start, b.obstacle_start)
    np.testing.assert_array_equal(a.goals, b.goals)
    assert not np.allclose(a.obstacle_start, c.obstacle_start)


# sha256 (first 16 hex digits) of the protocol's episodes (evaluation seeds 0-2 x 300) of each scenario,
# recorded when they were published: a change to the sampler's draws or arithmetic would make every
# evaluation in the docs incomparable with a new one
PROTOCOL_EPISODES = {"open": "6260b6a3341342c1", "simple": "736b3cebc24091ab", "complex": "84370cfdc9351742",
                     "dense": "70b9b4539c06c182"}


@pytest.mark.parametrize("name", list(BUILTIN))
def test_the_protocol_episodes_are_the_published_ones(name):
    cfg, digest = load_scenario(name), hashlib.sha256()
    for seed in range(3):
        for k in range(300):
            ep = cfg.eval_episode(seed, k)
            for a in (ep.starts, ep.goals, ep.obstacle_start, ep.obstacle_end, ep.obstacle_speed):
                digest.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    assert digest.hexdigest()[:16] == PROTOCOL_EPISODES[name]


def test_goal_assignment_avoids_crossing_paths():
    ep = load_scenario("open").sample(0)
    # the robot starting highest ends at the top vertex: paths from the line to the triangle do not cross
    assert np.argmax(ep.starts[:, 1]) == np.argmax(ep.goals[:, 1])


@pytest.mark.parametrize("bad, field", [
    ({"obstacle_radius": -0.1}, "obstacle_radius"),
    ({"obstacle_max_speed": 0.0}, "obstacle_max_speed"),
    ({"n_robts": 3}, "n_robts"),
    ({"max_speed": -1}, "max_speed"),
])
def test_bad_config_names_the_field(bad, field):
    with pytest.raises(ScenarioError, match=field):
        make_scenario({**BUILTIN["complex"], **bad})


def test_impossible_layout_is_an_error():
    cfg = make_scenario({**BUILTIN["dense"], "n_obstacles": 60})
    with pytest.raises(ScenarioError, match="cannot place 60 obstacles"):
        cfg.sample(0)


def test_user_files(tmp_path):
    toml = tmp_path / "mine.toml"
    toml.write_text('base = "complex"\nn_obstacles = 4\nmax_speed = 0.5\n')
    cfg = load_scenario(toml)
    assert (cfg.name, cfg.n_obstacles, cfg.max_speed, cfg.moving_fraction) == ("mine", 4, 0.5, 0.7)
    yml = tmp_path / "y.yaml"
    yml.write_text("base: open\nobstacle_speed: 3\n")
    with pytest.raises(ScenarioError, match="unknown key 'obstacle_speed'"):
        load_scenario(yml)
    with pytest.raises(ScenarioError, match="unknown scenario"):
        load_scenario("nowhere")


def test_with_active_obstacles_parks_the_rest_far_from_the_team():
    from fcca_mj.task.scenario import with_active_obstacles

    cfg = load_scenario("complex")
    for seed in range(20):
        ep = cfg.sample(seed)
        for k in range(cfg.n_obstacles + 1):
            out = with_active_obstacles(cfg, ep, k)
            same = (out.obstacle_start == ep.obstacle_start).all(1) & (out.obstacle_speed == ep.obstacle_speed)
            assert same.sum() >= k  # the active ones are exactly as drawn
            parked = ~same
            assert (out.obstacle_speed[parked] == 0).all()
            assert (out.obstacle_start[parked] == out.obstacle_end[parked]).all()
            pts = out.obstacle_start[parked]
            if len(pts) > 1:
                gaps = np.linalg.norm(pts[:, None] - pts[None], axis=-1)[~np.eye(len(pts), dtype=bool)]
                assert gaps.min() >= 2 * cfg.obstacle_radius
            team = np.concatenate([ep.starts, ep.goals])
            assert len(pts) == 0 or np.linalg.norm(pts[:, None] - team[None], axis=-1).min() > 5.0
            assert (np.abs(pts) < cfg.arena_half).all()
        assert with_active_obstacles(cfg, ep, cfg.n_obstacles) is ep


def test_layout_legend_names_every_kind_of_thing(tmp_path):
    from fcca_mj.plots import plot_layout

    cfg = load_scenario("dense")
    labels = plot_layout(cfg, cfg.sample(0), tmp_path / "layout.png")
    assert (tmp_path / "layout.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for want in ("robot 0", "goal (tolerance", "goal triangle", "moving obstacle", "patrol", "static obstacle",
                 "hazard zone", "obstacle region"):
        assert any(want in label for label in labels), (want, labels)
    open_labels = plot_layout(load_scenario("open"), load_scenario("open").sample(0), tmp_path / "open.png")
    assert not any("obstacle" in label for label in open_labels)  # no entry for what is not drawn
