"""The scripted controller shows each scenario is solvable and the metrics make sense."""

import pytest

from fcca_mj.baselines import make_controller
from fcca_mj.rl.evaluate import controller_actor, run_episodes
from fcca_mj.task.metrics import aggregate
from fcca_mj.task.scenario import load_scenario


@pytest.mark.parametrize("tier, episodes", [("planar", 100), ("wheeled", 20)])
def test_scripted_solves_open(tier, episodes):
    cfg = load_scenario("open")
    per_seed = run_episodes(cfg, tier, controller_actor(make_controller("scripted")), [0], episodes,
                            n_envs=10 if tier == "wheeled" else 20, progress=False)
    m = aggregate(per_seed[0])
    assert m["success_rate"] >= 0.99
    # straight-line distance is about 13 m at 1.25 m/s: arrival in 10-20 s
    assert 10.0 < m["avg_time_s"] < 20.0
    assert m["hazard_incidents"] == 0 and m["collision_rate"] == 0
    assert 0 < m["formation_error"] < 0.6


def test_metrics_by_hand_on_one_episode():
    cfg = load_scenario("open")
    per_seed = run_episodes(cfg, "planar", controller_actor(make_controller("scripted")), [0], 1, progress=False)
    e = per_seed[0][0]
    assert e.success and e.steps == round(e.time_s / cfg.dt)
    assert abs(e.formation_error - e.formation_error_sum / e.steps) < 1e-9
    # starting in a line, f starts at the line's value 0.315 and the mean must lie below it
    assert e.formation_error < 0.3151
