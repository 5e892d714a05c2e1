"""Export the deployable actor (`policy.DeterministicActor`) to ONNX and check it.

`export_onnx(policy, out)`:

1. loads the SB3 policy and wraps its actor half: local observation -> mean action in [-1, 1];
2. exports it with inputs `agent` (B, A), `obstacles` (B, K, 5), `obstacle_mask` (B, K) and output
   `action` (B, 2), the batch axis dynamic (one row per robot: B = 3 for one team decision);
3. writes the observation parameters the runner needs (`runner.ObsParams`: max speed, radii,
   formation, decision period) into the file's metadata, so the .onnx is self-describing;
4. checks parity with torch through onnxruntime on sampled observations (random ones and ones
   visited by the policy itself in a short planar rollout): max |onnx - torch| <= 1e-5;
5. measures the per-decision latency (one team of N robots, one thread) of onnxruntime and torch.

The training run's `config.json` (next to `policy.zip`) names the scenario whose parameters go
into the metadata; `scenario=` overrides it.
"""

from __future__ import annotations

import json
import time
import warnings
from pathlib import Path

import numpy as np

from fcca_mj.deploy.runner import INPUT_NAMES, METADATA_KEY, OUTPUT_NAME, ObsParams, OnnxActor, build_inputs
from fcca_mj.task.observe import K_OBSTACLES, OBSTACLE_FEATURES, agent_feature_size

SCHEMA = "fcca-mj/export/v1"
PARITY_TOL = 1e-5
OPSET = 17


class ExportError(RuntimeError):
    """Export or its parity check failed."""


def sample_observations(n_robots: int, n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """n random actor inputs shaped like `observe.policy_inputs`: valid slots first, padding zeroed."""
    rng = np.random.default_rng(seed)
    a = agent_feature_size(n_robots)
    agent = rng.normal(0.0, 0.5, (n, a)).astype(np.float32)
    agent[:, 2] = np.abs(agent[:, 2])  # goal distance
    agent[:, 5] = rng.uniform(0.0, 4.0, n)  # formation error, capped at 4 in training
    n_valid = rng.integers(0, K_OBSTACLES + 1, n)
    mask = (np.arange(K_OBSTACLES)[None] < n_valid[:, None]).astype(np.float32)
    obstacles = rng.normal(0.0, 0.5, (n, K_OBSTACLES, OBSTACLE_FEATURES)).astype(np.float32)
    obstacles[..., 4] = rng.uniform(0.0, 1.0, (n, K_OBSTACLES))
    obstacles *= mask[..., None]
    return {"agent": agent, "obstacles": obstacles, "obstacle_mask": mask}


def rollout_observations(cfg, act, n_decisions: int = 60, n_envs: int = 2, seed: int = 0) -> dict[str, np.ndarray]:
    """Actor inputs visited by `act` in a short planar rollout of cfg (realistic correlations)."""
    from fcca_mj.deploy.runner import flat_act
    from fcca_mj.task.fcca_task import FCCATask
    from fcca_mj.task.scenario import episode_seed

    task = FCCATask(cfg, "planar", n_envs=n_envs)
    task.reset(range(n_envs), [episode_seed(seed, k) for k in range(n_envs)])
    params = ObsParams.from_scenario(cfg)
    rows: dict[str, list] = {k: [] for k in INPUT_NAMES}
    s = task.sim
    for _ in range(n_decisions):
        inputs = build_inputs(s.robot_pos(), s.robot_vel(), task.goals, s.obstacle_pos(), s.obstacle_vel(), params)
        for k in INPUT_NAMES:
            rows[k].append(inputs[k].reshape(-1, *inputs[k].shape[2:]))
        _, _, term, trunc, _ = task.step(flat_act(act, inputs))
        done = np.flatnonzero(term | trunc)
        if len(done):
            task.reset(done, [episode_seed(seed + 1, int(i)) for i in done])
    return {k: np.concatenate(v) for k, v in rows.items()}


def _latency_us(fn, runs: int) -> dict:
    for _ in range(min(20, runs)):
        fn()
    ts = np.empty(runs)
    for i in range(runs):
        t0 = time.perf_counter()
        fn()
        ts[i] = time.perf_counter() - t0
    ts *= 1e6
    return {"median_us": float(np.median(ts)), "p90_us": float(np.percentile(ts, 90)),
            "p99_us": float(np.percentile(ts, 99)), "runs": runs}


def export_onnx(policy: str | Path, out: str | Path, *, scenario: str | None = None, opset: int = OPSET,
                n_random: int = 512, n_rollout: int = 60, latency_runs: int = 300, seed: int = 0,
                tolerance: float = PARITY_TOL) -> dict:
    """Export, check parity, time it; returns the export report. Raises ExportError if parity fails."""
    import onnx
    import torch

    from fcca_mj.deploy.sim2sim import policy_scenario
    from fcca_mj.task.scenario import load_scenario

    torch.set_num_threads(1)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    scen_name = scenario or policy_scenario(policy) or "complex"
    cfg = load_scenario(scen_name)
    from fcca_mj.rl.policy import TorchActor
    from fcca_mj.rl.train import load_policy

    model = load_policy(policy)
    torch_act = TorchActor(model.policy)
    net = torch_act.net
    a_dim = model.observation_space["agent"].shape[0]
    if a_dim != agent_feature_size(cfg.n_robots):
        raise ExportError(f"the policy's agent input has {a_dim} features, scenario {scen_name!r} with "
                          f"{cfg.n_robots} robots gives {agent_feature_size(cfg.n_robots)}: pass --scenario")
    params = ObsParams.from_scenario(cfg)

    dummy = {k: torch.as_tensor(v) for k, v in sample_observations(cfg.n_robots, 2, seed).items()}
    tmp = out.with_name(f".{out.name}.tmp")
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        # the TorchScript exporter warns about LSTM + dynamic batch with implicit (zero) initial states; the
        # parity check below runs several batch sizes, which is what that warning is about
        warnings.simplefilter("ignore")
        try:
            torch.onnx.export(net, tuple(dummy[k] for k in INPUT_NAMES), str(tmp), input_names=list(INPUT_NAMES),
                              output_names=[OUTPUT_NAME], opset_version=opset, dynamo=False,
                              dynamic_axes={k: {0: "batch"} for k in (*INPUT_NAMES, OUTPUT_NAME)})
        except Exception as err:  # e.g. a future torch without the TorchScript exporter
            tmp.unlink(missing_ok=True)
            raise ExportError(f"torch.onnx.export (TorchScript exporter, torch {torch.__version__}) failed: {err}; "
                              f"the dynamo exporter needs `pip install onnxscript`") from err
    proto = onnx.load(str(tmp))
    meta = proto.metadata_props.add()
    meta.key, meta.value = METADATA_KEY, params.to_json()
    src = proto.metadata_props.add()
    src.key, src.value = "fcca_mj_source", str(policy)
    proto.doc_string = ("fcca-mj deterministic actor: local observation of one robot -> desired world velocity "
                        "/ max_speed in [-1, 1]^2 (cap the norm at 1; see fcca_mj/deploy/runner.py)")
    onnx.checker.check_model(proto)
    onnx.save(proto, str(tmp))
    tmp.replace(out)
    export_s = time.perf_counter() - t0

    ort_actor = OnnxActor(out, threads=1)
    samples = {"random": sample_observations(cfg.n_robots, n_random, seed)}
    if n_rollout:
        samples["rollout"] = rollout_observations(cfg, torch_act, n_rollout, seed=seed)
    parity = {}
    for tag, obs in samples.items():
        worst = 0.0
        for b in (1, cfg.n_robots, len(obs["agent"])):  # dynamic batch: single row, one team, everything
            part = {k: v[:b] for k, v in obs.items()}
            worst = max(worst, float(np.abs(ort_actor(part) - torch_act(part)).max()))
        parity[tag] = {"rows": int(len(obs["agent"])), "max_abs_diff": worst}
    max_diff = max(p["max_abs_diff"] for p in parity.values())

    team = {k: v[:cfg.n_robots] for k, v in samples["random"].items()}
    report = {
        "schema": SCHEMA,
        "policy": str(policy),
        "onnx": str(out),
        "bytes": out.stat().st_size,
        "opset": opset,
        "scenario": scen_name,
        "params": {k: v for k, v in json.loads(params.to_json()).items() if k != "schema"},
        "inputs": {i.name: i.shape for i in ort_actor.session.get_inputs()},
        "output": {o.name: o.shape for o in ort_actor.session.get_outputs()},
        "parity": parity,
        "max_abs_diff": max_diff,
        "tolerance": tolerance,
        "parity_passed": bool(max_diff <= tolerance),
        "latency_per_decision": {
            "robots": cfg.n_robots,
            "onnxruntime": _latency_us(lambda: ort_actor(team), latency_runs),
            "torch": _latency_us(lambda: torch_act(team), latency_runs),
        },
        "export_s": export_s,
    }
    if not report["parity_passed"]:
        raise ExportError(f"ONNX/torch parity failed: max |diff| {max_diff:.3g} > {tolerance:g} ({parity})")
    return report


def format_export(report: dict) -> str:
    lat = report["latency_per_decision"]
    o, t = lat["onnxruntime"], lat["torch"]
    par = ", ".join(f"{k} {v['rows']} rows {v['max_abs_diff']:.2e}" for k, v in report["parity"].items())
    return "\n".join([
        f"exported {report['policy']} -> {report['onnx']} ({report['bytes'] / 1024:.0f} KiB, opset {report['opset']}, "
        f"scenario {report['scenario']}, max_speed {report['params']['max_speed']} m/s)",
        f"  inputs {report['inputs']} -> {report['output']}",
        f"  parity (max |onnx - torch|): {par} -> {'ok' if report['parity_passed'] else 'FAIL'} "
        f"(tolerance {report['tolerance']:g})",
        f"  latency per decision ({lat['robots']} robots, 1 thread): onnxruntime median {o['median_us']:.0f} us, "
        f"p99 {o['p99_us']:.0f} us; torch median {t['median_us']:.0f} us, p99 {t['p99_us']:.0f} us",
    ])
