"""The evaluation protocol: fixed episode seeds, batched envs, the versioned metrics JSON.

Episode k of evaluation seed s always uses the episode seed `scenario.episode_seed(s, k)`,
so every method and both tiers see exactly the same episodes. A final table uses
3 seeds x 300 episodes; a tuning iteration uses 20 episodes (docs/scenario.md).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from fcca_mj.progress import progress_bar
from fcca_mj.task.fcca_task import FCCATask
from fcca_mj.task.metric_schema import EVAL_SUMMARY, metrics_of
from fcca_mj.task.metrics import EpisodeMetrics, eval_report
from fcca_mj.task.scenario import ScenarioConfig, episode_seed

# acts on the task's current state -> (E, N, 2) actions
Actor = Callable[[FCCATask], np.ndarray]


def controller_actor(controller) -> Actor:
    return lambda task: controller.act(task.last_obs)


def policy_actor(model, deterministic: bool = True) -> Actor:
    """Batched inference of an SB3 policy over every (env, agent) slot.

    Deterministic inference runs the decentralized actor alone (the mean action, clipped as SB3's
    `predict` clips it), so a policy trained with one obstacle count can be evaluated with another: only
    the critic's global state depends on it.
    """
    from gymnasium.spaces import MultiDiscrete

    from fcca_mj.rl.policy import TorchActor
    from fcca_mj.task.actions import discrete_command

    actor = TorchActor(model.policy) if deterministic else None
    discrete = isinstance(model.action_space, MultiDiscrete)

    def act(task: FCCATask) -> np.ndarray:
        obs = {k: v.reshape(-1, *v.shape[2:]) for k, v in task.policy_obs().items()}
        if actor is not None:
            actions = actor(obs)
        else:
            actions, _ = model.predict(obs, deterministic=False)
            if discrete:
                actions = discrete_command(actions.reshape(task.n_envs, task.n, 2),
                                           task.last_obs.agent.goal_distance, model.policy.stop_radius)
        return actions.reshape(task.n_envs, task.n, 2)

    return act


def run_episodes(cfg: ScenarioConfig, tier: str, actor: Actor, seeds: Sequence[int], n_per_seed: int,
                 n_envs: int = 16, progress: bool = True, task_kwargs: dict | None = None,
                 on_step: Callable[[FCCATask], None] | None = None) -> dict[int, list[EpisodeMetrics]]:
    """Run n_per_seed episodes for each evaluation seed; returns {seed: [EpisodeMetrics, ...]} in episode order."""
    jobs = [(s, k) for s in seeds for k in range(n_per_seed)]
    n_envs = max(1, min(n_envs, len(jobs)))
    task = FCCATask(cfg, tier, n_envs=n_envs, **(task_kwargs or {}))
    results: dict[tuple[int, int], EpisodeMetrics] = {}
    slot_job: list[tuple[int, int] | None] = [None] * n_envs
    queue = list(jobs)
    first = [queue.pop(0) for _ in range(n_envs)]
    task.reset(range(n_envs), [episode_seed(s, k) for s, k in first])
    slot_job[:] = first
    bar = progress_bar(total=len(jobs), desc=f"eval {cfg.name}/{tier}", unit="ep", disable=not progress,
                       leave=False)
    while any(j is not None for j in slot_job):
        _, _, term, trunc, _ = task.step(actor(task))
        if on_step is not None:
            on_step(task)
        ended = [i for i in np.flatnonzero(term | trunc) if slot_job[i] is not None]
        restart, restart_seeds = [], []
        for i in ended:
            results[slot_job[i]] = task.episode_metrics(int(i), bool(term[i]), bool(trunc[i]))
            bar.update(1)
            if queue:
                slot_job[i] = queue.pop(0)
                restart.append(int(i))
                restart_seeds.append(episode_seed(*slot_job[i]))
            else:
                slot_job[i] = None
        # idle slots keep stepping on their finished episode; restart finished ones with new episodes
        idle = [int(i) for i in np.flatnonzero(term | trunc) if slot_job[i] is None]
        if restart:
            task.reset(restart, restart_seeds)
        if idle:
            task.reset(idle, [episode_seed(0, 0)] * len(idle))
    bar.close()
    return {s: [results[(s, k)] for k in range(n_per_seed)] for s in seeds}


def evaluate(cfg: ScenarioConfig, tier: str, actor: Actor, controller_name: str, seeds: Sequence[int],
             n_per_seed: int, n_envs: int = 16, progress: bool = True, out: str | Path | None = None,
             extra: dict | None = None, include_episodes: bool = False, task_kwargs: dict | None = None) -> dict:
    """Run the protocol and return (and optionally write) the eval JSON."""
    t0 = time.perf_counter()
    per_seed = run_episodes(cfg, tier, actor, seeds, n_per_seed, n_envs=n_envs, progress=progress,
                            task_kwargs=task_kwargs)
    report = eval_report(scenario=cfg.name, tier=tier, controller=controller_name, seeds=seeds,
                         episodes_per_seed=n_per_seed, per_seed=per_seed, wall_time_s=time.perf_counter() - t0,
                         extra=extra, include_episodes=include_episodes)
    if out is not None:
        write_json_atomic(out, report)
    return report


def write_json_atomic(path: str | Path, obj) -> None:
    """Write JSON through a temporary file and a rename, so a reader never sees half a file."""
    import json
    import os
    import tempfile

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    umask = os.umask(0)
    os.umask(umask)
    os.fchmod(fd, 0o666 & ~umask)  # mkstemp's 0600 would make results unreadable to the rest of a lab
    with os.fdopen(fd, "w") as f:
        json.dump(obj, f, indent=2, default=_json_default)
        f.write("\n")
    os.replace(tmp, path)


def _json_default(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serializable: {type(x).__name__}")


def format_table(report: dict) -> str:
    m = report["metrics"]
    rows = [(metric.title, metric.format(m.get(metric.key))) for metric in metrics_of(EVAL_SUMMARY)]
    head = (f"{report['controller']} on {report['scenario']} / {report['tier']}: "
            f"{report['episodes']} episodes x seeds {report['seeds']} ({report['wall_time_s']:.1f} s)")
    width = max(len(r[0]) for r in rows)
    return "\n".join([head] + [f"  {k:<{width}}  {v}" for k, v in rows])
