"""The sim-to-sim gate: both tiers on the same episodes, perturbations, the verdict and the exit code."""

import json
import warnings
from types import SimpleNamespace

import numpy as np
import pytest

from fcca_mj.cli import main
from fcca_mj.deploy.runner import INPUT_NAMES, METADATA_KEY, ObsParams
from fcca_mj.deploy.sim2sim import (PROFILES, MeasuredActor, Perturbation, Sim2SimError, Thresholds, _paired,
                                    apply_physics, judge, load_actor, run_sim2sim)
from fcca_mj.rl.evaluate import policy_actor
from fcca_mj.task.fcca_task import FCCATask
from fcca_mj.task.observe import NEAR_SCALE
from fcca_mj.task.scenario import episode_seed, load_scenario


def goal_seeker_onnx(path, cfg, gain: float = 2.0):
    """A proportional go-to-goal 'policy' as an ONNX actor: it reaches the goals in `open`, so a broken
    perturbation has something to break (a barely trained PPO policy succeeds nowhere)."""
    import onnx
    import torch

    class GoalSeeker(torch.nn.Module):
        def forward(self, agent, obstacles, obstacle_mask):
            keep = 0.0 * (obstacles.sum(dim=(1, 2)) + obstacle_mask.sum(dim=1))[:, None]  # keep every input
            return torch.clamp(gain * agent[:, 0:2] * NEAR_SCALE / cfg.max_speed, -1.0, 1.0) + keep

    x = (torch.zeros(3, 6 + 4 * (cfg.n_robots - 1)), torch.zeros(3, 5, 5), torch.zeros(3, 5))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the legacy exporter's deprecation notice
        torch.onnx.export(GoalSeeker(), x, str(path), input_names=list(INPUT_NAMES), output_names=["action"],
                          dynamic_axes={k: {0: "batch"} for k in (*INPUT_NAMES, "action")}, opset_version=17,
                          dynamo=False)
    model = onnx.load(str(path))
    meta = model.metadata_props.add()
    meta.key, meta.value = METADATA_KEY, ObsParams.from_scenario(cfg).to_json()
    onnx.save(model, str(path))
    return path


def test_cli_report_has_every_profile_and_a_verdict(tiny_policy, tmp_path):
    out = tmp_path / "report.json"
    rc = main(["sim2sim", "--policy", str(tiny_policy), "--episodes", "4", "--seed", "0", "--n-envs", "4",
               "--json", str(out), "--perturb", "time_limit=8", "--quiet"])
    rep = json.loads(out.read_text())
    assert rep["schema"] == "fcca-mj/sim2sim/v2"
    assert rep["scenario"] == "open"  # from the run's config.json
    assert rep["episode_seeds"] == [episode_seed(0, k) for k in range(4)]
    assert rep["reference"]["tier"] == "planar" and rep["reference"]["metrics"]["episodes"] == 4
    assert list(rep["profiles"]) == list(PROFILES)
    for name, prof in rep["profiles"].items():
        assert prof["report"]["tier"] == PROFILES[name].tier and prof["report"]["metrics"]["episodes"] == 4
        assert {"success_rate", "collision_rate", "timeout_rate"} <= set(prof["difference"])
        assert [c["name"] for c in prof["checks"]] == ["success_drop", "formation_rise"]
        assert prof["verdict"] in ("PASS", "FAIL", "UNDECIDED") and len(prof["per_episode"]) == 4
    wheeled = rep["profiles"]["wheeled"]
    assert 0.0 <= wheeled["wheel_tracking_error"] < 1.0 and 0.0 <= wheeled["torque_saturation"] <= 1.0
    assert rep["profiles"]["arrival_stop"]["report"]["task_options"] == {"arrival_stop": True}
    assert rc == {"PASS": 0, "FAIL": 1, "UNDECIDED": 3}[rep["verdict"]]


def test_broken_latency_fails_the_gate_and_few_episodes_cannot_pass_it(tmp_path, capsys):
    cfg = load_scenario("open")
    actor = goal_seeker_onnx(tmp_path / "seek.onnx", cfg)
    common = ["sim2sim", "--policy", str(actor), "--scenario", "open", "--episodes", "6", "--n-envs", "6",
              "--quiet", "--profiles", "wheeled", "--perturb", "time_limit=20"]
    ok = tmp_path / "ok.json"
    assert main(common + ["--json", str(ok)]) == 3  # 6 episodes cannot show a drop below 5 points
    nominal = json.loads(ok.read_text())
    assert nominal["reference"]["metrics"]["success_rate"] >= 0.5  # the seeker does reach the goals
    check = nominal["profiles"]["wheeled"]["checks"][0]
    assert nominal["verdict"] == "UNDECIDED" and check["status"] == "undecided" and "cannot decide" in check["text"]
    bad = tmp_path / "bad.json"
    assert main(common + ["latency=10", "--json", str(bad)]) == 1  # 1 s between seeing and acting
    rep = json.loads(bad.read_text())
    assert rep["verdict"] == "FAIL" and rep["perturbation"]["latency"] == 10
    assert rep["profiles"]["wheeled"]["checks"][0]["status"] == "fail"
    assert "verdict: FAIL" in capsys.readouterr().out


def test_undecided_when_the_interval_reaches_across_the_limit():
    def status(both, ref_only, cand_only=0, neither=0):
        ref = [1] * (both + ref_only) + [0] * (cand_only + neither)
        cand = [1] * both + [0] * ref_only + [1] * cand_only + [0] * neither
        paired = _paired(*([SimpleNamespace(success=bool(x), formation_error=0.2) for x in o] for o in (ref, cand)))
        rates = [{"success_rate": float(np.mean(o)), "formation_error": 0.2} for o in (ref, cand)]
        return judge(*rates, Thresholds(), paired)[0]["status"]

    assert status(9, 1) == "undecided"  # the reported case: 10 episodes, one lost
    assert status(50, 0) == "undecided"  # nothing lost, but 50 episodes cannot exclude a 7-point drop
    assert status(100, 0) == "pass" and status(290, 3, 1) == "pass"
    assert status(270, 30) == "fail"  # 10 points lost on 300 episodes


def test_judge_thresholds():
    ref = {"success_rate": 0.90, "formation_error": 0.20}
    assert all(c["passed"] for c in judge(ref, {"success_rate": 0.85, "formation_error": 0.25}, Thresholds()))
    drop = judge(ref, {"success_rate": 0.84, "formation_error": 0.20}, Thresholds())
    assert [c["passed"] for c in drop] == [False, True]
    rise = judge(ref, {"success_rate": 0.90, "formation_error": 0.26}, Thresholds())
    assert [c["passed"] for c in rise] == [True, False]
    floor = judge(ref, {"success_rate": 0.90, "formation_error": 0.2}, Thresholds(min_success=0.95))
    assert floor[-1]["name"] == "min_success" and not floor[-1]["passed"]


def test_perturbation_parsing_and_cli_errors(tiny_policy, capsys):
    p = Perturbation.parse(["pos_noise=0.002", "diff_velocity=1", "latency=3", "mass_scale=1.2", "max_speed=0.5"])
    assert (p.pos_noise, p.diff_velocity, p.latency, p.mass_scale, p.max_speed) == (0.002, True, 3, 1.2, 0.5)
    with pytest.raises(Sim2SimError, match="key one of"):
        Perturbation.parse(["lag=3"])
    with pytest.raises(Sim2SimError, match="out of range"):
        Perturbation.parse(["mass_scale=-1"])
    assert main(["sim2sim", "--policy", str(tiny_policy), "--perturb", "wobble=1"]) == 2
    assert "wobble" in capsys.readouterr().err
    assert main(["sim2sim", "--policy", str(tiny_policy), "--profiles", "moon_gravity"]) == 2
    assert "unknown profile 'moon_gravity'" in capsys.readouterr().err
    assert main(["sim2sim", "--policy", str(tiny_policy), "--profiles", "index_goals", "--perturb", "latency=1"]) == 2
    assert "wheeled profile" in capsys.readouterr().err


def test_nominal_measured_actor_equals_policy_actor(tiny_policy):
    """With no perturbation the wrapper's rebuilt inputs give exactly SB3's deterministic actions."""
    from fcca_mj.rl.train import load_policy

    cfg = load_scenario("open")
    task = FCCATask(cfg, "planar", n_envs=2)
    task.reset([0, 1], [episode_seed(0, 0), episode_seed(0, 1)])
    act, _, _ = load_actor(tiny_policy)
    ours, ref = MeasuredActor(act, ObsParams.from_scenario(cfg)), policy_actor(load_policy(tiny_policy))
    for _ in range(10):
        a = ours(task)
        np.testing.assert_allclose(a, ref(task), atol=1e-6)
        task.step(a)


def test_observation_perturbations_and_latency_queue():
    cfg = load_scenario("complex")
    seen = []

    def record(inputs):
        seen.append({k: v.copy() for k, v in inputs.items()})
        return np.tile([0.5, 0.5], (len(inputs["agent"]), 1))

    def run(pert, steps=6):
        seen.clear()
        task = FCCATask(cfg, "planar", n_envs=2)
        task.reset([0, 1], [episode_seed(0, 0), episode_seed(0, 1)])
        actor, out = MeasuredActor(record, ObsParams.from_scenario(cfg), pert), []
        for _ in range(steps):
            out.append(actor(task))
            truth = task.policy_obs()
            task.step(out[-1])
        return out, list(seen), truth

    _, clean, _ = run(Perturbation())
    _, noisy, _ = run(Perturbation(pos_noise=0.01, noise_seed=1))
    _, again, _ = run(Perturbation(pos_noise=0.01, noise_seed=1))
    d = np.abs(noisy[-1]["agent"][..., :2] - clean[-1]["agent"][..., :2]) * NEAR_SCALE  # goal offsets [m]
    assert 0.001 < d.mean() < 0.03  # noise of the configured size ...
    np.testing.assert_array_equal(noisy[-1]["agent"], again[-1]["agent"])  # ... reproducible per episode
    # differenced velocities without noise: close to the true ones once moving
    _, diffed, truth = run(Perturbation(diff_velocity=True), steps=12)
    v_diff = diffed[-1]["agent"][..., 3:5] * cfg.max_speed
    v_true = truth["agent"].reshape(-1, truth["agent"].shape[-1])[:, 3:5] * cfg.max_speed
    assert np.abs(v_diff - v_true).max() < 0.15
    # latency: `d` decisions of standing still, then the first decision's action
    out, _, _ = run(Perturbation(latency=2), steps=4)
    assert np.all(out[0] == 0) and np.all(out[1] == 0) and np.allclose(out[2], 0.5)


def test_physics_perturbation_scales_the_wheeled_model():
    cfg = load_scenario("open")

    def travelled(pert):
        task = FCCATask(cfg, "wheeled", n_envs=1)
        changed = apply_physics(task, pert)
        task.reset([0], [episode_seed(0, 0)])
        start = task.sim.robot_pos().copy()
        for _ in range(5):
            task.step(np.tile([1.0, 0.0], (1, 3, 1)))
        return np.linalg.norm(task.sim.robot_pos() - start, axis=-1).mean(), changed, task

    base, changed, _ = travelled(Perturbation())
    heavy, changed_h, task = travelled(Perturbation(mass_scale=2.0, friction_scale=0.5))
    assert changed == {} and changed_h["robot_mass_kg"][1] == pytest.approx(2 * changed_h["robot_mass_kg"][0])
    assert heavy < base - 0.01  # slower to accelerate on a slippery floor with twice the mass
    with pytest.raises(Sim2SimError, match="wheeled"):
        apply_physics(FCCATask(cfg, "planar", n_envs=1), Perturbation(mass_scale=1.5))


def test_api_run_with_a_callable_and_physics(tmp_path):
    """run_sim2sim accepts any inputs -> actions callable; physics perturbations reach the wheeled run."""
    cfg = load_scenario("open")

    def seek(inputs):
        return np.clip(2.0 * inputs["agent"][:, 0:2] * NEAR_SCALE / cfg.max_speed, -1, 1)

    rep = run_sim2sim(seek, cfg, episodes=2, n_envs=2, progress=False, out=tmp_path / "r.json",
                      perturbation=Perturbation(mass_scale=1.3, friction_scale=0.8, time_limit=20))
    assert rep["profiles"]["wheeled"]["report"]["physics"]["friction_scale"] == 0.8
    assert rep["reference"]["physics"] == {} and rep["profiles"]["index_goals"]["report"]["physics"] == {}
    assert rep["profiles"]["large_obstacles"]["scenario_changes"] == {"obstacle_radius_range": (0.35, 0.40)}
    assert json.loads((tmp_path / "r.json").read_text())["verdict"] == rep["verdict"]
