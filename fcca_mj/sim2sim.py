"""The pre-deployment check: the same episodes in the `planar` (training) and `wheeled` tiers.

The reference is the policy as trained: the `planar` tier with true observations.
The candidate is the `wheeled` tier (240 Hz wheels, friction, torque limits)
with the perturbations a real deployment adds (`Perturbation`): motion-capture
position noise, velocities differenced from those positions, control latency,
mass and friction errors. Both run exactly the same episodes
(`evaluate.episode_seed(seed, k)`, k = 0..episodes-1), so the differences are
paired, episode by episode.

The gate (`Thresholds`, docs/deployment.md says why these numbers): success may
drop by at most 5 percentage points and the mean formation error may rise by at
most 25 %. `run_sim2sim` returns the report; the CLI prints the verdict and exits
0 (pass) or 1 (fail), so a deployment script can branch on it.

Observation perturbations are an actor wrapper (`MeasuredActor`): it rebuilds
the actor's inputs from perturbed measurements with `deploy.build_inputs` (the
same code the robot runs) instead of reading `FCCATask.policy_obs()`; FCCATask
itself is untouched. Latency is an action queue of `latency` decisions (zeros,
i.e. "stand still", until the first action comes out). Mass and friction scale
the wheeled tier's compiled model (`body_mass`/`body_inertia` of the robots,
`geom_friction` of every geom), which is then handed to the batch again.
Scenario-level changes (`max_speed`, `time_limit`) define the task and apply to
both tiers.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from fcca_mj.deploy import ObsParams, VelocityEstimator, build_inputs, flat_act
from fcca_mj.evaluate import episode_seed, run_episodes
from fcca_mj.metrics import EpisodeMetrics, eval_report, git_revision
from fcca_mj.scenario import ScenarioConfig, make_scenario
from fcca_mj.task import FCCATask

SCHEMA = "fcca-mj/sim2sim/v1"
ActFn = Callable[[dict], np.ndarray]  # inputs (B, ...) -> actions (B, 2)

COMPARED = ("success_rate", "collision_rate", "timeout_rate", "hazard_incidents", "formation_error",
            "formation_error_sum", "avg_time_s", "avg_accel")


class Sim2SimError(ValueError):
    """Bad perturbation or threshold input; the message names the key."""


@dataclass
class Perturbation:
    """What the real deployment adds to the candidate (wheeled) run. Defaults: none."""

    pos_noise: float = 0.0  # std of motion-capture position noise [m], robots and obstacles, per axis
    diff_velocity: bool = False  # velocities differenced from the (noisy) positions instead of the true ones
    velocity_filter: float = 1.0  # exponential filter weight of the newest differenced velocity (1: raw)
    latency: int = 0  # decisions (0.1 s each) between the observation and the action taking effect
    mass_scale: float = 1.0  # robots' body masses and inertias (wheeled tier)
    friction_scale: float = 1.0  # sliding friction of every geom, floor included (wheeled tier)
    max_speed: float | None = None  # scenario speed cap [m/s], both tiers (0.5 for the real robots)
    time_limit: float | None = None  # scenario episode limit [s], both tiers
    noise_seed: int = 0  # measurement noise is drawn per episode from (noise_seed, episode seed)

    def __post_init__(self):
        checks = [("pos_noise", self.pos_noise >= 0), ("velocity_filter", 0 < self.velocity_filter <= 1),
                  ("latency", self.latency >= 0), ("mass_scale", self.mass_scale > 0),
                  ("friction_scale", self.friction_scale > 0),
                  ("max_speed", self.max_speed is None or self.max_speed > 0),
                  ("time_limit", self.time_limit is None or self.time_limit > 0)]
        for name, ok in checks:
            if not ok:
                raise Sim2SimError(f"perturbation {name}={getattr(self, name)!r} is out of range")

    @property
    def observes(self) -> bool:
        """True when the observations differ from the task's own."""
        return self.pos_noise > 0 or self.diff_velocity

    @property
    def physics(self) -> bool:
        return self.mass_scale != 1.0 or self.friction_scale != 1.0

    @classmethod
    def parse(cls, items: Sequence[str] | None) -> "Perturbation":
        """From CLI items `key=value` (e.g. `pos_noise=0.005 diff_velocity=1 latency=2`)."""
        kinds = {f.name: f.type for f in fields(cls)}
        kw: dict = {}
        for item in items or []:
            key, sep, value = item.partition("=")
            key = key.strip().replace("-", "_")
            if not sep or key not in kinds:
                raise Sim2SimError(f"--perturb {item!r}: expected key=value with key one of {', '.join(kinds)}")
            try:
                if key == "diff_velocity":
                    if value.lower() not in ("1", "0", "true", "false", "yes", "no", "on", "off"):
                        raise ValueError(value)
                    kw[key] = value.lower() in ("1", "true", "yes", "on")
                elif key in ("latency", "noise_seed"):
                    kw[key] = int(value)
                elif value.lower() in ("none", "") and key in ("max_speed", "time_limit"):
                    kw[key] = None
                else:
                    kw[key] = float(value)
            except ValueError:
                raise Sim2SimError(f"--perturb {item!r}: {value!r} is not a valid value for {key}") from None
        return cls(**kw)


@dataclass
class Thresholds:
    """The gate. success_drop in rate units (0.05 = 5 points); formation_rise relative (0.25 = +25 %)."""

    success_drop: float = 0.05
    formation_rise: float = 0.25
    min_success: float | None = None  # optional absolute floor on the candidate's success rate


# ------------------------------------------------------------------------------------- actors


def load_actor(path: str | Path) -> tuple[ActFn, str, ObsParams | None]:
    """A deterministic actor from a policy (.zip or run directory, torch) or an exported .onnx file.

    Returns (act, name, params): params are the ONNX file's ObsParams, None for a torch policy.
    """
    p = Path(path)
    if p.suffix == ".onnx":
        from fcca_mj.deploy import OnnxActor

        actor = OnnxActor(p)
        return actor, f"onnx:{p.name}", actor.params
    from fcca_mj.policy import TorchActor
    from fcca_mj.train import load_policy

    return TorchActor(load_policy(p).policy), f"ppo:{p.parent.name if p.suffix == '.zip' else p.name}", None


def policy_scenario(path: str | Path) -> str | None:
    """The scenario a policy was trained on, from its run's config.json (None if unknown)."""
    import json

    p = Path(path)
    config = p / "config.json" if p.is_dir() else p.parent / "config.json"
    try:
        return json.loads(config.read_text()).get("scenario")
    except (OSError, ValueError, AttributeError):
        return None


class MeasuredActor:
    """An `evaluate.Actor` that acts on perturbed measurements, with an optional action queue.

    Each call (one decision, all envs): measure positions (+ noise), velocities (true, or
    differenced from the measured positions), rebuild the inputs with `deploy.build_inputs`,
    run `act`, and return the action queued `latency` decisions ago.
    """

    def __init__(self, act: ActFn, params: ObsParams, pert: Perturbation | None = None):
        self.act, self.params = act, params
        self.pert = pert or Perturbation()
        self._rvel = VelocityEstimator(params.dt, self.pert.velocity_filter)
        self._ovel = VelocityEstimator(params.dt, self.pert.velocity_filter)
        self._rng: list[np.random.Generator | None] = []
        self._queue: np.ndarray | None = None

    def _start(self, task: FCCATask, ids: np.ndarray) -> None:
        """Episodes in env slots `ids` have just begun: fresh noise streams, no velocity history, empty queue."""
        for i in ids:
            self._rng[i] = np.random.default_rng([self.pert.noise_seed, int(task.episodes[i].seed)])
        self._rvel.reset(ids)
        self._ovel.reset(ids)
        if self._queue is not None:
            self._queue[ids] = 0.0

    def inputs(self, task: FCCATask) -> dict[str, np.ndarray]:
        sim, pert = task.sim, self.pert
        if len(self._rng) != task.n_envs:
            self._rng = [None] * task.n_envs
        fresh = np.flatnonzero(task.step_count == 0)  # run_episodes resets a slot right before its first decision
        if len(fresh):
            self._start(task, fresh)
        pos, opos = sim.robot_pos().copy(), sim.obstacle_pos().copy()
        if pert.pos_noise > 0:
            for i, rng in enumerate(self._rng):
                pos[i] += rng.normal(0.0, pert.pos_noise, pos[i].shape)
                opos[i] += rng.normal(0.0, pert.pos_noise, opos[i].shape)
        if pert.diff_velocity:
            vel = self._rvel.update(pos)
            ovel = self._ovel.update(opos) if opos.shape[1] else np.zeros_like(opos)
        else:
            vel, ovel = sim.robot_vel(), sim.obstacle_vel()
        return build_inputs(pos, vel, task.goals, opos, ovel, self.params)

    def __call__(self, task: FCCATask) -> np.ndarray:
        actions = flat_act(self.act, self.inputs(task))
        d = self.pert.latency
        if d == 0:
            return actions
        if self._queue is None:
            self._queue = np.zeros((task.n_envs, d, task.n, 2))
            # episodes that started before the queue existed also start from "stand still"
        out = self._queue[:, 0].copy()
        self._queue[:, :-1] = self._queue[:, 1:]
        self._queue[:, -1] = actions
        return out


def apply_physics(task: FCCATask, pert: Perturbation) -> dict:
    """Scale the wheeled model's robot masses and floor friction in place; returns what changed."""
    if not pert.physics:
        return {}
    if task.tier != "wheeled":
        raise Sim2SimError("mass_scale and friction_scale apply to the wheeled tier only")
    import mujoco

    sim = task.sim
    m = sim.model
    bodies = np.array([b for b in range(m.nbody) if m.body(b).name.startswith("robot")], dtype=int)
    before = float(m.body_mass[bodies].sum()) / max(task.n, 1)
    m.body_mass[bodies] *= pert.mass_scale
    m.body_inertia[bodies] *= pert.mass_scale
    m.geom_friction[:, 0] *= pert.friction_scale
    mujoco.mj_setConst(m, mujoco.MjData(m))
    sim.batch.set_models(m)  # the batch steps a copy of the model: hand it the edited one
    return {"robot_mass_kg": [before, before * pert.mass_scale], "friction_scale": pert.friction_scale}


# ------------------------------------------------------------------------------------- the check


def scenario_for(cfg: ScenarioConfig, pert: Perturbation) -> ScenarioConfig:
    over = {k: v for k, v in (("max_speed", pert.max_speed), ("time_limit", pert.time_limit)) if v is not None}
    return make_scenario({**cfg.model_dump(), **over}, source=f"scenario {cfg.name!r} with perturbation") \
        if over else cfg


def run_tier(cfg: ScenarioConfig, tier: str, act: ActFn, pert: Perturbation, seed: int, episodes: int,
             n_envs: int = 16, progress: bool = True, name: str = "policy") -> tuple[dict, list[EpisodeMetrics]]:
    """One tier's episodes through `MeasuredActor`; returns (eval report, episode metrics in order)."""
    params = ObsParams.from_scenario(cfg)
    actor = MeasuredActor(act, params, pert)
    physics: dict = {}
    t0 = time.perf_counter()
    if pert.physics:
        import fcca_mj.evaluate as ev

        class _Task(FCCATask):  # the physics perturbation, applied right after the sim is built
            def __init__(self, *a, **kw):
                super().__init__(*a, **kw)
                physics.update(apply_physics(self, pert))

        # run_episodes builds its own task and offers no factory argument: swap the class it calls for
        # the duration of this call (see docs/deployment.md, "open points", for the hook that would replace it)
        orig, ev.FCCATask = ev.FCCATask, _Task
        try:
            per_seed = run_episodes(cfg, tier, actor, [seed], episodes, n_envs=n_envs, progress=progress)
        finally:
            ev.FCCATask = orig
    else:
        per_seed = run_episodes(cfg, tier, actor, [seed], episodes, n_envs=n_envs, progress=progress)
    wall = time.perf_counter() - t0
    report = eval_report(scenario=cfg.name, tier=tier, controller=name, seeds=[seed], episodes_per_seed=episodes,
                         per_seed=per_seed, wall_time_s=wall,
                         extra={"perturbation": asdict(pert), "physics": physics})
    return report, per_seed[seed]


def _paired(ref: list[EpisodeMetrics], cand: list[EpisodeMetrics], n_boot: int = 2000) -> dict:
    """Episode-by-episode comparison, with bootstrap 95 % intervals of the two gated quantities."""
    rs = np.array([e.success for e in ref], dtype=float)
    cs = np.array([e.success for e in cand], dtype=float)
    rf = np.array([e.formation_error for e in ref])
    cf = np.array([e.formation_error for e in cand])
    rng = np.random.default_rng(0)
    idx = rng.integers(0, len(rs), size=(n_boot, len(rs)))
    drop = rs[idx].mean(1) - cs[idx].mean(1)
    rise = cf[idx].mean(1) / np.maximum(rf[idx].mean(1), 1e-3) - 1.0
    return {
        "both_succeed": int(((rs == 1) & (cs == 1)).sum()),
        "planar_only": int(((rs == 1) & (cs == 0)).sum()),
        "wheeled_only": int(((rs == 0) & (cs == 1)).sum()),
        "neither": int(((rs == 0) & (cs == 0)).sum()),
        "success_drop_ci95": [float(np.percentile(drop, 2.5)), float(np.percentile(drop, 97.5))],
        "formation_rise_ci95": [float(np.percentile(rise, 2.5)), float(np.percentile(rise, 97.5))],
    }


def judge(ref: dict, cand: dict, thr: Thresholds) -> list[dict]:
    """The gate's checks from the two metric tables."""
    drop = ref["success_rate"] - cand["success_rate"]
    rise = cand["formation_error"] / max(ref["formation_error"], 1e-3) - 1.0
    checks = [
        {"name": "success_drop", "value": drop, "limit": thr.success_drop,
         "passed": bool(drop <= thr.success_drop + 1e-12),
         "text": f"success {100 * ref['success_rate']:.1f} % -> {100 * cand['success_rate']:.1f} % "
                 f"(drop {100 * drop:+.1f} points, limit {100 * thr.success_drop:.1f})"},
        {"name": "formation_rise", "value": rise, "limit": thr.formation_rise,
         "passed": bool(rise <= thr.formation_rise + 1e-12),
         "text": f"formation error {ref['formation_error']:.4f} -> {cand['formation_error']:.4f} "
                 f"({100 * rise:+.1f} %, limit +{100 * thr.formation_rise:.0f} %)"},
    ]
    if thr.min_success is not None:
        checks.append({"name": "min_success", "value": cand["success_rate"], "limit": thr.min_success,
                       "passed": bool(cand["success_rate"] >= thr.min_success),
                       "text": f"wheeled success {100 * cand['success_rate']:.1f} % "
                               f"(floor {100 * thr.min_success:.1f} %)"})
    return checks


def run_sim2sim(policy: str | Path | ActFn, cfg: ScenarioConfig, *, episodes: int = 50, seed: int = 0,
                perturbation: Perturbation | None = None, thresholds: Thresholds | None = None, n_envs: int = 16,
                progress: bool = True, name: str | None = None, out: str | Path | None = None) -> dict:
    """Run the check and return (and optionally write) the sim2sim report (schema fcca-mj/sim2sim/v1)."""
    pert = perturbation or Perturbation()
    thr = thresholds or Thresholds()
    if episodes <= 0:
        raise Sim2SimError(f"episodes must be positive, got {episodes}")
    if callable(policy) and not isinstance(policy, (str, Path)):
        act, label, onnx_params = policy, name or "actor", None
    else:
        act, label, onnx_params = load_actor(policy)
        label = name or label
    try:
        import torch

        torch.set_num_threads(1)  # one decision is a few hundred rows: threads cost more than they give
    except ImportError:
        pass
    cfg = scenario_for(cfg, pert)
    notes = []
    if onnx_params is not None:
        if onnx_params.n_robots != cfg.n_robots:
            raise Sim2SimError(f"the actor was exported for {onnx_params.n_robots} robots, the scenario has "
                               f"{cfg.n_robots}")
        here = ObsParams.from_scenario(cfg)
        for key in ("max_speed", "robot_radius", "obstacle_radius", "dt", "desired_offsets"):
            if getattr(onnx_params, key) != getattr(here, key):
                notes.append(f"the actor's metadata has {key}={getattr(onnx_params, key)}, the scenario "
                             f"{getattr(here, key)}: observations follow the scenario")
    t0 = time.perf_counter()
    nominal = Perturbation(max_speed=pert.max_speed, time_limit=pert.time_limit)
    ref, ref_eps = run_tier(cfg, "planar", act, nominal, seed, episodes, n_envs, progress, label)
    cand, cand_eps = run_tier(cfg, "wheeled", act, pert, seed, episodes, n_envs, progress, label)
    rm, cm = ref["metrics"], cand["metrics"]
    diff = {k: (None if rm[k] is None or cm[k] is None else cm[k] - rm[k]) for k in COMPARED}
    rel = {k: (None if diff[k] is None or not rm[k] else diff[k] / abs(rm[k])) for k in COMPARED}
    checks = judge(rm, cm, thr)
    passed = all(c["passed"] for c in checks)
    report = {
        "schema": SCHEMA,
        "policy": label,
        "scenario": cfg.name,
        "seed": seed,
        "episodes": episodes,
        "episode_seeds": [episode_seed(seed, k) for k in range(episodes)],
        "perturbation": asdict(pert),
        "thresholds": asdict(thr),
        "tiers": {"planar": ref, "wheeled": cand},
        "difference": diff,
        "relative": rel,
        "paired": _paired(ref_eps, cand_eps),
        "wheel_tracking_error": cm.get("wheel_tracking_error"),
        "torque_saturation": cm.get("torque_saturation"),
        "unstable_episodes": int(sum(e.unstable for e in cand_eps)),
        "notes": notes,
        "per_episode": [{"seed": r.seed, "planar_success": r.success, "wheeled_success": c.success,
                         "planar_formation_error": r.formation_error, "wheeled_formation_error": c.formation_error,
                         "wheeled_wheel_tracking_error": (c.extra or {}).get("wheel_tracking_error"),
                         "wheeled_torque_saturation": (c.extra or {}).get("torque_saturation")}
                        for r, c in zip(ref_eps, cand_eps)],
        "checks": checks,
        "passed": passed,
        "verdict": "PASS" if passed else "FAIL",
        "wall_time_s": {"planar": ref["wall_time_s"], "wheeled": cand["wall_time_s"],
                        "total": time.perf_counter() - t0},
        "git_revision": git_revision(),
    }
    if out is not None:
        from fcca_mj.evaluate import write_json_atomic

        write_json_atomic(out, report)
    return report


def format_report(report: dict) -> str:
    """A side-by-side table and the verdict, for the terminal."""
    p, w = report["tiers"]["planar"]["metrics"], report["tiers"]["wheeled"]["metrics"]
    fmt = lambda v, d=3: "-" if v is None else f"{v:.{d}f}"  # noqa: E731
    rows = [("success rate", "success_rate", 3), ("collision rate", "collision_rate", 3),
            ("timeout rate", "timeout_rate", 3), ("hazard incidents / ep", "hazard_incidents", 2),
            ("formation error (mean f)", "formation_error", 4), ("formation error (sum f)", "formation_error_sum", 1),
            ("avg time to goal [s]", "avg_time_s", 2), ("avg |accel| [m/s^2]", "avg_accel", 3)]
    pert = {k: v for k, v in report["perturbation"].items() if v != getattr(Perturbation(), k)}
    lines = [f"sim2sim {report['policy']} on {report['scenario']}: {report['episodes']} episodes, seed "
             f"{report['seed']}, perturbation {pert or 'none'}",
             f"  {'metric':<26} {'planar':>9} {'wheeled':>9} {'diff':>9}"]
    for label, key, d in rows:
        diff = report["difference"].get(key)
        lines.append(f"  {label:<26} {fmt(p[key], d):>9} {fmt(w[key], d):>9} {fmt(diff, d):>9}")
    lines.append(f"  wheel-speed tracking error (mean |w - w*| / w_max): {fmt(report['wheel_tracking_error'], 4)}")
    sat = report["torque_saturation"]
    lines.append(f"  time any motor is torque-saturated: {'-' if sat is None else f'{100 * sat:.1f} %'}")
    pr = report["paired"]
    lines.append(f"  paired: both succeed {pr['both_succeed']}, planar only {pr['planar_only']}, wheeled only "
                 f"{pr['wheeled_only']}, neither {pr['neither']}; success drop 95 % CI "
                 f"[{100 * pr['success_drop_ci95'][0]:+.1f}, {100 * pr['success_drop_ci95'][1]:+.1f}] points")
    for note in report.get("notes", []):
        lines.append(f"  NOTE: {note}")
    if report["unstable_episodes"]:
        lines.append(f"  WARNING: {report['unstable_episodes']} wheeled episode(s) blew up (physics)")
    for c in report["checks"]:
        lines.append(f"  [{'ok' if c['passed'] else 'FAIL'}] {c['text']}")
    lines.append(f"verdict: {report['verdict']} ({report['wall_time_s']['total']:.1f} s)")
    return "\n".join(lines)
