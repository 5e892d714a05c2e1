"""Training: learns something measurable on `open`, fails cleanly, resumes after a kill."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from fcca_mj import REWARDS
from fcca_mj.rl.callbacks import PlateauRule
from fcca_mj.rl.evaluate import policy_actor, run_episodes
from fcca_mj.rl.train import TrainError, learning_rate, load_policy, make_config, train
from fcca_mj.task.metrics import aggregate
from fcca_mj.task.scenario import load_scenario

TINY = dict(n_envs=8, n_steps=64, batch_size=512, n_epochs=4, eval_episodes=8, final_eval_episodes=20)


@pytest.mark.slow
def test_the_default_recipe_learns_open_with_the_human_reward(tmp_path):
    # `fcca-mj train`'s defaults (the shipped human reward, the distance curriculum): 80k team steps take
    # the team from 0 % to most episodes on `open` (without the curriculum it parks short of its goals)
    cfg = make_config(scenario="open", total_steps=80_000, eval_every=40_000, eval_episodes=8,
                      final_eval_episodes=20)
    status = train(cfg, tmp_path / "run", progress=False)
    assert status["state"] == "finished"
    trained = json.loads((tmp_path / "run" / "eval.json").read_text())["metrics"]
    components = json.loads((tmp_path / "run" / "components.json").read_text())
    assert set(components) == {"avoidance", "formation", "navigation", "goal"} and components["goal"] > 0
    # the untrained policy on the same evaluation episodes
    from stable_baselines3 import PPO

    from fcca_mj.rl.policy import CTDEPolicy
    from fcca_mj.task.env import FCCAVecEnv

    fresh = PPO(CTDEPolicy, FCCAVecEnv("open", n_envs=2), seed=1, device="cpu")
    untrained = aggregate(run_episodes(load_scenario("open"), "planar", policy_actor(fresh), [0], 20,
                                       progress=False)[0])
    assert untrained["success_rate"] <= 0.1
    assert trained["success_rate"] >= 0.6, trained
    assert trained["success_rate"] >= untrained["success_rate"] + 0.5


def test_reward_that_fails_in_training_ends_the_run_cleanly(tmp_path):
    reward = tmp_path / "reward.py"
    # passes validation (sample goals lie within 8 m per axis, so closer than 11.4 m), then returns NaN
    # at the start of every training episode (the goals are 12-15 m away)
    reward.write_text(
        "def compute_reward(obs):\n"
        "    if obs.agent.goal_distance.min() > 11.5:\n"
        "        return np.zeros(3) + np.log(-1.0 * np.ones(3)), {}\n"
        "    return np.zeros(3), {}\n")
    # no curriculum: the reward misbehaves only far from the goals, where the real start lies
    cfg = make_config(reward=str(reward), scenario="open", total_steps=2000, eval_every=1000, curriculum="none",
                      **TINY)
    status = train(cfg, tmp_path / "run", progress=False)
    assert status["state"] == "failed" and "non-finite" in status["error"]
    saved = json.loads((tmp_path / "run" / "status.json").read_text())
    assert saved["state"] == "failed"
    assert not (tmp_path / "run" / "policy.zip").exists()  # no half-made result


def test_reward_that_turns_slow_in_training_fails_the_run_within_its_time_limit(tmp_path):
    reward = tmp_path / "reward.py"
    # passes validation (sample goals lie closer than 11.4 m), then, on the fourth step of training (the goals
    # are 12-15 m away), runs heavy C calls: the per-call CPU limit (0.5 s) must end it. The work left to do is
    # 960 SVDs of the largest matrix a reward may build, several times the limit even on a fast CPU (240 of
    # them took only about 0.5 s on one CI machine, so the call passed there at times)
    reward.write_text(
        "def compute_reward(obs):\n"
        "    if obs.step == 3 and obs.agent.goal_distance.min() > 11.5:\n"
        "        a = np.ones((100, 100))\n"
        "        for i in range(60):\n"
        "            u = [np.linalg.svd(a) for j in range(16)]\n"
        "    return np.zeros(3), {}\n")
    # no curriculum: the reward misbehaves only far from the goals, where the real start lies
    cfg = make_config(reward=str(reward), scenario="open", total_steps=2000, eval_every=1000, curriculum="none",
                      **TINY)
    t0 = time.process_time()
    status = train(cfg, tmp_path / "run", progress=False)
    assert status["state"] == "failed" and "time-limit" in status["error"], status
    saved = json.loads((tmp_path / "run" / "status.json").read_text())
    assert saved["state"] == "failed" and 0 < saved["env_steps"] < 100
    assert "line 4" in saved["error"] or "line 5" in saved["error"]  # the loop or the SVD it runs
    assert time.process_time() - t0 < 60


def test_bad_inputs_are_clear_errors(tmp_path):
    with pytest.raises(TrainError, match="total_steps"):
        make_config(total_steps=-5)
    with pytest.raises(TrainError, match="unknown key 'epochs'"):
        make_config(epochs=3)
    with pytest.raises(FileNotFoundError, match="nowhere"):
        train(make_config(reward=str(tmp_path / "nowhere")), tmp_path / "run")


def _cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "fcca_mj.cli", *args], capture_output=True, text=True, **kw)


def test_cli_errors_exit_nonzero(tmp_path):
    r = _cli("train", "--reward", str(tmp_path / "missing"), "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "no reward.py there" in r.stderr
    r = _cli("train", "--scenario", "moon", "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "unknown scenario 'moon'" in r.stderr
    hostile = tmp_path / "hostile.py"
    hostile.write_text("import os\ndef compute_reward(obs):\n    return obs.agent.speed, {}\n")
    r = _cli("train", "--reward", str(hostile), "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "line 1" in r.stderr and "no-import" in r.stderr and "Traceback" not in r.stderr
    r = _cli("train", "--total-steps", "-3", "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "--total-steps must be a positive integer" in r.stderr
    assert not (tmp_path / "x").exists()


def test_a_run_directory_in_use_is_refused(tmp_path):
    """A second `train` on a directory that a live process works on (a start or a --resume) is a clear
    error that names the process, and it writes nothing there."""
    from fcca_mj.run_lock import RunLock

    run = tmp_path / "run"
    run.mkdir()
    with RunLock(run):  # held by this (live) test process
        r = _cli("train", "--reward", str(REWARDS / "goal_only"), "--scenario", "open", "--out", str(run))
        assert r.returncode == 2 and f"in use by process {os.getpid()}" in r.stderr and "Traceback" not in r.stderr
    assert sorted(p.name for p in run.iterdir()) == []


@pytest.mark.slow
def test_killed_run_resumes_from_its_checkpoint(tmp_path):
    out = tmp_path / "run"
    args = ["train", "--reward", str(REWARDS / "goal_only"), "--scenario", "open", "--total-steps", "12000",
            "--n-envs", "4", "--out", str(out), "--quiet", "--set", "n_steps=64", "--set", "batch_size=256",
            "--set", "n_epochs=2", "--set", "eval_every=2000", "--set", "eval_episodes=4",
            "--set", "final_eval_episodes=8", "--set", "final_learning_rate=0"]
    proc = subprocess.Popen([sys.executable, "-m", "fcca_mj.cli", *args], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    state = out / "checkpoints" / "state.json"
    deadline = time.time() + 240
    while time.time() < deadline and not (state.exists() and json.loads(state.read_text())["env_steps"] >= 4000):
        time.sleep(0.5)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done_before = json.loads(state.read_text())["env_steps"]
    assert 4000 <= done_before < 12000
    assert not (out / "eval.json").exists()
    assert (out / ".lock").read_text().startswith(f"{proc.pid}@")  # left by the killed process ...
    # a resume builds its schedule from config.json, not from the checkpoint's pickle: edit the final rate
    config = json.loads((out / "config.json").read_text())
    (out / "config.json").write_text(json.dumps({**config, "final_learning_rate": 1e-4}))
    r = _cli("train", *args[1:], "--resume")
    assert r.returncode == 0, r.stderr[-2000:]
    assert not (out / ".lock").exists()  # ... taken over by the resume and released at its end
    status = json.loads((out / "status.json").read_text())
    assert status["state"] == "finished" and status["env_steps"] >= 12000
    log = (out / "train_log.csv").read_text().splitlines()
    steps = [int(line.split(",")[0]) for line in log[1:]]
    assert steps == sorted(steps) and steps[0] <= done_before < steps[-1]  # the log continued, not restarted
    # the learning rate went on down its ramp after the resume, to the edited final rate, not the pickled 0
    final_lr = load_policy(out).policy.optimizer.param_groups[0]["lr"]
    assert abs(final_lr - 1e-4) < 0.05 * make_config().learning_rate, final_lr
    again = _cli("train", *args[1:], "--resume")  # nothing left to train: a clear error, the run untouched
    assert again.returncode != 0 and "larger --total-steps" in again.stderr, again.stderr[-2000:]
    assert json.loads((out / "status.json").read_text()) == status


def test_the_learning_rate_holds_then_falls_to_the_final_rate_over_the_annealed_share():
    cfg = make_config(total_steps=3_000_000, learning_rate=5e-4, final_learning_rate=1e-4, anneal_fraction=1 / 3)
    rate = learning_rate(cfg)  # SB3 calls it with the share of the budget still to train
    assert [round(rate(1 - t / 3e6), 12) for t in (0, 1e6, 2e6, 2.5e6, 3e6)] == [5e-4, 5e-4, 5e-4, 3e-4, 1e-4]
    assert learning_rate(make_config(final_learning_rate=None)) == 5e-4  # no final rate: constant
    whole = learning_rate(make_config(anneal_fraction=1))  # MAPPO's: over the whole run, to 0 by default
    assert [whole(p) for p in (1.0, 0.5, 0.0)] == [5e-4, 2.5e-4, 0.0]


def test_a_run_saved_before_the_schedule_fields_resumes_as_it_ran(tmp_path):
    from fcca_mj.rl.train import _resumed_config

    for saved, expected in (({}, None), ({"final_learning_rate": None}, None), ({"final_learning_rate": 0.0}, 0.0)):
        (tmp_path / "config.json").write_text(json.dumps({"total_steps": 1000, **saved}))
        cfg = _resumed_config(tmp_path, make_config(total_steps=1000))
        assert (cfg.final_learning_rate, cfg.anneal_fraction, cfg.value_norm) == (expected, 1.0, False), saved


def test_plateau_rule():
    rule = PlateauRule(patience=3, min_delta=0.05, loss_tolerance=0.1, episodes=100)
    improving = [rule.update(s, -0.01) for s in (0.1, 0.2, 0.3, 0.4, 0.5, 0.6)]
    assert not any(improving)
    flat = [rule.update(0.95, -0.01) for _ in range(6)]
    # it stops once two whole windows hold the same rate: 285 of 300 against 285 of 300 rules a gain of
    # 5 points out (the upper bound of the difference is 3.7 points)
    assert not any(flat[:-1]) and flat[-1] is True
    # the same flat curve of 20-episode evaluations is noise that could hide a 5-point gain: it goes on
    noisy = PlateauRule(3, 0.05, 0.1, episodes=20)
    assert not any(noisy.update(s, -0.01) for s in [0.1, 0.2, 0.3, 0.4, 0.5, 0.6] + [0.95] * 20)
    # one lucky evaluation early is not the bar: a run still climbing past it goes on
    lucky = PlateauRule(3, 0.05, 0.1, episodes=100)
    assert not any(lucky.update(s, -0.01) for s in (0.5, 0.9, 0.5, 0.6, 0.65, 0.7, 0.72, 0.75, 0.8, 0.82))
    moving_loss = PlateauRule(3, 0.05, 0.1, episodes=100)
    assert not any(moving_loss.update(0.95, -0.01 * (1 + i)) for i in range(8))
    # a run that has never succeeded is waiting, not converged: flat loss and 0 % never stop it
    waiting = PlateauRule(3, 0.05, 0.1, episodes=100)
    assert not any(waiting.update(0.0, -0.01) for _ in range(20))
    assert not waiting.update(0.05, -0.01)  # its first success starts the count
    off = PlateauRule(None, 0.05, 0.1, episodes=100)  # `fcca-mj train`'s default: the budget ends the run
    assert not any(off.update(0.95, -0.01) for _ in range(30))


def test_plateau_replay_stops_a_logged_run_where_the_rule_does(tmp_path, monkeypatch):
    """benchmarks/plateau_replay.py feeds a run's logged evaluations to the rule, after its curriculum."""
    import csv
    import importlib
    from pathlib import Path

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "benchmarks"))
    replay = importlib.import_module("plateau_replay").replay
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps(make_config(patience=3, eval_episodes=100).model_dump()))
    success = [0.95] * 6 + [0.1, 0.2, 0.3, 0.4, 0.5, 0.6] + [0.95] * 6
    with open(run / "train_log.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["env_steps", "eval_success", "policy_loss", "curriculum_level"])
        for i, s in enumerate(success):  # a flat start at curriculum level 9 of 10 does not count
            w.writerow([1000 * (i + 1), s, -0.01, 9 if i < 6 else 10])
    assert replay(run) == 18000  # the sixth 0.95 on the full scenario, as in test_plateau_rule
    assert replay(run, patience=6) is None
    assert replay(run, min_delta=0.03) is None  # 3.7 points of gain cannot be ruled out


def test_train_speed_alternates_rounds_and_leaves_the_training_as_it_was(monkeypatch, capsys):
    """benchmarks/train_speed.py: the ceiling's optimizer steps are undone, the rounds add up to the totals."""
    import importlib
    import sys
    from pathlib import Path

    import torch
    from stable_baselines3.common.vec_env import VecNormalize

    from fcca_mj.rl.train import build_model
    from fcca_mj.task.env import FCCAVecEnv

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "benchmarks"))
    speed = importlib.import_module("train_speed")
    # a constant rate: an annealed one is 0 at the end of a learn() call, and so would be the steps to undo
    cfg = make_config(scenario="open", n_envs=2, n_steps=32, batch_size=64, n_epochs=2, final_learning_rate=None)
    model = build_model(cfg, VecNormalize(FCCAVecEnv("open", n_envs=2, seed=0), norm_obs=False))
    model.learn(total_timesteps=192)
    weights = {k: v.clone() for k, v in model.policy.state_dict().items()}
    adam_steps = [s["step"].clone() for s in model.policy.optimizer.state.values()]
    passes, seconds = speed.ceiling(model, 2, 64, 0.2)
    assert passes > 0 and seconds >= 0.2
    assert all(torch.equal(v, weights[k]) for k, v in model.policy.state_dict().items())
    assert [s["step"] for s in model.policy.optimizer.state.values()] == adam_steps

    monkeypatch.setattr(sys, "argv", ["train_speed.py", "--iterations", "3", "--rounds", "2", "--ceiling-seconds",
                                      "0.4", "--set", "scenario=\"open\"", "--set", "n_envs=2", "--set", "n_steps=32",
                                      "--set", "batch_size=64", "--set", "torch_threads=1"])
    speed.main()
    out = json.loads(capsys.readouterr().out)
    assert len(out["rounds"]) == 2 and 0 < out["update_share"] < 1 and out["update_vs_ceiling"] > 0
    assert 0 < out["env_step_share"] < 1 - out["update_share"]  # the env step is a part of the rollout
    assert out["ceiling_ratio"] == pytest.approx(out["agent_steps_per_s"] * out["settings"]["n_epochs"]
                                                 / out["ceiling_sample_passes_per_s"])
    assert out["agent_steps_per_s"] == pytest.approx(3 * 32 * 2 * 3 / out["wall_s"])
    monkeypatch.setattr(sys, "argv", ["train_speed.py", "--iterations", "2", "--rounds", "3"])
    with pytest.raises(SystemExit) as exit_info:
        speed.main()
    assert exit_info.value.code == 2
    assert "--rounds must be between 1 and --iterations (2), got 3" in capsys.readouterr().err


def test_curriculum_moves_on_when_the_level_is_passed_and_never_lags_the_ramp():
    from fcca_mj.rl.callbacks import Curriculum
    from fcca_mj.task.env import FCCAVecEnv
    from fcca_mj.task.metrics import EpisodeMetrics

    vec = FCCAVecEnv("complex", n_envs=4, seed=0)
    vec.task.set_curriculum("obstacles")
    vec.reset()
    cur = Curriculum(vec, threshold=0.5, window=4, ramp_steps=10**9)
    cur.num_timesteps = 0
    cur._on_training_start()
    n = vec.n_agents

    def finish(successes):  # the first len(successes) envs end an episode with these outcomes
        dones = np.zeros(vec.num_envs, dtype=bool)
        infos = [{} for _ in range(vec.num_envs)]
        for e, ok in enumerate(successes):
            dones[e * n:(e + 1) * n] = True
            m = EpisodeMetrics(seed=e, success=ok, collision=not ok, robot_collision=False, obstacle_collision=not ok,
                               timeout=False, out_of_bounds=False, unstable=False, hazard_incidents=0,
                               hazard_steps=0, formation_error=0.0, formation_error_sum=0.0,
                               time_s=1.0 if ok else None, avg_accel=0.0, steps=10)
            for i in range(n):
                infos[e * n + i]["episode_metrics"] = m
        cur.locals = {"dones": dones, "infos": infos}
        cur._on_step()
        if successes:
            vec.task.reset(list(range(len(successes))))

    finish([False, False, True, False])  # 1 of 4 at level 0: stays
    assert vec.task.level == 0
    finish([True, True, True, True])  # the last 4 episodes: 4 of 4
    assert vec.task.level == 1
    assert vec.task.episode_level[:4].tolist() == [1, 1, 1, 1]
    assert sum(vec.task.episodes[0].obstacle_speed > 0) <= 1  # one obstacle active, the others parked
    finish([True, True])  # episodes that were still running at level 0 do not judge level 1
    finish([True, True])
    assert vec.task.level == 1
    cur.ramp_steps = 700
    cur.num_timesteps = 400 * n  # 400 of 700 env steps: the ramp puts 4 of 7 obstacles on
    finish([])
    assert vec.task.level == 4 and not cur.complete
    cur.num_timesteps = 700 * n
    finish([])
    assert vec.task.level == 7 and cur.complete


@pytest.mark.parametrize("curriculum,levels", [("obstacles", 3), ("distance", 10)])
def test_a_curriculum_run_ends_on_the_full_scenario_and_resumes_at_its_level(tmp_path, curriculum, levels):
    cfg = make_config(scenario="simple", total_steps=4096, eval_every=2048, curriculum=curriculum,
                      curriculum_steps=3000, **TINY)
    status = train(cfg, tmp_path / "run", progress=False)
    assert status["state"] == "finished"
    rows = (tmp_path / "run" / "train_log.csv").read_text().splitlines()
    logged = [int(r.split(",")[-1]) for r in rows[1:]]
    assert logged == sorted(logged) and logged[-1] == levels  # the last level by the ramp's end
    state = json.loads((tmp_path / "run" / "checkpoints" / "state.json").read_text())
    assert state["curriculum_level"] == levels


def test_sigterm_checkpoints_and_marks_the_run_interrupted(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "fcca_mj.cli", "train", "--reward", str(REWARDS / "goal_only"),
                             "--scenario", "open", "--total-steps", "100000", "--n-envs", "2", "--out", str(out),
                             "--quiet", "--set", "n_steps=32", "--set", "batch_size=64", "--set", "n_epochs=1"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and not (out / "status.json").exists():
        time.sleep(0.2)
    time.sleep(3)
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=60)
    status = json.loads((out / "status.json").read_text())
    assert status["state"] == "interrupted" and status["env_steps"] > 0
    assert (out / "checkpoints" / "policy.zip").exists()  # --resume can continue from here


def test_init_from_warm_starts_across_obstacle_counts(tmp_path, tiny_policy):
    """`open` (no obstacles) -> `simple` (3): the actor is copied, the critic's state input starts fresh."""
    import torch

    cfg = make_config(scenario="simple", total_steps=128, n_envs=2, n_steps=64, n_epochs=1, batch_size=128,
                      eval_every=10**6, eval_episodes=1, final_eval_episodes=1, init_from=str(tiny_policy))
    from fcca_mj.rl.train import build_model, warm_start
    from fcca_mj.task.env import FCCAVecEnv

    model = build_model(make_config(scenario="simple", n_steps=64, batch_size=64, seed=3), FCCAVecEnv("simple", n_envs=1))
    fresh = warm_start(model, tiny_policy)
    # SB3 lists the shared extractor under three names; only the critic's state-input layer differs
    assert fresh and all(name.endswith("features_extractor.critic.0.weight") for name in fresh)
    src = load_policy(tiny_policy).policy.state_dict()
    for name, value in model.policy.state_dict().items():
        if name not in fresh:
            assert torch.equal(value, src[name]), name
    assert train(cfg, tmp_path / "run", progress=False)["state"] == "finished"
    assert json.loads((tmp_path / "run" / "warm_start.json").read_text())["fresh"] == fresh


def test_init_from_a_policy_with_the_other_action_head_is_refused(tmp_path, tiny_policy):
    """The default policy bounds its mean (tanh): warm-starting it without the flag that matches would
    copy a head that then acts differently, so the start is refused, naming the setting that continues it."""
    cfg = make_config(scenario="open", total_steps=128, bounded_mean=False, init_from=str(tiny_policy), **TINY)
    with pytest.raises(TrainError, match=r"trained with bounded_mean=true; give --set bounded_mean=true"):
        train(cfg, tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()


def test_build_model_passes_the_fine_tuning_settings_to_ppo():
    from fcca_mj.rl.train import build_model
    from fcca_mj.task.env import FCCAVecEnv

    model = build_model(make_config(target_kl=0.01, n_epochs=3, encoder="deepset"), FCCAVecEnv("open", n_envs=1))
    assert model.target_kl == 0.01 and model.n_epochs == 3
    assert model.policy.features_extractor.actor.obstacles.kind == "deepset"
    with pytest.raises(TrainError, match="target_kl"):
        make_config(target_kl=-1)


@pytest.mark.parametrize("field, default, other, bad", [("ent_coef", 0.003, 0.0, -0.01), ("gamma", 0.98, 0.99, 1.5),
                                                        ("n_steps", 128, 256, 0)])
def test_the_documented_defaults_reach_ppo_and_can_be_changed(field, default, other, bad):
    from fcca_mj.rl.train import build_model
    from fcca_mj.task.env import FCCAVecEnv

    env = FCCAVecEnv("open", n_envs=1)
    assert getattr(build_model(make_config(encoder="deepset"), env), field) == default
    assert getattr(build_model(make_config(encoder="deepset", **{field: other}), env), field) == other
    with pytest.raises(TrainError, match=f"field '{field}'"):
        make_config(**{field: bad})


def test_the_default_training_steps_64_envs_and_the_option_changes_it():
    from fcca_mj.design.reward_api import load_reward
    from fcca_mj.rl.train import training_vec_env

    reward = load_reward("rewards/human")
    assert training_vec_env(make_config(), "open", reward).n_envs == 64
    assert training_vec_env(make_config(n_envs=32), "open", reward).n_envs == 32


@pytest.mark.parametrize("critic_input", ["global", "global+local"])
def test_critic_input_decides_what_the_value_reads_and_never_the_actor(critic_input):
    """global: the value ignores the local view; global+local: it reads it. The actor never reads the state."""
    import torch

    from fcca_mj.rl.train import build_model
    from fcca_mj.task.env import FCCAVecEnv

    env = FCCAVecEnv("simple", n_envs=2, seed=0)
    model = build_model(make_config(encoder="deepset", critic_input=critic_input), env)
    obs = {k: torch.as_tensor(v) for k, v in env.reset().items()}
    local = {**obs, "obstacles": obs["obstacles"] + 0.5}
    state = {**obs, "state": obs["state"] + 0.5}
    with torch.no_grad():
        value = model.policy.predict_values
        action = lambda o: model.policy.get_distribution(o).distribution.mean  # noqa: E731
        assert torch.equal(action(obs), action(state))
        assert not torch.allclose(value(obs), value(state))
        reads_local = not torch.allclose(value(obs), value(local))
    assert reads_local == (critic_input == "global+local")
    with pytest.raises(TrainError, match="critic_input"):
        make_config(critic_input="local")


def test_bounded_mean_keeps_the_mean_action_inside_the_clip_and_survives_save_and_load(tmp_path):
    import torch

    from fcca_mj.rl.policy import DeterministicActor
    from fcca_mj.rl.train import build_model
    from fcca_mj.task.env import FCCAVecEnv

    env = FCCAVecEnv("simple", n_envs=1, seed=0)
    obs = {k: torch.as_tensor(v) for k, v in env.reset().items()}
    for bounded in (False, True):
        model = build_model(make_config(encoder="deepset", bounded_mean=bounded), env)
        linear = model.policy.action_net[0] if bounded else model.policy.action_net
        with torch.no_grad():
            linear.bias.fill_(5.0)  # what a speed reward does to an unbounded mean over training
            mean = model.policy.get_distribution(obs).distribution.mean
        assert (mean.abs().max() <= 1.0) == bounded
        model.save(tmp_path / f"p{bounded}.zip")
        loaded = load_policy(tmp_path / f"p{bounded}.zip")
        assert loaded.policy.bounded_mean == bounded
        with torch.no_grad():
            assert torch.allclose(loaded.policy.get_distribution(obs).distribution.mean, mean)
            actor = DeterministicActor(loaded.policy)
            assert torch.allclose(actor(obs["agent"], obs["obstacles"], obs["obstacle_mask"]), mean.clamp(-1, 1))


def test_value_norm_learns_the_returns_scale_and_takes_the_value_loss_in_normalized_units(tmp_path):
    import torch
    import torch.nn.functional as F

    from fcca_mj.rl.train import build_model
    from fcca_mj.rl.value_norm import ValueNorm, value_normalizer
    from fcca_mj.task.env import FCCAVecEnv

    norm = ValueNorm()
    assert norm.stats() == (0.0, 1.0)  # the identity before any return is seen
    rng = np.random.default_rng(0)
    batches = [rng.normal(-6.0, 2.0, size=4096) for _ in range(3)]
    for batch in batches:
        norm.update(batch)
    mean, var = norm.stats()
    seen = np.concatenate(batches)
    assert abs(mean - seen.mean()) < 1e-3 and abs(var - seen.var()) < 1e-2 * seen.var()
    # SB3's value loss in raw units, divided by the variance (ValueNormPPO), is the loss in normalized units
    linear = torch.nn.Linear(4, 1)
    head = torch.nn.Sequential(linear, norm)
    latent, returns = torch.randn(64, 4), torch.as_tensor(rng.normal(-6.0, 2.0, size=(64, 1)), dtype=torch.float32)
    raw = F.mse_loss(returns, head(latent)) / var
    normalized = F.mse_loss((returns - mean) / var ** 0.5, linear(latent))
    assert torch.allclose(raw, normalized, rtol=1e-4)

    env = FCCAVecEnv("open", n_envs=2, seed=0)
    cfg = make_config(encoder="deepset", n_envs=2, n_steps=64, batch_size=128, n_epochs=1)
    model = build_model(cfg, env)
    model.learn(total_timesteps=2 * 64 * env.n_agents)  # one rollout, one update
    stats = value_normalizer(model.policy).stats()
    returns = model.rollout_buffer.returns
    assert stats[0] == pytest.approx(returns.mean(), rel=1e-6) and stats[1] == pytest.approx(returns.var(), rel=1e-4)
    assert model.vf_coef == 0.5  # SB3's coefficient is back after the update
    model.save(tmp_path / "p.zip")
    loaded = load_policy(tmp_path / "p.zip")  # the statistics travel in policy.zip
    assert value_normalizer(loaded.policy).stats() == stats
    obs = {k: torch.as_tensor(v) for k, v in env.reset().items()}
    with torch.no_grad():
        assert torch.allclose(loaded.policy.predict_values(obs), model.policy.predict_values(obs))
    assert value_normalizer(build_model(make_config(encoder="deepset", value_norm=False), env).policy) is None


def test_a_policy_trained_without_obstacles_evaluates_where_there_are_some(tiny_policy):
    """Deterministic evaluation runs the actor alone: the critic's state size (per obstacle count) does not matter."""
    model = load_policy(tiny_policy)
    per_seed = run_episodes(load_scenario("simple"), "planar", policy_actor(model), seeds=[0], n_per_seed=2,
                            n_envs=2, progress=False)
    assert len(per_seed[0]) == 2 and all(m.steps > 0 for m in per_seed[0])


@pytest.mark.parametrize("final_policy", ["best", "last"])
def test_final_policy_best_keeps_the_checkpoint_with_the_highest_evaluation_success(tmp_path, monkeypatch,
                                                                                   final_policy):
    import fcca_mj.rl.train as train_module

    # evaluations at 512, 1024, 1536, 2048 env steps (8 envs: the step count moves by 8) get scripted success
    real_evaluate, scripted = train_module.evaluate, [0.2, 0.6, 0.6, 0.1]

    def evaluate(*args, **kwargs):  # the final evaluation (written to eval.json) is real
        if kwargs.get("out") is not None:
            return real_evaluate(*args, **kwargs)
        return {"metrics": {"success_rate": scripted.pop(0), "collision_rate": 0.0, "avg_time_s": 1.0,
                            "formation_error": 0.1}}

    monkeypatch.setattr(train_module, "evaluate", evaluate)
    cfg = make_config(scenario="open", total_steps=2048, eval_every=512, patience=50, final_policy=final_policy,
                      **{**TINY, "final_eval_episodes": 2})
    status = train(cfg, tmp_path / "run", progress=False)
    assert scripted == [] and status["state"] == "finished"
    run = tmp_path / "run"
    params = {name: load_policy(run / name).policy.state_dict() for name in (".", "best", "checkpoints")}
    same = {name: all((params["."][k] == v).all() for k, v in p.items()) for name, p in params.items()}
    kept = json.loads((run / "eval.json").read_text())
    if final_policy == "best":  # the later of the two 0.6 evaluations, not the last policy
        assert same["best"] and not same["checkpoints"]
        assert kept["policy"] == status["policy"] == "best" and kept["policy_env_steps"] == 1536
        assert kept["best_eval_success"] == 0.6
    else:
        assert same["checkpoints"] and not same["best"]
        assert kept["policy"] == "last" and kept["policy_env_steps"] == status["env_steps"]


def test_obstacle_context_lets_the_obstacle_encoder_see_the_agents_own_motion():
    import torch

    from fcca_mj.rl.train import build_model
    from fcca_mj.task.env import FCCAVecEnv
    from fcca_mj.task.observe import AGENT_VELOCITY

    obs = {k: torch.as_tensor(v) for k, v in FCCAVecEnv("complex", n_envs=2, seed=0).reset().items()}
    moving = obs["agent"].clone()
    moving[:, AGENT_VELOCITY] += 0.5
    for context in (False, True):
        cfg = make_config(encoder="deepset", obstacle_context=context, hidden=64)
        actor = build_model(cfg, FCCAVecEnv("complex", n_envs=1)).policy.features_extractor.actor
        # what the obstacle branch alone makes of the same obstacles, for a robot at rest and one moving
        seen = [actor.obstacles(actor.obstacle_inputs(a, obs["obstacles"], obs["obstacle_mask"]), obs["obstacle_mask"])
                for a in (obs["agent"], moving)]
        assert torch.equal(seen[0], seen[1]) != context
        assert actor.out_dim == 64


def test_tensorboard_counts_env_steps_as_train_log_csv_does(tmp_path):
    """SB3 dumps its logs at its own step count, agent steps (each robot is one VecEnv entry, so three per env
    step); TensorBoard's x axis is env steps, as in train_log.csv, status.json and the progress bar."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    # rollouts of 2 envs x 64 steps = 128 env steps, an evaluation after each
    cfg = make_config(scenario="open", total_steps=256, n_envs=2, n_steps=64, n_epochs=1, batch_size=128,
                      eval_every=128, eval_episodes=1, final_eval_episodes=1, curriculum="none")
    run = tmp_path / "run"
    assert train(cfg, run, progress=False)["state"] == "finished"
    events = EventAccumulator(str(run / "tb" / "ppo_0")).Reload()
    steps = {tag: [event.step for event in events.Scalars(tag)] for tag in events.Tags()["scalars"]}
    logged = [int(row.split(",")[0]) for row in (run / "train_log.csv").read_text().splitlines()[1:]]
    assert logged == [128, 256]
    assert steps["eval/success_rate"] == logged
    assert steps["time/fps"] == [128, 256]  # one dump per rollout, the last at the env steps trained
    assert json.loads((run / "status.json").read_text())["env_steps"] == 256
    assert all(set(s) <= {128, 256} for s in steps.values()), steps
