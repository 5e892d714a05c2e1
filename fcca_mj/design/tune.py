"""The LLM reward-design loop: the paper's Algorithms 1 and 2, K candidates per iteration, resumable.

Read top to bottom (CleanRL style): config -> one candidate (train, evaluate, component statistics;
runs in a worker) -> the design step -> selection -> the loop. Where each file goes: fcca_mj/design/tune_store.py.
`tune` opens the run (`open_run`), then runs each iteration not complete yet as four steps:
`plan_iteration` (phase, scenarios, the base version, warm start), `design_candidates`,
`train_and_evaluate`, `record_iteration` (selection, the chosen policy, iteration.json); `finish_run`
writes the outcome.

Iterations k = 0 .. iterations-1 (the total, both phases together):

- Algorithm 1, initialization (`init_scenario`, default `simple`), while k < init_iterations and no
  earlier iteration reached success >= eta: iteration 0 asks the designer's initial request (the most
  convergent objective, reaching the goal; or uses `start_reward`), later ones feed the metrics back.
- Algorithm 2, online tuning (`scenario`, default `complex`): every iteration trains its rewards
  warm-started (`init_from`) from the last chosen policy (if its success reached
  `warm_start_min_success`) under the plateau stopping rule, evaluates
  the five metrics (success rate, hazard incidents, formation error, total time, average
  acceleration) on `eval_episodes` fixed episodes, and the next iteration's designer request renders
  them, the per-component reward statistics, the history of ALL earlier iterations and the original
  requirements into the feedback prompt (`DesignRequest.feedback`). With `train_scenario` the
  Algorithm 2 candidates train on that scenario instead; evaluation stays on `scenario`.

Iteration k (k > 0) designs K candidates from the feedback on the chosen version of the last
iteration that has one; every candidate is trained and evaluated (in parallel local processes or on
Ray); the chosen one is the best by `SELECTION_ORDER` (metrics only, never reward magnitude).

Every version is stored as `fcca_mj.design.tune_store` lays it out: a candidate appears as
`iter_<k>/cand_<j>` only complete, an iteration only once its `iteration.json` is written. `resume`
skips complete iterations and candidates, reuses a finished design step (`design.json`), resumes a
training run from its checkpoint, and redoes everything else; the loop always ends after
`iterations` iterations.

The `manual` designer writes each request into `iter_<k>/.cand_<j>.partial/attempt_<a>/prompt.md`
and, when no `response.md` is there yet, the run stops with state "waiting" before anything of
that iteration trains; `resume` reads the saved replies back and goes on.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import multiprocessing
import os
import shutil
import time
import traceback
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from fcca_mj import shipped
from fcca_mj.config import TuneConfig, TuneError, make_tune_config, usable_cores
from fcca_mj.design.tune_store import (cand_dir, completed_iteration, is_complete, iter_dir, move_aside, read_json,
                                       staging_dir, write_text_atomic)
from fcca_mj.rl.evaluate import policy_actor, write_json_atomic
from fcca_mj.rl.policy_files import copy_policy
from fcca_mj.rl.train import TrainError, load_policy, make_config, train
from fcca_mj.run_lock import RunLock
from fcca_mj.task.metric_schema import METRICS, SELECTION, TUNING_LOG, metrics_of

if TYPE_CHECKING:
    from collections.abc import Callable

    from fcca_mj.design.designers import Designer
    from fcca_mj.task.scenario import ScenarioConfig

RUN_SCHEMA = "fcca-mj/tune-run/v1"
ITERATION_SCHEMA = "fcca-mj/tune-iteration/v1"


# --- 1. config: TuneConfig and make_tune_config live in fcca_mj.config (the CLI builds its options from them
# without importing torch); imported above and re-exported from here


# run products go under runs/ in the current directory, never into the package or the source tree
DEFAULT_ROOT = Path("runs") / "tune"
DEFAULT_RUNS_ROOT = Path("runs") / "train"


def rewards_root(root: str | Path | None = None) -> Path:
    """Where run directories live: `root`, else $FCCA_REWARDS_DIR, else runs/tune."""
    return Path(root or os.environ.get("FCCA_REWARDS_DIR") or DEFAULT_ROOT)


def runs_root(cfg: TuneConfig) -> Path:
    return Path(cfg.runs_root or os.environ.get("FCCA_RUNS_DIR") or DEFAULT_RUNS_ROOT)


# --- 2. one candidate: train, evaluate, component statistics (runs in a worker process) ----------------------
class ComponentStats:
    """Per-component reward statistics over agent-steps: mean, std, min, max, and each term's share of the
    summed mean magnitudes (the `(total)` row is the reward itself, before the team mixing)."""

    def __init__(self):
        self.n: dict[str, int] = {}
        self.sum: dict[str, float] = {}
        self.sq: dict[str, float] = {}
        self.abs: dict[str, float] = {}
        self.lo: dict[str, float] = {}
        self.hi: dict[str, float] = {}

    def add(self, name: str, values: np.ndarray) -> None:
        a = np.asarray(values, dtype=float).ravel()
        if a.size == 0:
            return
        self.n[name] = self.n.get(name, 0) + a.size
        self.sum[name] = self.sum.get(name, 0.0) + float(a.sum())
        self.sq[name] = self.sq.get(name, 0.0) + float((a * a).sum())
        self.abs[name] = self.abs.get(name, 0.0) + float(np.abs(a).sum())
        self.lo[name] = min(self.lo.get(name, math.inf), float(a.min()))
        self.hi[name] = max(self.hi.get(name, -math.inf), float(a.max()))

    def stats(self) -> dict[str, dict[str, float]]:
        terms = [k for k in self.n if k != "(total)"]
        total_abs = sum(self.abs[k] / self.n[k] for k in terms) or 1.0
        out = {}
        for k in [*terms, "(total)"]:
            if k not in self.n:
                continue
            mean = self.sum[k] / self.n[k]
            out[k] = {"mean": mean + 0.0, "std": math.sqrt(max(self.sq[k] / self.n[k] - mean * mean, 0.0)),
                      "min": self.lo[k] + 0.0, "max": self.hi[k] + 0.0,  # + 0.0: no "-0" in the prompt
                      "share": (self.abs[k] / self.n[k]) / total_abs if k != "(total)" else 1.0}
        return out


class _RawReward:
    """Keeps the last per-agent reward before the task's team mixing (the components are returned as they are)."""

    def __init__(self, fn):
        self.fn, self.last = fn, []
        self.per_agent = getattr(fn, "per_agent", False)  # keeps the task's one-call-for-all-envs path

    def __call__(self, obs):
        r, comps = self.fn(obs)
        self.last.append(np.asarray(r, dtype=float))
        return r, comps


def evaluate_with_components(scenario, tier: str, actor, label: str, seed: int, episodes: int, reward_fn,
                             team_reward: float, extra: dict, out: Path, chunk: int = 32) -> tuple[dict, dict]:
    """The evaluation protocol (episode k uses `episode_seed(seed, k)`, as `fcca_mj.rl.evaluate.evaluate`) with the
    reward attached: one env per episode, in chunks of at most `chunk`, so the component statistics count each
    real agent-step exactly once (no idle slot replays a finished episode). Writes eval.json."""
    from fcca_mj.task.fcca_task import FCCATask
    from fcca_mj.task.metrics import eval_report
    from fcca_mj.task.scenario import episode_seed

    t0 = time.perf_counter()
    stats, metrics = ComponentStats(), []
    for first in range(0, episodes, chunk):
        ks = list(range(first, min(first + chunk, episodes)))
        raw = _RawReward(reward_fn)
        task = FCCATask(scenario, tier, n_envs=len(ks), reward_fn=raw, team_reward=team_reward)
        task.reset(range(len(ks)), [episode_seed(seed, k) for k in ks])
        active = np.ones(len(ks), dtype=bool)
        found: dict[int, object] = {}
        while active.any():
            raw.last = []
            _, comps, term, trunc, _ = task.step(actor(task))
            r = np.concatenate([x.ravel() for x in raw.last]).reshape(len(ks), -1)
            for name, v in comps.items():
                stats.add(name, np.asarray(v)[active])
            stats.add("(total)", r[active])
            for i in np.flatnonzero(active & (term | trunc)):
                found[int(i)] = task.episode_metrics(int(i), bool(term[i]), bool(trunc[i]))
                active[i] = False
            ended = [int(i) for i in np.flatnonzero(term | trunc)]
            if ended:  # finished envs run a replay of their episode, ignored, until the chunk is done
                task.reset(ended, [episode_seed(seed, ks[i]) for i in ended])
        metrics += [found[i] for i in range(len(ks))]
    report = eval_report(scenario=scenario.name, tier=tier, controller=label, seeds=[seed], episodes_per_seed=episodes,
                         per_seed={seed: metrics}, wall_time_s=time.perf_counter() - t0, extra=extra)
    write_json_atomic(out, report)
    return report, stats.stats()


def train_candidate(job: dict, source: str) -> dict:
    """Train (fresh, resumed from a checkpoint, or reused if finished); -> train status dict. Never raises
    an Exception for a bad reward or a failed training: those come back as {"state": "failed", ...}."""
    run = Path(job["train_dir"])
    reward_file = run / "reward.py"
    if (run / "config.json").exists():
        same = reward_file.is_file() and reward_file.read_text(encoding="utf-8") == source
        status = read_json(run / "status.json") if (run / "status.json").exists() else {}
        if same and status.get("state") == "finished" and (run / "policy.zip").exists():
            return status
        if same and (run / "checkpoints" / "policy.zip").exists():
            try:
                return train(make_config(**job["train"]), run, resume=True, progress=False)
            except Exception as err:  # noqa: BLE001 - a broken checkpoint: train afresh below
                print(f"  cannot resume {run} ({type(err).__name__}: {err}); training afresh")
        move_aside(run)
    run.mkdir(parents=True, exist_ok=True)
    write_text_atomic(reward_file, source)
    try:
        return train(make_config(**job["train"]), run, progress=False)
    except Exception as err:  # noqa: BLE001 - recorded as this candidate's result, the loop goes on
        return {"state": "failed", "error": f"{type(err).__name__}: {err}", "traceback": traceback.format_exc()}


def evaluate_candidate(job: dict, source_path: Path, out_dir: Path) -> tuple[dict, dict]:
    """The tuning evaluation: eval_episodes fixed episodes (evaluation seed = the run's seed, the same for
    every version), the reward attached to record its component statistics."""
    from fcca_mj.design.reward_api import load_reward
    from fcca_mj.task.scenario import load_scenario

    ev = job["eval"]
    report, stats = evaluate_with_components(load_scenario(job["scenario"]), ev["tier"],
                                             policy_actor(load_policy(job["train_dir"])), job["label"], ev["seed"],
                                             ev["episodes"], load_reward(source_path), ev["team_reward"], ev["extra"],
                                             out_dir / "eval.json")
    components = {"source": f"{ev['episodes']} evaluation episodes of the trained policy, per agent and step "
                            "(components as the reward returns them; (total) before the team mixing)", "stats": stats}
    write_json_atomic(out_dir / "components.json", components)
    return report, components


def finalize_candidate(staging: Path, final: Path, result: dict) -> dict:
    write_json_atomic(staging / "result.json", result)
    write_text_atomic(staging / "done", f"{time.strftime('%Y-%m-%dT%H:%M:%S')}\n")
    os.replace(staging, final)  # cand_<j> appears complete, or not at all
    return result


def run_candidate(job: dict) -> dict:
    """Train + evaluate one designed candidate and store it. Top-level so spawn/Ray workers can import it."""
    staging, final = Path(job["staging"]), Path(job["final"])
    design = read_json(staging / "design.json")
    result = {"iteration": job["iteration"], "candidate": job["candidate"], "phase": job["phase"],
              "scenario": job["scenario"], "train_dir": job["train_dir"], "train_seed": job["train"]["seed"],
              "eval_seed": job["eval"]["seed"], "init_from": job["train"].get("init_from"), "design_ok": design["ok"],
              "state": None, "error": None, "metrics": None, "components": None, "train_status": None}
    if not design["ok"]:
        result.update(state="design_failed", error=design.get("error"))
        return finalize_candidate(staging, final, result)
    source = (staging / "reward.py").read_text(encoding="utf-8")
    t0 = time.perf_counter()
    status = train_candidate(job, source)
    result["train_status"] = {k: v for k, v in status.items() if k != "traceback"}
    if status.get("state") != "finished":
        result.update(state="failed", error=f"training {status.get('state')}: {status.get('error')}")
        if status.get("traceback"):
            (staging / "train_error.txt").write_text(status["traceback"], encoding="utf-8")
        return finalize_candidate(staging, final, result)
    job["eval"]["extra"].update(env_steps=status.get("env_steps"), stop_reason=status.get("stop_reason"),
                                train_wall_time_s=status.get("train_wall_time_s"))
    try:
        report, components = evaluate_candidate(job, staging / "reward.py", staging)
    except Exception as err:  # noqa: BLE001 - e.g. the reward failed on a state met only in evaluation
        result.update(state="failed", error=f"evaluation failed: {type(err).__name__}: {err}")
        return finalize_candidate(staging, final, result)
    result.update(state="finished", metrics=report["metrics"], components=components["stats"],
                  wall_s=round(time.perf_counter() - t0, 2))
    return finalize_candidate(staging, final, result)


# --- 3. executing candidates: in-process, local processes, or Ray ---------------------------------------------
def require_ray():
    try:
        import ray
    except ImportError:
        raise TuneError("--backend ray needs Ray: pip install 'fcca-mj[ray]' (and RAY_ADDRESS=<head>:6379 for a "
                        "cluster; the rewards/ and runs/ roots must be on a filesystem every node shares)") from None
    return ray


def parallel_candidates(cfg: TuneConfig) -> int:
    """How many candidates train at once (Ray: all of them, one CPU each)."""
    return cfg.candidates if cfg.backend == "ray" else min(cfg.candidates, cfg.workers or usable_cores())


class CandidateRunner:
    """Runs candidate jobs: in this process (one worker), in local spawn processes (one pool kept for the
    whole run, max_workers = min(K, workers)), or as Ray tasks (one CPU each)."""

    def __init__(self, cfg: TuneConfig):
        self.backend = cfg.backend
        self.workers = parallel_candidates(cfg)
        self.pool: ProcessPoolExecutor | None = None

    def run(self, jobs: list[dict]) -> list[dict]:
        if not jobs:
            return []
        if self.backend == "ray":
            ray = require_ray()
            if not ray.is_initialized():
                ray.init(address=os.environ.get("RAY_ADDRESS"))
            remote = ray.remote(num_cpus=1)(run_candidate)
            return list(ray.get([remote.remote(j) for j in jobs]))
        if self.workers <= 1 or len(jobs) == 1:
            return [run_candidate(j) for j in jobs]
        if self.pool is None:
            self.pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"))
        return [f.result() for f in [self.pool.submit(run_candidate, j) for j in jobs]]

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(cancel_futures=True)
            self.pool = None

    def __enter__(self) -> "CandidateRunner":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def execute(jobs: list[dict], cfg: TuneConfig) -> list[dict]:
    """Run jobs once (a runner of its own)."""
    with CandidateRunner(cfg) as runner:
        return runner.run(jobs)


# --- 4. selection: metrics, never reward magnitude --------------------------------------------------------------
# Every candidate is evaluated on the same episodes (evaluation seed = the run's seed), so their success rates
# differ by what the policies do, not by the episodes drawn; what is left is the sampling error of a rate on
# eval_episodes episodes, which the Wilson interval bounds.
SUCCESS_BOUND = "success_rate_wilson_lower"  # the 95 % Wilson lower bound of success_rate on the eval episodes
# metric_schema.SELECTION, each by its `better`; success by its lower bound, so that luck on few episodes loses
SELECTION_ORDER = tuple((SUCCESS_BOUND if key == "success_rate" else key, METRICS[key].better) for key in SELECTION)


def success_interval(metrics: dict) -> dict:
    """The success rate of an evaluation with its episode count and 95 % Wilson interval."""
    from fcca_mj.confidence import wilson_interval

    p, n = metrics.get("success_rate"), metrics.get("episodes")
    if p is None:
        return {"success": None, "episodes": n, "wilson_lower": None, "wilson_upper": None}
    if not n:  # no episode count recorded: only the rate itself is known
        return {"success": p, "episodes": n, "wilson_lower": p, "wilson_upper": p}
    lower, upper = wilson_interval(round(p * n), int(n))
    return {"success": p, "episodes": n, "wilson_lower": lower, "wilson_upper": upper}


def _ranked(metrics: dict, name: str):
    return success_interval(metrics)["wilson_lower"] if name == SUCCESS_BOUND else metrics.get(name)


def selection_key(result: dict) -> tuple:
    """Lexicographic key (smaller is better): trained candidates before failed ones, then SELECTION_ORDER.
    A missing metric (e.g. time with no successful episode) ranks worst. Reward values play no part."""
    m = result.get("metrics")
    if result.get("state") != "finished" or not m:
        return (1,) + (math.inf,) * len(SELECTION_ORDER) + (result.get("candidate", 0),)
    key = []
    for name, better in SELECTION_ORDER:
        v = _ranked(m, name)
        v = math.inf if v is None or not math.isfinite(float(v)) else float(v)
        key.append(-v if (better == "higher" and v != math.inf) else v)
    return (0, *key, result.get("candidate", 0))


def choose(results: list[dict]) -> int | None:
    """The candidate index of the best trained result, None if every candidate failed."""
    ok = [r for r in results if r.get("state") == "finished" and r.get("metrics")]
    return min(ok, key=selection_key)["candidate"] if ok else None


def _span(interval: dict) -> str:
    lo, hi = interval["wilson_lower"], interval["wilson_upper"]
    return "[-]" if lo is None else f"[{lo:.2f}, {hi:.2f}]"


def _shown(a: float | None, b: float | None) -> tuple[str, str]:
    """Two metric values with as few digits as tell them apart (0.3521 vs 0.3522, not 0.352 vs 0.352)."""
    digits = 3
    while digits < 12 and a is not None and b is not None and f"{a:.{digits}g}" == f"{b:.{digits}g}":
        digits += 1
    return tuple("none" if v is None else f"{v:.{digits}g}" for v in (a, b))


def selection_reason(results: list[dict]) -> str:
    """One line: why the chosen candidate won against the runner-up, and whether beyond chance."""
    ok = sorted((r for r in results if r.get("state") == "finished" and r.get("metrics")), key=selection_key)
    if not ok:
        return "every candidate failed"
    win, name = ok[0], f"cand_{ok[0]['candidate']}"
    if len(ok) == 1:
        return f"{name}: the only trained candidate" + (f" of {len(results)}" if len(results) > 1 else "")
    other, other_name = ok[1], f"cand_{ok[1]['candidate']}"
    a, b = success_interval(win["metrics"]), success_interval(other["metrics"])
    if a["wilson_lower"] is not None and b["wilson_upper"] is not None and a["wilson_lower"] > b["wilson_upper"]:
        return (f"{name}: Wilson lower bound {a['wilson_lower']:.2f} > upper bound {b['wilson_upper']:.2f} of "
                f"{other_name}: better beyond chance (95 %)")
    head = f"intervals overlap ({name} {_span(a)}, {other_name} {_span(b)} on {a['episodes']} episodes)"
    key_a, key_b = selection_key(win), selection_key(other)
    for i, (metric, better) in enumerate(SELECTION_ORDER, start=1):
        if key_a[i] != key_b[i]:
            if metric == SUCCESS_BOUND:
                return (f"{head}: chosen by the higher Wilson lower bound {a['wilson_lower']:.2f} > "
                        f"{b['wilson_lower']:.2f}; the difference may be chance")
            va, vb = _shown(win["metrics"].get(metric), other["metrics"].get(metric))
            return (f"{head}: equal success, chosen by {metric} {va} {'<' if better == 'lower' else '>'} {vb} "
                    f"of {other_name}")
    return f"{head}: a full tie with {other_name}, chosen by the lower candidate index"


# --- 5. the design step (main process) --------------------------------------------------------------------------
def build_designer(cfg: TuneConfig, run_dir: Path):
    """The designer, built before anything else so a missing key or server fails before any training."""
    from fcca_mj.design.designers import make_designer

    if cfg.designer == "manual":  # its prompts and the saved replies live in each candidate's staging dir
        return make_designer("manual", step_dir=lambda k, j: staging_dir(run_dir, k, j), model=cfg.model)
    if cfg.designer == "scripted":
        return make_designer("scripted", seed=cfg.seed)
    if cfg.designer == "replay":
        if not cfg.replay_from:
            raise TuneError("the replay designer needs --replay-from rewards/<stored run>")
        return make_designer("replay", run=cfg.replay_from)
    return make_designer(cfg.designer, model=cfg.model, base_url=cfg.base_url, timeout=cfg.timeout)


def history_entry(rec: dict) -> dict:
    """One row of the feedback prompt's history table."""
    from fcca_mj.design.designers.scripted import read_weights

    n_ok = sum(1 for c in rec["candidates"] if c["state"] == "finished")
    note = f"{rec['phase']} on {rec['scenario']}; {n_ok}/{len(rec['candidates'])} candidates trained"
    if rec["chosen"] is None:
        errors = "; ".join(f"cand {c['candidate']}: {c['error']}" for c in rec["candidates"])
        return {"iteration": rec["iteration"], "metrics": {}, "note": f"{note}; every candidate failed: {errors}"[:600]}
    entry = {"iteration": rec["iteration"], "candidate": rec["chosen"], "metrics": rec["metrics"], "note": note}
    weights = read_weights(rec.get("reward_source") or "")
    if weights:
        entry["weights"] = weights
    else:
        entry["components"] = [k for k in (rec.get("components") or {}) if k != "(total)"]
    return entry


def design_request(cfg: TuneConfig, k: int, j: int, scenario, base: dict | None, records: list[dict]):
    from fcca_mj.design.designers import DesignRequest

    # the prompt states the episode rule the candidate will be trained under
    reach_and_stay = not make_config(**cfg.train_overrides).end_on_success
    if base is None:  # iteration 0, or every earlier iteration failed: the initial request (Algorithm 1 start)
        return dataclasses.replace(DesignRequest.initial(scenario=scenario, candidate=j, reach_and_stay=reach_and_stay,
                                                         targets=cfg.targets), iteration=k)
    n = base["metrics"].get("episodes", cfg.eval_episodes)
    evaluation = f"{n} evaluation episodes of the {base['scenario']} scenario"
    if base["scenario"] != scenario.name:
        evaluation += f" (Algorithm 1 is over: the next reward is trained on the {scenario.name} scenario)"
    # a worse current version would otherwise leave the model to guess the better one's code from its weights
    best, shown_best = best_record(records), None
    if best is not None and best["reward_source"] not in (None, base["reward_source"]):
        shown_best = (best["iteration"], best["reward_source"])
    return DesignRequest.feedback(iteration=k, metrics=base["metrics"], history=[history_entry(r) for r in records],
                                  previous_source=base["reward_source"], components=base.get("components"),
                                  evaluation=evaluation, scenario=scenario, candidate=j,
                                  reach_and_stay=reach_and_stay, best=shown_best, targets=cfg.targets)


class DesignerOutage(TuneError):
    """The design step's last attempt got no reply (HTTP error, timeout, connection): nothing is consumed."""


def design_candidate(cfg: TuneConfig, designer, request, staging: Path) -> None:
    """Ask the designer (errors fed back by design_reward) and store the step; design.json is written last.

    If the last attempt got no reply at all (an API outage), no design.json is written, so the step is
    not a failed candidate: `DesignerOutage` stops the run and `--resume` asks again.
    """
    from fcca_mj.design.designers import design_reward, write_attempts
    from fcca_mj.design.designers.base import API_KINDS

    fn, attempts = design_reward(designer, request, max_attempts=cfg.max_attempts)
    write_attempts(staging, attempts, system=request.system)
    if fn is None and attempts and attempts[-1].kind in API_KINDS:
        raise DesignerOutage(f"the designer got no reply ({attempts[-1].kind}: {attempts[-1].error})")
    if fn is not None:
        write_text_atomic(staging / "reward.py", fn.source.rstrip() + "\n")
    last = attempts[-1] if attempts else None
    write_json_atomic(staging / "design.json", {
        "ok": fn is not None, "stage": request.stage, "designer": designer.name, "model": designer.model,
        "attempts": len(attempts), "kinds": [a.kind for a in attempts],
        "error": None if fn is not None else f"no valid reward after {len(attempts)} attempt(s); last: "
                                             f"{last.kind if last else '?'}: {last.error if last else ''}"})


def use_start_reward(cfg: TuneConfig, staging: Path) -> None:
    from fcca_mj.design.reward_api import load_reward

    path = Path(cfg.start_reward)
    fn = load_reward(path)  # validated like any reward
    write_text_atomic(staging / "reward.py", fn.source.rstrip() + "\n")
    write_json_atomic(staging / "design.json", {"ok": True, "stage": "start_reward", "designer": None, "model": None,
                                                "start_reward": str(path), "attempts": 0, "kinds": [], "error": None})


# --- 6. the loop ------------------------------------------------------------------------------------------------
def phase_of(cfg: TuneConfig, k: int, records: list[dict]) -> tuple[str, str]:
    """("init", init_scenario) while Algorithm 1 runs, else ("online", scenario)."""
    reached = any(r["phase"] == "init" and r["chosen"] is not None and (r["metrics"]["success_rate"] or 0) >= cfg.eta
                  for r in records)
    if k < cfg.init_iterations and not reached:
        return "init", cfg.init_scenario
    return "online", cfg.scenario


def best_record(records: list[dict]) -> dict | None:
    """The best chosen version: among online iterations if any, else among init ones."""
    done = [r for r in records if r["chosen"] is not None]
    online = [r for r in done if r["phase"] == "online"]
    pool = online or done
    return min(pool, key=lambda r: selection_key({"state": "finished", "metrics": r["metrics"], "candidate": 0}) +
               (r["iteration"],)) if pool else None


def write_run_json(run_dir: Path, cfg: TuneConfig, designer, records: list[dict], state: str, created: str,
                   error: str | None = None, waiting: list[dict] | None = None) -> None:
    """run.json; `waiting` (state "waiting"): the manual designer's requests that have no reply yet."""
    from fcca_mj.task.metrics import git_revision

    best = best_record(records)
    write_json_atomic(run_dir / "run.json", {
        "schema": RUN_SCHEMA, "run": cfg.run, "state": state, "error": error, "config": cfg.model_dump(),
        "designer": {"name": designer.name, "model": designer.model, "is_llm": bool(designer.is_llm)},
        "seeds": {"train": {str(k): cfg.seed + k for k in range(cfg.iterations)}, "eval": cfg.seed},
        "selection_order": [f"{name} ({better})" for name, better in SELECTION_ORDER],
        "iterations_done": len(records), "iterations_total": cfg.iterations,
        "chosen": [{"iteration": r["iteration"], "phase": r["phase"], "scenario": r["scenario"],
                    "candidate": r["chosen"]} for r in records],
        "best": None if best is None else {"iteration": best["iteration"], "candidate": best["chosen"]},
        "waiting": waiting or [],
        "created": created, "updated": time.strftime("%Y-%m-%dT%H:%M:%S"), "git_revision": git_revision()})


ROW_FORMAT = "{:>4} {:<6} {:<8} {:>6} " + " ".join(f"{{:>{len(m.label)}}}" for m in metrics_of(TUNING_LOG)) + " {:>5}"
HEADER = ROW_FORMAT.format("iter", "phase", "scenario", "chosen", *(m.label for m in metrics_of(TUNING_LOG)), "ok/K")


def format_row(rec: dict) -> str:
    m = rec["metrics"] or {}
    n_ok = sum(1 for c in rec["candidates"] if c["state"] == "finished")
    return ROW_FORMAT.format(rec["iteration"], rec["phase"], rec["scenario"][:8],
                             "-" if rec["chosen"] is None else rec["chosen"],
                             *(metric.format(m.get(metric.key)) for metric in metrics_of(TUNING_LOG)),
                             f"{n_ok}/{len(rec['candidates'])}")


@dataclasses.dataclass
class TuneRun:
    """What every step of one run shares: its config (paths made absolute), designer, scenarios and log."""

    cfg: TuneConfig
    run_dir: Path
    designer: Designer
    created: str
    scenarios: dict[str, ScenarioConfig]
    log: Callable[[str], object]

    @property
    def train_root(self) -> Path:
        return Path(self.cfg.runs_root) / self.cfg.run

    def write_state(self, records: list[dict], state: str, error: str | None = None,
                    waiting: list[dict] | None = None) -> None:
        write_run_json(self.run_dir, self.cfg, self.designer, records, state, self.created, error=error,
                       waiting=waiting)

    def stored(self) -> dict:
        return read_json(self.run_dir / "run.json")


def check_inputs(cfg: TuneConfig) -> dict[str, ScenarioConfig]:
    """Load everything the run names (scenarios, Ray, start reward and policy); -> the scenarios by name."""
    from fcca_mj.task.scenario import load_scenario

    scenarios = {name: load_scenario(name) for name in {cfg.init_scenario, cfg.scenario, cfg.train_scenario} if name}
    if cfg.backend == "ray":
        require_ray()
    if cfg.start_reward:
        from fcca_mj.design.reward_api import load_reward

        load_reward(cfg.start_reward)
    if cfg.start_policy:
        from fcca_mj.rl.train import resolve_policy

        try:
            resolve_policy(cfg.start_policy)
        except TrainError as err:
            raise TuneError(f"start_policy: {err}") from None
    return scenarios


def with_absolute_paths(cfg: TuneConfig) -> TuneConfig:
    """The config as run.json stores it: paths absolute, so that `--resume` works from any directory."""
    absolute = {"runs_root": str(runs_root(cfg).resolve())}
    for key in ("start_reward", "start_policy", "replay_from", "train_scenario"):
        value = getattr(cfg, key)
        if not value:
            continue
        path = Path(value) if key == "train_scenario" else shipped(value)  # rewards/goal_only from anywhere
        if path.exists():
            absolute[key] = str(path.resolve())
    return cfg.model_copy(update=absolute)


def open_run(cfg: TuneConfig, root: str | Path | None, resume: bool, log) -> TuneRun:
    """Start the run directory, or find the one to resume. Everything that can fail on input fails here,
    before any training."""
    run_dir = rewards_root(root) / cfg.run
    if resume and not (run_dir / "run.json").exists():
        raise TuneError(f"--resume: {run_dir}/run.json does not exist; start a new run instead")
    scenarios = check_inputs(cfg)
    designer = build_designer(cfg, run_dir)
    if resume:
        created = read_json(run_dir / "run.json").get("created", "")
    else:
        if (run_dir / "run.json").exists():
            raise TuneError(f"{run_dir} already holds a run; resume it with --resume {run_dir} or choose another --run")
        run_dir.mkdir(parents=True, exist_ok=True)
        created = time.strftime("%Y-%m-%dT%H:%M:%S")
    run = TuneRun(with_absolute_paths(cfg), run_dir, designer, created, scenarios, log)
    if not resume:
        if run.train_root.exists():  # leftovers of an earlier run of this name must not be reused
            log(f"moved the earlier training dirs {run.train_root} aside to {move_aside(run.train_root)}")
        run.write_state([], "running")
    return run


@dataclasses.dataclass
class IterationPlan:
    """What iteration k designs its candidates from and how they train (its iteration.json records it)."""

    k: int
    phase: str
    scenario_name: str  # as the config names it (a name or a file)
    scenario: ScenarioConfig  # evaluation, selection and the feedback prompt
    train_scenario: str
    base: dict | None  # the record of the version the candidates are designed from (None: the initial request)
    warm: bool
    init_from: str | None
    transfer: dict | None
    n_cand: int
    train_kwargs: dict
    team_reward: float


def warm_start(run: TuneRun, k: int, base: dict | None, train_scenario: str) -> tuple[bool, str | None, dict | None]:
    """(whether to warm-start from the base version, the policy the candidates start from, the transfer
    across scenarios or None)."""
    cfg = run.cfg
    # a version that never succeeds has no skill to pass on, and its action head may sit saturated
    # past the clip, where PPO hardly moves it (docs/results.md): such a version is not warm-started from
    base_success = (base["metrics"].get("success_rate") or 0.0) if base else 0.0
    warm = base is not None and base_success >= cfg.warm_start_min_success
    if base is not None and not warm:
        run.log(f"  iter {k}: iter_{base['iteration']}/cand_{base['chosen']} has success "
                f"{base_success:.2f} < warm_start_min_success {cfg.warm_start_min_success}: "
                + (f"training from {cfg.start_policy}" if cfg.start_policy else "training from scratch"))
    init_from = (str(cand_dir(run.run_dir, base["iteration"], base["chosen"]) / "policy.zip") if warm
                 else cfg.start_policy)
    # across scenarios `init_from` copies the actor and re-initializes the critic's input layer
    # (train.warm_start); each training dir's warm_start.json names the layers left fresh
    base_train = base.get("train_scenario", base["scenario"]) if base else None
    transfer = ({"from": init_from, "from_scenario": base_train, "to_scenario": train_scenario}
                if warm and base_train != train_scenario else None)
    return warm, init_from, transfer


def plan_iteration(run: TuneRun, k: int, records: list[dict]) -> IterationPlan:
    """Iteration k's phase and scenarios, the version it designs from and what its candidates train with."""
    cfg = run.cfg
    phase, scenario_name = phase_of(cfg, k, records)
    if phase == "online" and records and records[-1]["phase"] == "init":
        last = records[-1]
        reached = last["chosen"] is not None and k < cfg.init_iterations
        run.log("  Algorithm 1 done: " + (f"success {last['metrics']['success_rate']:.2f} >= eta {cfg.eta}"
                                          if reached else f"{cfg.init_iterations} iteration(s) used without "
                                          f"success >= eta {cfg.eta}") + f"; Algorithm 2 on {cfg.scenario}")
    train_scenario = cfg.train_scenario if phase == "online" and cfg.train_scenario else scenario_name
    base = next((r for r in reversed(records) if r["chosen"] is not None), None)
    warm, init_from, transfer = warm_start(run, k, base, train_scenario)
    # a warm-started candidate already drives to the goal: it trains on the full scenario at once
    # candidates that train at once share the cores: the torch threads of each are its share of them
    n_cand = 1 if (k == 0 and cfg.start_reward) else cfg.candidates
    threads = 1 if cfg.backend == "ray" else max(1, usable_cores() // min(n_cand, parallel_candidates(cfg)))
    # no plateau stop unless train_overrides set `patience`: as for `fcca-mj train`, the late gains and the
    # learning-rate annealing of a run's last third are worth its budget
    train_kwargs = {"final_eval_episodes": cfg.eval_episodes, "torch_threads": threads,
                    **({"curriculum": "none"} if init_from else {}),
                    **cfg.train_overrides,
                    **(cfg.warm_train_overrides if warm else {}), "scenario": train_scenario,
                    "tier": cfg.tier, "total_steps": cfg.total_steps,
                    "seed": cfg.seed + k, "init_from": init_from}
    return IterationPlan(k=k, phase=phase, scenario_name=scenario_name, scenario=run.scenarios[scenario_name],
                         train_scenario=train_scenario,
                         base=base, warm=warm, init_from=init_from, transfer=transfer,
                         n_cand=n_cand,
                         train_kwargs=train_kwargs, team_reward=make_config(**train_kwargs).team_reward)


def prepare_staging(designer: Designer, final: Path, staging: Path) -> None:
    """The staging dir of a candidate that is not complete, keeping what of it can be reused."""
    if final.exists():  # a cand dir without its marker cannot come from this code; keep it, redo
        move_aside(final)
    # an interrupted design step: nothing in it is a version yet; but a manual one holds the
    # requests and the replies the person saved, and asking again reads them back
    if staging.exists() and not (staging / "design.json").exists() and designer.name != "manual":
        shutil.rmtree(staging)
    staging.mkdir(parents=True, exist_ok=True)


def design_step(run: TuneRun, plan: IterationPlan, j: int, staging: Path, records: list[dict]) -> None:
    """Candidate j's reward into its staging dir: the start reward in iteration 0, else the designer's."""
    if plan.k == 0 and run.cfg.start_reward:
        use_start_reward(run.cfg, staging)
    else:
        request = design_request(run.cfg, plan.k, j, plan.scenario, plan.base, records)
        design_candidate(run.cfg, run.designer, request, staging)


def candidate_job(run: TuneRun, plan: IterationPlan, j: int) -> dict:
    """What a worker needs to train, evaluate and store candidate j (plain data: it crosses processes)."""
    cfg, k = run.cfg, plan.k
    tdir = run.train_root / f"iter_{k}" / f"cand_{j}"
    return {"iteration": k, "candidate": j, "phase": plan.phase, "scenario": plan.scenario_name,
            "staging": str(staging_dir(run.run_dir, k, j)), "final": str(cand_dir(run.run_dir, k, j)),
            "label": f"ppo:{cfg.run}/iter_{k}/cand_{j}",
            "train_dir": str(tdir), "train": {**plan.train_kwargs, "reward": str(tdir / "reward.py")},
            "eval": {"seed": cfg.seed, "episodes": cfg.eval_episodes, "tier": cfg.tier,
                     "team_reward": plan.team_reward,
                     "extra": {"run": cfg.run, "iteration": k, "candidate": j, "phase": plan.phase,
                               "designer": run.designer.name, "model": run.designer.model,
                               "reward": f"{cfg.run}/iter_{k}/cand_{j}/reward.py"}}}


def design_candidates(run: TuneRun, plan: IterationPlan, records: list[dict]) -> tuple[list[dict], list[dict]]:
    """Design every candidate of the iteration that is not complete (a design step finished before, with its
    design.json, is reused); -> (their jobs, the manual designer's requests that have no reply yet)."""
    from fcca_mj.design.designers import AwaitingReply

    jobs, waiting = [], []
    for j in range(plan.n_cand):
        final, staging = cand_dir(run.run_dir, plan.k, j), staging_dir(run.run_dir, plan.k, j)
        if is_complete(final):
            continue
        prepare_staging(run.designer, final, staging)
        if not (staging / "design.json").exists():
            try:
                design_step(run, plan, j, staging, records)
            except AwaitingReply as err:  # the other candidates' requests are written out too
                waiting.append({"iteration": plan.k, "candidate": j, "prompt": str(err.prompt),
                                "response": str(err.response)})
                continue
            except DesignerOutage as err:
                raise DesignerOutage(f"iter {plan.k} cand {j}: {err}") from None
        jobs.append(candidate_job(run, plan, j))
    return jobs, waiting


def train_and_evaluate(run: TuneRun, runner: CandidateRunner, plan: IterationPlan, jobs: list[dict]) -> list[dict]:
    """Run the designed candidates; -> the result of every candidate of the iteration, earlier ones included."""
    for res in runner.run(jobs):
        m = res.get("metrics") or {}
        run.log(f"  iter {plan.k} cand {res['candidate']}: {res['state']}"
                + (f", success {m['success_rate']:.2f}" if m else f" ({res.get('error')})"))
    return [read_json(cand_dir(run.run_dir, plan.k, j) / "result.json") for j in range(plan.n_cand)]


def iteration_record(cfg: TuneConfig, plan: IterationPlan, results: list[dict], chosen: int | None,
                     reason: str) -> dict:
    """iteration.json, as far as it does not depend on the chosen version's files."""
    base = plan.base
    return {"schema": ITERATION_SCHEMA, "iteration": plan.k, "phase": plan.phase, "scenario": plan.scenario_name,
            "train_scenario": plan.train_scenario,
            "chosen": chosen, "base": None if base is None else {"iteration": base["iteration"],
                                                                "candidate": base["chosen"]},
            "init_from": plan.init_from, "transfer": plan.transfer, "train_seed": cfg.seed + plan.k,
            "eval_seed": cfg.seed,
            "candidates": [{"candidate": r["candidate"], "state": r["state"], "error": r["error"],
                            "metrics": r["metrics"], **success_interval(r["metrics"] or {}),
                            "key": [None if isinstance(x, float) and math.isinf(x) else x
                                    for x in selection_key(r)]} for r in results],
            "selection_reason": reason,
            "metrics": None, "components": None, "reward_source": None, "reward_sha256": None}


def keep_chosen_version(cdir: Path, result: dict) -> dict:
    """Copy the chosen candidate's policy (and training log) beside its reward; -> its fields of iteration.json."""
    train_dir = Path(result["train_dir"])
    copy_policy(train_dir, cdir)
    if (train_dir / "train_log.csv").is_file():  # the report's curves, where runs/ is not
        shutil.copy2(train_dir / "train_log.csv", cdir / "train_log.csv")
    source = (cdir / "reward.py").read_text(encoding="utf-8")
    return dict(metrics=result["metrics"], components=result["components"], reward_source=source,
                reward_sha256=hashlib.sha256(source.encode()).hexdigest(), train_dir=result["train_dir"],
                env_steps=(result.get("train_status") or {}).get("env_steps"))


def record_iteration(run: TuneRun, plan: IterationPlan, results: list[dict]) -> dict:
    """Select the best candidate, keep its policy and write iteration.json: the iteration is complete from then on."""
    chosen, reason = choose(results), selection_reason(results)
    rec = iteration_record(run.cfg, plan, results, chosen, reason)
    base = plan.base
    if chosen is not None:
        rec.update(keep_chosen_version(cand_dir(run.run_dir, plan.k, chosen), results[chosen]))
    else:
        run.log(f"  iter {plan.k}: every candidate failed; " + (
            f"the best version so far stays iter_{base['iteration']}/cand_{base['chosen']}" if base else
            "no version yet: the next iteration asks the initial request again"))
    run.log(f"  iter {plan.k} selection: {reason}")
    write_json_atomic(iter_dir(run.run_dir, plan.k) / "iteration.json", rec)
    return rec


def finish_run(run: TuneRun, records: list[dict]) -> dict:
    """The final run.json: "failed" when the last iteration chose nothing (it shows in the exit code)."""
    last = records[-1] if records else None
    if last is not None and last["chosen"] is None:
        errors = "; ".join(f"cand {c['candidate']}: {c['error']}" for c in last["candidates"])
        run.write_state(records, "failed",
                        error=f"the last iteration (iter_{last['iteration']}) produced no valid candidate: {errors}")
    else:
        run.write_state(records, "finished")
    best = best_record(records)
    if best is not None:
        run.log(f"best version: iter_{best['iteration']}/cand_{best['chosen']} "
                f"(success {best['metrics']['success_rate']:.2f} on {best['scenario']})")
    return run.stored()


def outage_message(run_dir: Path, err: DesignerOutage) -> str:
    """One message: which design step got no reply, and how to go on."""
    return (f"{err}; nothing was consumed: continue with `fcca-mj tune --resume {run_dir}` once the API answers "
            "(--timeout raises the client timeout)")


def waiting_message(run_dir: Path, waiting: list[dict]) -> str:
    """One message: where each request is, where its reply goes, and how to go on."""
    pairs = "\n".join(f"  {w['prompt']}\n    -> {w['response']}" for w in waiting)
    return (f"waiting for {len(waiting)} repl{'y' if len(waiting) == 1 else 'ies'}: paste each prompt.md into your "
            f"chat LLM (a new chat for each candidate) and save its reply verbatim as the response.md beside it:\n"
            f"{pairs}\nthen continue with: fcca-mj tune --resume {run_dir}")


def tune(cfg: TuneConfig, root: str | Path | None = None, resume: bool = False, log=print) -> dict:
    """Run (or resume) a tuning run; returns the final run.json. Raises TuneError for bad input."""
    from fcca_mj.design.designers import ReplayExhausted

    run = open_run(cfg, root, resume, log)
    log(f"tuning run {run.run_dir} ({run.designer.name}, model {run.designer.model}): {run.cfg.iterations} "
        f"iterations x {run.cfg.candidates} candidates x {run.cfg.total_steps} steps; selection: "
        + " > ".join(n for n, _ in SELECTION_ORDER))
    log(HEADER)
    records: list[dict] = []
    with RunLock(run.run_dir, TuneError), CandidateRunner(run.cfg) as runner:
        if resume:  # e.g. no longer "waiting" once the replies are there
            run.write_state(load_run(run.run_dir)[1], "running")
        for k in range(run.cfg.iterations):
            done = completed_iteration(run.run_dir, k)
            if done is not None:
                records.append(done)
                log(format_row(done) + "  (done before)")
                continue
            plan = plan_iteration(run, k, records)
            try:
                jobs, waiting = design_candidates(run, plan, records)
            except ReplayExhausted as err:
                run.write_state(records, "failed", error=str(err))
                raise TuneError(str(err)) from None
            except DesignerOutage as err:
                error = outage_message(run.run_dir, err)
                run.write_state(records, "failed", error=error)
                log(f"  {error}")
                return run.stored()
            if waiting:  # nothing trains before every candidate of the iteration has its reward
                run.write_state(records, "waiting", waiting=waiting)
                log(waiting_message(run.run_dir, waiting))
                return run.stored()
            results = train_and_evaluate(run, runner, plan, jobs)
            records.append(record_iteration(run, plan, results))
            run.write_state(records, "running")
            log(format_row(records[-1]))
    return finish_run(run, records)


def load_run(run_dir: str | Path) -> tuple[dict, list[dict]]:
    """(run.json, the complete iteration records in order)."""
    run_dir = Path(run_dir)
    if not (run_dir / "run.json").exists():
        raise TuneError(f"{run_dir} holds no run.json (not a tuning run directory)")
    run = read_json(run_dir / "run.json")
    records = []
    for k in range(run["config"]["iterations"]):
        rec = completed_iteration(run_dir, k)
        if rec is None:
            break
        records.append(rec)
    return run, records


def resume_config(run_dir: str | Path, **overrides) -> TuneConfig:
    """The stored config of a run; only execution settings (backend, workers) may change."""
    allowed = {"backend", "workers", "timeout"}
    bad = sorted(k for k, v in overrides.items() if v is not None and k not in allowed)
    if bad:
        raise TuneError(f"--resume: run.json holds the config; {', '.join(bad)} cannot change on resume "
                        f"(only {', '.join(sorted(allowed))})")
    run, _ = load_run(run_dir)
    # runs older than these options always warm-started and stated no target levels
    stored = {"warm_start_min_success": 0.0, "targets": {}, **run["config"]}
    return make_tune_config(**{**stored, **{k: v for k, v in overrides.items() if v is not None}})
