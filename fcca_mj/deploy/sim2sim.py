"""The pre-deployment check: the same episodes in the training setting and in what deployment changes.

The reference is the policy as trained: the `planar` tier with true observations.
Each profile (`PROFILES`) is a candidate run of the same episodes
(`scenario.episode_seed(seed, k)`, k = 0..episodes-1), so the differences are
paired, episode by episode:

* `wheeled`: the wheeled tier (240 Hz wheels, friction, torque limits) with the
  perturbations a real deployment adds (`Perturbation`): motion-capture position
  noise, velocities differenced from those positions, control latency, mass and
  friction errors;
* one planar profile per thing another simulator or a lab changes, each alone:
  robots stopped for good at arrival, goals assigned by index (crossing paths),
  larger obstacles than the actor assumes, obstacles that stop at their
  destination, velocity that follows the command at once.

The gate (`Thresholds`, docs/deployment.md says why these numbers): success may
drop by at most 5 percentage points and the mean formation error may rise by at
most 25 %. The success check is decided by the 95 % interval of the paired drop
(`confidence.paired_difference_interval`): where it reaches across the limit the
episodes cannot decide and the check is undecided. Each profile gets a verdict;
the report's is FAIL if any profile fails, else UNDECIDED if any is undecided,
else PASS, and the CLI exits 0 (pass), 1 (fail) or 3 (undecided).

Observation perturbations are an actor wrapper (`MeasuredActor`): it rebuilds
the actor's inputs from perturbed measurements with `runner.build_inputs` (the
same code the robot runs) instead of reading `FCCATask.policy_obs()`; FCCATask
itself is untouched. Latency is an action queue of `latency` decisions (zeros,
i.e. "stand still", until the first action comes out). Mass and friction scale
the wheeled tier's compiled model (`body_mass`/`body_inertia` of the robots,
`geom_friction` of every geom), which is then handed to the batch again.
Scenario-level changes (`max_speed`, `time_limit`) define the task and apply to
every run.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from fcca_mj.deploy.runner import ObsParams, VelocityEstimator, build_inputs, flat_act
from fcca_mj.confidence import paired_difference_interval
from fcca_mj.rl.evaluate import run_episodes
from fcca_mj.task.fcca_task import FCCATask
from fcca_mj.task.metric_schema import METRICS, REQUIRED, SIM2SIM_TABLE, metrics_of
from fcca_mj.task.metrics import EpisodeMetrics, eval_report, git_revision
from fcca_mj.task.scenario import ScenarioConfig, episode_seed, make_scenario

SCHEMA = "fcca-mj/sim2sim/v2"
ActFn = Callable[[dict], np.ndarray]  # inputs (B, ...) -> actions (B, 2)

COMPARED = REQUIRED  # every metric an eval report carries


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
        from fcca_mj.deploy.runner import OnnxActor

        actor = OnnxActor(p)
        return actor, f"onnx:{p.name}", actor.params
    from fcca_mj.rl.policy import TorchActor
    from fcca_mj.rl.train import load_policy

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
    differenced from the measured positions), rebuild the inputs with `runner.build_inputs`,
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
             n_envs: int = 16, progress: bool = True, name: str = "policy", params: ObsParams | None = None,
             task_kwargs: dict | None = None) -> tuple[dict, list[EpisodeMetrics]]:
    """One tier's episodes through `MeasuredActor`; returns (eval report, episode metrics in order).

    params: what the actor assumes (default: from cfg); a profile that changes the world keeps the
    nominal scenario's, as a deployed actor keeps its file's. task_kwargs: `FCCATask` options.
    """
    actor = MeasuredActor(act, params or ObsParams.from_scenario(cfg), pert)
    physics: dict = {}
    t0 = time.perf_counter()
    run = lambda: run_episodes(cfg, tier, actor, [seed], episodes, n_envs=n_envs, progress=progress,  # noqa: E731
                               task_kwargs=task_kwargs)
    if pert.physics:
        import fcca_mj.rl.evaluate as ev

        class _Task(FCCATask):  # the physics perturbation, applied right after the sim is built
            def __init__(self, *a, **kw):
                super().__init__(*a, **kw)
                physics.update(apply_physics(self, pert))

        # run_episodes builds its own task and offers no factory argument: swap the class it calls for
        # the duration of this call (see docs/deployment.md, "open points", for the hook that would replace it)
        orig, ev.FCCATask = ev.FCCATask, _Task
        try:
            per_seed = run()
        finally:
            ev.FCCATask = orig
    else:
        per_seed = run()
    wall = time.perf_counter() - t0
    report = eval_report(scenario=cfg.name, tier=tier, controller=name, seeds=[seed], episodes_per_seed=episodes,
                         per_seed=per_seed, wall_time_s=wall,
                         extra={"perturbation": asdict(pert), "physics": physics, "task_options": task_kwargs or {}})
    return report, per_seed[seed]


def _paired(ref: list[EpisodeMetrics], cand: list[EpisodeMetrics], n_boot: int = 2000) -> dict:
    """Episode-by-episode comparison: the paired table and 95 % intervals of the two gated quantities.

    Success drop: Newcombe's paired interval from Wilson bounds (`confidence.paired_difference_interval`);
    formation rise: a bootstrap over episodes.
    """
    rs = np.array([e.success for e in ref], dtype=bool)
    cs = np.array([e.success for e in cand], dtype=bool)
    rf = np.array([e.formation_error for e in ref])
    cf = np.array([e.formation_error for e in cand])
    table = {"both_succeed": int((rs & cs).sum()), "reference_only": int((rs & ~cs).sum()),
             "candidate_only": int((~rs & cs).sum()), "neither": int((~rs & ~cs).sum())}
    idx = np.random.default_rng(0).integers(0, len(rs), size=(n_boot, len(rs)))
    rise = cf[idx].mean(1) / np.maximum(rf[idx].mean(1), 1e-3) - 1.0
    return {**table, "success_drop_ci95": list(paired_difference_interval(*table.values())),
            "formation_rise_ci95": [float(np.percentile(rise, 2.5)), float(np.percentile(rise, 97.5))]}


def judge(ref: dict, cand: dict, thr: Thresholds, paired: dict | None = None) -> list[dict]:
    """The gate's checks from the two metric tables; each has a `status`: pass, fail or undecided.

    With `paired` (from `_paired`) the success check is decided by the 95 % interval of the drop: pass
    when it lies at or below the limit, fail when above it, undecided when it reaches across it (the
    episode count cannot tell). Without it, and for the other checks, the point estimate decides.
    """
    drop = ref["success_rate"] - cand["success_rate"]
    rise = cand["formation_error"] / max(ref["formation_error"], 1e-3) - 1.0
    text = (f"success {100 * ref['success_rate']:.1f} % -> {100 * cand['success_rate']:.1f} % "
            f"(drop {100 * drop:+.1f} points")
    if paired is None:
        status = "pass" if drop <= thr.success_drop + 1e-12 else "fail"
        text += f", limit {100 * thr.success_drop:.1f})"
    else:
        lo, hi = paired["success_drop_ci95"]
        status = "pass" if hi <= thr.success_drop + 1e-12 else ("fail" if lo > thr.success_drop + 1e-12
                                                                 else "undecided")
        text += f", 95 % CI [{100 * lo:+.1f}, {100 * hi:+.1f}], limit {100 * thr.success_drop:.1f})"
        if status == "undecided":
            text += ": the interval reaches across the limit, these episodes cannot decide it; run more"
    rise_ok = rise <= thr.formation_rise + 1e-12
    checks = [
        {"name": "success_drop", "value": drop, "limit": thr.success_drop, "status": status,
         "passed": status == "pass", "text": text},
        {"name": "formation_rise", "value": rise, "limit": thr.formation_rise, "status": "pass" if rise_ok else "fail",
         "passed": bool(rise_ok),
         "text": f"formation error {ref['formation_error']:.4f} -> {cand['formation_error']:.4f} "
                 f"({100 * rise:+.1f} %, limit +{100 * thr.formation_rise:.0f} %)"},
    ]
    if thr.min_success is not None:
        ok = cand["success_rate"] >= thr.min_success
        checks.append({"name": "min_success", "value": cand["success_rate"], "limit": thr.min_success,
                       "status": "pass" if ok else "fail", "passed": bool(ok),
                       "text": f"candidate success {100 * cand['success_rate']:.1f} % "
                               f"(floor {100 * thr.min_success:.1f} %)"})
    return checks


def verdict_of(statuses: Sequence[str]) -> str:
    """FAIL if anything failed, else UNDECIDED if anything is undecided, else PASS."""
    return "FAIL" if "fail" in statuses else ("UNDECIDED" if "undecided" in statuses else "PASS")


EXIT_CODES = {"PASS": 0, "FAIL": 1, "UNDECIDED": 3}  # 2: bad input


@dataclass(frozen=True)
class Profile:
    """One candidate run against the nominal reference: what a deployment (or another simulator) changes."""

    name: str
    tier: str
    text: str
    scenario: dict = field(default_factory=dict)  # ScenarioConfig fields of the candidate's world
    task: dict = field(default_factory=dict)  # FCCATask options
    perturbed: bool = False  # the --perturb measurement and physics perturbations apply


PROFILES = {p.name: p for p in (
    Profile("wheeled", "wheeled", "wheeled tier (240 Hz wheels, friction, torque limits) with the perturbations",
            perturbed=True),
    Profile("arrival_stop", "planar", "a robot inside its goal tolerance is stopped for good",
            task={"arrival_stop": True}),
    Profile("index_goals", "planar", "robot i drives to triangle vertex i: paths may cross",
            scenario={"goal_assignment": "index"}),
    Profile("large_obstacles", "planar", "obstacles of 0.35-0.40 m; the actor still assumes the scenario's radius",
            scenario={"obstacle_radius_range": (0.35, 0.40)}),
    Profile("obstacles_stop", "planar", "moving obstacles stop at their destination instead of patrolling",
            scenario={"obstacle_motion": "stop"}),
    Profile("instant_velocity", "planar", "velocity follows the command at once (no acceleration limit)",
            scenario={"instant_velocity": True}),
)}


def _profiles(names: Sequence[str] | None) -> list[Profile]:
    if not names:
        return list(PROFILES.values())
    unknown = [n for n in names if n not in PROFILES]
    if unknown:
        raise Sim2SimError(f"unknown profile {unknown[0]!r}: use one or more of {', '.join(PROFILES)}")
    return [PROFILES[n] for n in dict.fromkeys(names)]


def run_sim2sim(policy: str | Path | ActFn, cfg: ScenarioConfig, *, episodes: int = 100, seed: int = 0,
                perturbation: Perturbation | None = None, thresholds: Thresholds | None = None, n_envs: int = 16,
                progress: bool = True, name: str | None = None, out: str | Path | None = None,
                profiles: Sequence[str] | None = None) -> dict:
    """Run the check and return (and optionally write) the sim2sim report (schema fcca-mj/sim2sim/v2).

    The reference is the planar tier with true observations; every profile (default: all of
    `PROFILES`) is a candidate run on the same episodes, compared with it and judged on its own.
    """
    pert = perturbation or Perturbation()
    thr = thresholds or Thresholds()
    chosen = _profiles(profiles)
    if episodes <= 0:
        raise Sim2SimError(f"episodes must be positive, got {episodes}")
    if (pert.physics or pert.observes or pert.latency) and not any(p.perturbed for p in chosen):
        raise Sim2SimError("measurement, latency, mass and friction perturbations apply to the wheeled profile "
                           "only: add wheeled to --profiles")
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
    params = ObsParams.from_scenario(cfg)
    ref, ref_eps = run_tier(cfg, "planar", act, nominal, seed, episodes, n_envs, progress, label, params)
    rm = ref["metrics"]
    results = {}
    for prof in chosen:
        world = make_scenario({**cfg.model_dump(), **prof.scenario}, source=f"profile {prof.name!r}") \
            if prof.scenario else cfg
        cand, cand_eps = run_tier(world, prof.tier, act, pert if prof.perturbed else nominal, seed, episodes,
                                  n_envs, progress, label, params, prof.task)
        cm = cand["metrics"]
        diff = {k: (None if rm[k] is None or cm[k] is None else cm[k] - rm[k]) for k in COMPARED}
        paired = _paired(ref_eps, cand_eps)
        checks = judge(rm, cm, thr, paired)
        entry = {
            "text": prof.text, "tier": prof.tier, "scenario_changes": prof.scenario, "task_options": prof.task,
            "perturbed": prof.perturbed, "report": cand, "difference": diff,
            "relative": {k: (None if diff[k] is None or not rm[k] else diff[k] / abs(rm[k])) for k in COMPARED},
            "paired": paired, "checks": checks, "verdict": verdict_of([c["status"] for c in checks]),
            "unstable_episodes": int(sum(e.unstable for e in cand_eps)),
            "per_episode": [{"seed": r.seed, "reference_success": r.success, "success": c.success,
                             "collision": c.collision, "timeout": c.timeout,
                             "reference_formation_error": r.formation_error, "formation_error": c.formation_error}
                            for r, c in zip(ref_eps, cand_eps)],
        }
        if prof.tier == "wheeled":
            entry["wheel_tracking_error"] = cm.get("wheel_tracking_error")
            entry["torque_saturation"] = cm.get("torque_saturation")
        results[prof.name] = entry
    verdict = verdict_of([r["verdict"].lower() for r in results.values()])
    report = {
        "schema": SCHEMA,
        "policy": label,
        "scenario": cfg.name,
        "seed": seed,
        "episodes": episodes,
        "episode_seeds": [episode_seed(seed, k) for k in range(episodes)],
        "perturbation": asdict(pert),
        "thresholds": asdict(thr),
        "reference": ref,
        "profiles": results,
        "notes": notes,
        "passed": verdict == "PASS",
        "verdict": verdict,
        "exit_code": EXIT_CODES[verdict],
        "wall_time_s": {"reference": ref["wall_time_s"],
                        **{k: r["report"]["wall_time_s"] for k, r in results.items()},
                        "total": time.perf_counter() - t0},
        "git_revision": git_revision(),
    }
    if out is not None:
        from fcca_mj.rl.evaluate import write_json_atomic

        write_json_atomic(out, report)
    return report


def format_report(report: dict) -> str:
    """One row per profile against the reference, its checks, and the verdict, for the terminal."""
    columns = metrics_of(SIM2SIM_TABLE)
    widths = [max(15 if m.rate else 12, len(m.heading(percent=True))) for m in columns]

    def row(label: str, metrics: dict, difference: dict | None = None) -> str:
        """Rates in %, with the difference to the reference in points."""
        cells = []
        for m, width in zip(columns, widths):
            text = m.format(metrics.get(m.key), percent=True)
            if difference is not None and m.rate and difference.get(m.key) is not None:
                text += f" ({m.format(difference[m.key], percent=True, signed=True)})"
            cells.append(f"{text:>{width}}")
        return f"  {label:<18} " + " ".join(cells)

    pert = {k: v for k, v in report["perturbation"].items() if v != getattr(Perturbation(), k)}
    lines = [f"sim2sim {report['policy']} on {report['scenario']}: {report['episodes']} episodes, seed "
             f"{report['seed']}, perturbation {pert or 'none'}",
             f"  {'profile':<18} " + " ".join(f"{m.heading(percent=True):>{w}}" for m, w in zip(columns, widths))
             + "  verdict",
             row("reference planar", report["reference"]["metrics"])]
    for name, r in report["profiles"].items():
        lines.append(row(name, r["report"]["metrics"], r["difference"]) + f"  {r['verdict']}")
    for name, r in report["profiles"].items():
        lines.append(f"  {name}: {r['text']}")
        if "wheel_tracking_error" in r:
            err, sat = METRICS["wheel_tracking_error"], METRICS["torque_saturation"]
            saturated = "-" if r[sat.key] is None else f"{sat.format(r[sat.key], percent=True)} %"
            lines.append(f"    {err.title}: {err.format(r[err.key])}; {sat.title}: {saturated}")
        pr = r["paired"]
        lines.append(f"    paired: both succeed {pr['both_succeed']}, reference only {pr['reference_only']}, "
                     f"{name} only {pr['candidate_only']}, neither {pr['neither']}")
        if r["unstable_episodes"]:
            lines.append(f"    WARNING: {r['unstable_episodes']} episode(s) blew up (physics)")
        for c in r["checks"]:
            lines.append(f"    [{ {'pass': 'ok', 'fail': 'FAIL', 'undecided': '??'}[c['status']] }] {c['text']}")
    for note in report.get("notes", []):
        lines.append(f"  NOTE: {note}")
    lines.append(f"verdict: {report['verdict']} ({report['wall_time_s']['total']:.1f} s)")
    return "\n".join(lines)
