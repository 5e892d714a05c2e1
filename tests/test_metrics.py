import json

import pytest

from fcca_mj.task.metrics import SCHEMA, EpisodeMetrics, aggregate, eval_report, validate_report


def _ep(seed, success, t=None, coll=False):
    return EpisodeMetrics(seed=seed, success=success, collision=coll, robot_collision=False, obstacle_collision=coll,
                          timeout=not success and not coll, out_of_bounds=False, unstable=False,
                          hazard_incidents=2 if coll else 0, hazard_steps=3, formation_error=0.2,
                          formation_error_sum=20.0, time_s=t, avg_accel=0.5, steps=100)


def test_aggregate_rates_and_time_over_successes_only():
    m = aggregate([_ep(0, True, 10.0), _ep(1, True, 14.0), _ep(2, False, coll=True), _ep(3, False)])
    assert m["success_rate"] == 0.5 and m["collision_rate"] == 0.25 and m["timeout_rate"] == 0.25
    assert m["avg_time_s"] == 12.0 and m["hazard_incidents"] == 0.5


def test_report_schema_roundtrip():
    r = eval_report(scenario="complex", tier="planar", controller="x", seeds=[0, 1], episodes_per_seed=2,
                    per_seed={0: [_ep(0, True, 10.0), _ep(1, False)], 1: [_ep(2, True, 9.0), _ep(3, True, 11.0)]},
                    wall_time_s=1.0)
    r = json.loads(json.dumps(r))
    validate_report(r)
    assert r["schema"] == SCHEMA and r["metrics"]["success_rate"] == 0.75
    assert r["per_seed"]["1"]["success_rate"] == 1.0 and "success_rate_std" in r["metrics"]
    del r["metrics"]["avg_accel"]
    with pytest.raises(ValueError, match="avg_accel"):
        validate_report(r)


def test_json_outputs_get_the_same_file_mode_as_any_other_output(tmp_path):
    import os

    from fcca_mj.rl.evaluate import write_json_atomic

    write_json_atomic(tmp_path / "eval.json", {"a": 1})
    (tmp_path / "plain.md").write_text("x")
    assert os.stat(tmp_path / "eval.json").st_mode == os.stat(tmp_path / "plain.md").st_mode


def test_time_breakdown_counts_the_same_successes_and_times_as_the_protocol(monkeypatch):
    """benchmarks/time_breakdown.py replays the protocol's episodes: its successes and mean time are eval's."""
    import importlib
    from pathlib import Path

    from fcca_mj.baselines import make_controller
    from fcca_mj.rl.evaluate import controller_actor, evaluate
    from fcca_mj.task.scenario import load_scenario

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "benchmarks"))
    breakdown = importlib.import_module("time_breakdown").breakdown
    cfg = load_scenario("complex")
    got = breakdown("scripted", seed=0, episodes=12, n_envs=8)  # two batches, the second one partial
    report = evaluate(cfg, "planar", controller_actor(make_controller("scripted")), "scripted", [0], 12,
                      progress=False)
    assert got["successes"] == round(report["metrics"]["success_rate"] * 12) > 0
    assert abs(got["time_s"] - report["metrics"]["avg_time_s"]) < 1e-9
    # a robot stops within the goal tolerance, so it drives at least the straight line less that
    assert got["path_m"] >= got["straight_m"] - cfg.goal_tolerance
    assert 0 < got["speed_m_s"] <= cfg.max_speed + 1e-9
    # the centre moves with the mean velocity, never faster than the robots do on average
    assert 0 < got["centre_path_m"] <= got["path_m"] + 1e-9
    # the hazard gap (0.2 m) lies inside the 0.4 m berth, so every hazard robot-step is a near one
    assert got["near_steps"] >= got["hazard_steps"] and got["near_steps"] > 0
    assert breakdown("scripted", seed=0, episodes=12, n_envs=8, berth=cfg.hazard_distance)["near_steps"] == \
        pytest.approx(got["hazard_steps"])
    open_field = breakdown("scripted", seed=0, episodes=4, n_envs=4, scenario="open")
    assert open_field["successes"] > 0 and open_field["near_steps"] == 0  # no obstacle to pass near


def test_time_breakdown_names_a_method_it_cannot_run(monkeypatch, capsys):
    import importlib
    import sys
    from pathlib import Path

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "benchmarks"))
    main = importlib.import_module("time_breakdown").main
    monkeypatch.setattr(sys, "argv", ["time_breakdown.py", "orca"])
    with pytest.raises(SystemExit) as exit_info:
        main()
    assert exit_info.value.code == 2
    assert "method 'orca': give an existing policy.zip or one of orca-f, apf, scripted" in capsys.readouterr().err
    monkeypatch.setattr(sys, "argv", ["time_breakdown.py", "orca-f", "--scenario", "nosuch"])
    with pytest.raises(SystemExit) as exit_info:
        main()
    assert exit_info.value.code == 2
    captured = capsys.readouterr()
    assert "--scenario: unknown scenario 'nosuch'" in captured.err and captured.out == ""
