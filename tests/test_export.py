"""ONNX export (parity, metadata, dynamic batch) and the numpy + onnxruntime runner in fcca_mj.deploy.runner."""

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from fcca_mj.cli import main
from fcca_mj.deploy.runner import (INPUT_NAMES, FormationRunner, ObsParams, OnnxActor, VelocityEstimator,
                                   build_inputs, clean_commands)
from fcca_mj.sim.kinematics import body_twist
from fcca_mj.task.fcca_task import FCCATask
from fcca_mj.task.scenario import episode_seed, load_scenario


@pytest.fixture(scope="module")
def exported(tiny_policy, tmp_path_factory):
    """The tiny policy exported through the CLI, with the scenario `complex` in its metadata."""
    d = tmp_path_factory.mktemp("onnx")
    onnx_path, rep = d / "actor.onnx", d / "export.json"
    rc = main(["export", "--policy", str(tiny_policy), "--out", str(onnx_path), "--scenario", "complex",
               "--json", str(rep)])
    assert rc == 0
    return onnx_path, json.loads(rep.read_text())


def test_export_parity_metadata_and_latency(exported):
    path, rep = exported
    assert rep["schema"] == "fcca-mj/export/v1"
    assert rep["parity_passed"] and rep["max_abs_diff"] <= 1e-5
    assert set(rep["parity"]) == {"random", "rollout"} and rep["parity"]["rollout"]["rows"] > 0
    lat = rep["latency_per_decision"]
    assert lat["robots"] == 3 and 0 < lat["onnxruntime"]["median_us"] < 1e5
    import onnx

    model = onnx.load(str(path))
    onnx.checker.check_model(model)
    assert [i.name for i in model.graph.input] == list(INPUT_NAMES)
    assert [o.name for o in model.graph.output] == ["action"]
    for i in model.graph.input:  # dynamic batch axis
        assert i.type.tensor_type.shape.dim[0].dim_param == "batch"
    actor = OnnxActor(path)
    cfg = load_scenario("complex")
    assert actor.params == ObsParams.from_scenario(cfg)
    for b in (1, 3, 17):  # any batch size runs
        from fcca_mj.deploy.export import sample_observations

        a = actor(sample_observations(3, b, seed=b))
        assert a.shape == (b, 2) and np.all(np.abs(a) <= 1.0)


def test_export_refuses_failed_parity(tiny_policy, tmp_path):
    from fcca_mj.deploy.export import ExportError, export_onnx

    with pytest.raises(ExportError, match="parity"):
        export_onnx(tiny_policy, tmp_path / "a.onnx", n_random=8, n_rollout=0, latency_runs=5, tolerance=-1.0)


@pytest.mark.parametrize("tier", ["planar", "wheeled"])
def test_build_inputs_equal_task_policy_obs(tier):
    """runner.build_inputs (numpy only) gives exactly the task's actor inputs for the same state."""
    cfg = load_scenario("complex")
    task = FCCATask(cfg, tier, n_envs=2, seed=3)
    task.reset()
    params = ObsParams.from_scenario(cfg)
    rng = np.random.default_rng(0)
    for _ in range(8):
        task.step(rng.uniform(-1, 1, (2, 3, 2)))
        s = task.sim
        ours = build_inputs(s.robot_pos(), s.robot_vel(), task.goals, s.obstacle_pos(), s.obstacle_vel(), params)
        theirs = task.policy_obs()
        for k in INPUT_NAMES:
            assert ours[k].dtype == np.float32
            np.testing.assert_array_equal(ours[k], theirs[k])


def test_runner_reproduces_torch_actions_from_raw_positions(tiny_policy, exported):
    """One planar episode driven by the torch policy; the runner, fed the same states, gives the same actions.

    (a) positions + true velocities -> model.predict's actions (<= 1e-5);
    (b) positions only -> velocities differenced by the runner; the torch actor on those same inputs agrees,
        and the differenced velocities track the true ones.
    """
    import torch

    from fcca_mj.rl.policy import DeterministicActor
    from fcca_mj.rl.train import load_policy

    path, _ = exported
    model = load_policy(tiny_policy)
    net = DeterministicActor(model.policy).eval()
    state_dim = model.observation_space["state"].shape[0]  # trained on `open`: the critic's state has no obstacles

    def torch_act(task):  # SB3's own deterministic path; the critic's input is not used for actions
        obs = {k: v.reshape(-1, *v.shape[2:]) for k, v in task.policy_obs().items() if k != "state"}
        obs["state"] = np.zeros((len(obs["agent"]), state_dim), dtype=np.float32)
        return model.predict(obs, deterministic=True)[0].reshape(task.n_envs, task.n, 2)

    cfg = load_scenario("complex")
    task = FCCATask(cfg, "planar", n_envs=1)
    task.reset([0], [episode_seed(0, 0)])
    with_vel = FormationRunner(path, task.goals[0])
    from_pos = FormationRunner(path, task.goals[0])
    est = VelocityEstimator(cfg.dt)
    worst_a = worst_b = 0.0
    vel_err = []
    for _ in range(40):
        s = task.sim
        pos, opos = s.robot_pos()[0].copy(), s.obstacle_pos()[0].copy()
        ref = torch_act(task)[0]
        cmd = with_vel.act(pos, s.robot_vel()[0], opos, s.obstacle_vel()[0])
        worst_a = max(worst_a, float(np.abs(with_vel.last_actions - ref).max()))
        np.testing.assert_allclose(cmd, task.clean_actions(ref[None])[0][0], atol=1e-5 * cfg.max_speed)
        cmd_b = from_pos.step(pos, opos)
        assert cmd_b.shape == (3, 2)
        inputs = from_pos.last_inputs  # built from the runner's differenced velocities
        with torch.no_grad():
            tb = net(*(torch.as_tensor(inputs[k][0]) for k in INPUT_NAMES)).numpy()
        worst_b = max(worst_b, float(np.abs(from_pos.last_actions - tb).max()))
        vel = est.update(pos[None])
        np.testing.assert_allclose(inputs["agent"][0][:, 3:5], vel[0] / cfg.max_speed, atol=1e-6)
        if task.step_count[0] > 0:
            vel_err.append(np.abs(vel[0] - s.robot_vel()[0]).max())
        task.step(ref[None])
    assert worst_a <= 1e-5 and worst_b <= 1e-5
    # differenced (decision-average) vs instantaneous velocity: close, not equal (acceleration within a decision)
    assert np.median(vel_err) < 0.1


def test_runner_safety_paths(exported):
    path, _ = exported
    cfg = load_scenario("complex")
    ep = cfg.sample(0)
    runner = FormationRunner(path, ep.goals, speed_limit=0.5)
    cmd = runner.step(ep.starts, ep.obstacle_start, stamp=0.0)
    assert cmd.shape == (3, 2) and np.all(np.linalg.norm(cmd, axis=1) <= 0.5 + 1e-9)
    assert runner.last_status == "ok"
    lost = ep.starts.copy()
    lost[1] = np.nan
    assert np.all(runner.step(lost, ep.obstacle_start, stamp=0.1) == 0) and runner.last_status == "lost"
    # a lost obstacle marker drops that obstacle only; no obstacles at all also works
    opos = ep.obstacle_start.copy()
    opos[0] = np.nan
    assert np.isfinite(runner.step(ep.starts, opos, stamp=0.2)).all()
    assert np.isfinite(runner.step(ep.starts, None, stamp=0.3)).all()
    with pytest.raises(ValueError, match="goals"):
        runner.reset(np.zeros((2, 2)))
    # commands as FCCATask.clean_actions: NaN -> 0, components clipped to [-1, 1], norm capped at 1, x max_speed
    c = clean_commands(np.array([[np.nan, 1.0], [3.0, 4.0], [0.3, -0.4]]), 1.25)
    np.testing.assert_allclose(c, [[0.0, 1.25], [1.25 / np.sqrt(2), 1.25 / np.sqrt(2)], [0.375, -0.5]])
    # world -> body: a robot yawed +90 deg commanded +x in the world moves along its -y
    tw = body_twist(np.array([[1.0, 0.0]]), np.array([np.pi / 2]))
    np.testing.assert_allclose(tw[0, :2], [0.0, -1.0], atol=1e-12)
    assert tw[0, 2] == pytest.approx(-2.0)  # yaw hold, capped at 2 rad/s


def test_velocity_estimator_uses_stamps_and_filter():
    est = VelocityEstimator(0.1)
    assert np.all(est.update(np.zeros((1, 1, 2)), stamp=0.0) == 0)
    v = est.update(np.array([[[0.2, 0.0]]]), stamp=0.2)  # a late sample: 0.2 m in 0.2 s
    np.testing.assert_allclose(v, [[[1.0, 0.0]]])
    ema = VelocityEstimator(0.1, alpha=0.5)
    ema.update(np.zeros((1, 1, 2)))
    np.testing.assert_allclose(ema.update(np.array([[[0.1, 0.0]]])), [[[0.5, 0.0]]])


def test_deploy_imports_without_torch_or_mujoco(exported):
    """The runner needs numpy + onnxruntime only: import and run it with the rest of the stack blocked."""
    path, _ = exported
    code = textwrap.dedent(f"""
        import sys
        for name in ("torch", "mujoco", "stable_baselines3", "gymnasium", "pydantic"):
            sys.modules[name] = None  # any import of them raises ImportError
        import numpy as np
        import fcca_mj.deploy.runner as d
        goals = np.array([[4.0, 6.0], [6.0, 6.0], [5.0, 7.732]])
        r = d.FormationRunner({str(path)!r}, goals)
        cmd = r.step(np.array([[-5.0, -5.0], [-5.0, -4.0], [-5.0, -3.0]]), np.array([[0.0, 0.0], [2.0, 1.0]]))
        cmd = r.step(np.array([[-4.9, -5.0], [-4.9, -4.0], [-4.9, -3.0]]), np.array([[0.0, 0.1], [2.0, 1.0]]))
        assert cmd.shape == (3, 2) and np.isfinite(cmd).all()
        heavy = sorted(m for m in sys.modules if m.split(".")[0] in ("torch", "mujoco") and sys.modules[m] is not None)
        assert not heavy, heavy
        print("ok", cmd.tolist())
    """)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("ok")


def test_export_of_the_papers_lstm_network_keeps_parity(tmp_path):
    from fcca_mj.deploy.export import export_onnx
    from fcca_mj.rl.train import build_model, make_config
    from fcca_mj.task.env import FCCAVecEnv

    build_model(make_config(scenario="simple", encoder="lstm"), FCCAVecEnv("simple", n_envs=1)).save(tmp_path / "p.zip")
    report = export_onnx(tmp_path / "p.zip", tmp_path / "a.onnx", n_random=64, n_rollout=10, latency_runs=5)
    assert report["parity_passed"] and report["max_abs_diff"] < 1e-4


def test_export_of_the_from_scratch_options_keeps_parity(tmp_path):
    """Bounded mean, the agent-specific critic, the obstacle context, a narrower actor: ONNX matches torch."""
    from fcca_mj.deploy.export import export_onnx
    from fcca_mj.rl.train import build_model, make_config
    from fcca_mj.task.env import FCCAVecEnv

    cfg = make_config(scenario="simple", encoder="deepset", bounded_mean=True, critic_input="global+local",
                      obstacle_context=True, hidden=64)
    build_model(cfg, FCCAVecEnv("simple", n_envs=1)).save(tmp_path / "policy.zip")
    report = export_onnx(tmp_path / "policy.zip", tmp_path / "a.onnx", n_random=64, n_rollout=10, latency_runs=5)
    assert report["parity_passed"] and report["max_abs_diff"] < 1e-4


def test_export_of_a_discrete_policy_gives_the_grid_velocity_and_stops_at_the_goal(tmp_path):
    """The paper's 18 x 5 actions: the exported actor outputs the most likely cell's velocity, 0 at the goal."""
    import torch

    from fcca_mj.deploy.export import export_onnx
    from fcca_mj.rl.policy import DeterministicActor
    from fcca_mj.rl.train import build_model, make_config
    from fcca_mj.task.actions import SPEED_FRACTIONS
    from fcca_mj.task.env import FCCAVecEnv
    from fcca_mj.task.observe import GOAL_DISTANCE_FEATURE, NEAR_SCALE

    cfg = make_config(scenario="simple", encoder="deepset", action_space="discrete")
    model = build_model(cfg, FCCAVecEnv("simple", n_envs=1, action_kind="discrete"))
    model.save(tmp_path / "policy.zip")
    report = export_onnx(tmp_path / "policy.zip", tmp_path / "a.onnx", n_random=64, n_rollout=10, latency_runs=5)
    assert report["parity_passed"] and report["max_abs_diff"] < 1e-4
    net = DeterministicActor(model.policy)
    obs = {k: torch.as_tensor(v) for k, v in FCCAVecEnv("simple", n_envs=4).reset().items()}
    far = net(obs["agent"], obs["obstacles"], obs["obstacle_mask"])
    speeds = torch.as_tensor(SPEED_FRACTIONS, dtype=torch.float32)
    assert ((far.norm(dim=-1)[:, None] - speeds[None]).abs().min(dim=1).values < 1e-5).all()  # a grid speed each
    near = obs["agent"].clone()
    near[:, GOAL_DISTANCE_FEATURE] = 0.2 / NEAR_SCALE  # inside the 0.3 m tolerance
    assert (net(near, obs["obstacles"], obs["obstacle_mask"]) == 0).all()


def test_stochastic_evaluation_of_a_discrete_policy_commands_grid_velocities():
    from fcca_mj.rl.evaluate import policy_actor
    from fcca_mj.rl.train import build_model, make_config
    from fcca_mj.task.actions import SPEED_FRACTIONS
    from fcca_mj.task.env import FCCAVecEnv
    from fcca_mj.task.fcca_task import FCCATask
    from fcca_mj.task.scenario import load_scenario

    model = build_model(make_config(scenario="open", action_space="discrete"),
                        FCCAVecEnv("open", n_envs=1, action_kind="discrete"))
    task = FCCATask(load_scenario("open"), n_envs=4, seed=0)
    task.reset()
    speeds = np.linalg.norm(policy_actor(model, deterministic=False)(task), axis=-1)
    assert np.abs(speeds[..., None] - SPEED_FRACTIONS).min(-1).max() < 1e-9  # far from the goals: a grid speed
