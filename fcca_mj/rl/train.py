"""Training: SB3 PPO with one policy shared by all robots, CTDE networks, a plateau stopping rule.

A run directory holds `config.json`, `policy.zip` (+ `vecnormalize.pkl`; the last policy, or with
`final_policy="best"` the copy of `best/`, the evaluated one with the highest success), `train_log.csv`,
TensorBoard logs under `tb/`, `checkpoints/` (for `--resume`), `eval.json`
and `status.json` ({"state": "running" | "finished" | "interrupted" | "failed", ...}).

Budgets count environment steps: one decision of the whole team (three agent steps).
"""

from __future__ import annotations

import json
import time
import traceback
from functools import partial
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import CallbackList
from stable_baselines3.common.vec_env import VecNormalize

from fcca_mj import shipped
from fcca_mj.config import TrainConfig, TrainError, make_config  # noqa: F401 (make_config: re-exported)
from fcca_mj.rl.callbacks import (ActorFreeze, Checkpoint, Curriculum, EpisodeStats, KeepBest, PeriodicEvaluation,
                                  PlateauRule, PlateauStop, RewardTerms, TrainLog, TrainProgress, team_steps,
                                  tensorboard_logger)
from fcca_mj.rl.evaluate import evaluate, policy_actor, write_json_atomic
from fcca_mj.rl.policy import CTDEPolicy
from fcca_mj.rl.policy_files import copy_policy, save_policy
from fcca_mj.rl.value_norm import ValueNormPPO
from fcca_mj.run_lock import RunLock
from fcca_mj.run_state import StatusHeartbeat, check_start, write_status
from fcca_mj.task.env import FCCAVecEnv
from fcca_mj.task.fcca_task import RewardFailure
from fcca_mj.task.scenario import load_scenario


def load_reward_fn(path: str):
    from fcca_mj.design.reward_api import load_reward

    return load_reward(path)


def resolve_policy(path: str | Path) -> Path:
    p = shipped(path)  # e.g. rewards/progress_safe/policy.zip from outside the checkout
    if p.is_dir():
        p = p / "policy.zip"
    if not p.exists():
        raise TrainError(f"policy not found: {p} (give a run directory holding policy.zip, or the .zip file)")
    return p


def warm_start(model: PPO, path: str | Path) -> list[str]:
    """Copy every parameter of the policy at `path` whose name and shape match into `model`.

    Across scenarios (Algorithm 1 on `simple` -> Algorithm 2 on `complex`) the global state, hence the
    critic's input layer, grows with the obstacle count, while the decentralized actor is the same; the
    layers that do not match keep their fresh initialization. Returns their names.
    """
    state, old = model.policy.state_dict(), load_policy(path).policy.state_dict()
    fresh = [name for name, value in state.items() if name not in old or old[name].shape != value.shape]
    state.update({name: old[name].clone() for name in state if name not in fresh})
    model.policy.load_state_dict(state)
    return fresh


def learning_rate(cfg: TrainConfig) -> float | partial:
    """The config's learning rate: constant, or annealed to `final_learning_rate` over `anneal_fraction`.

    SB3 calls a schedule with the share of the budget still to train (1 -> 0); np.interp holds the rate
    above `anneal_fraction` and ramps it below. Built from numpy alone, so the schedule SB3 pickles into
    policy.zip names no fcca_mj module and loads whatever becomes of this one.
    """
    if cfg.final_learning_rate is None:
        return cfg.learning_rate
    return partial(np.interp, xp=[0.0, cfg.anneal_fraction], fp=[cfg.final_learning_rate, cfg.learning_rate])


def _loaded_objects(rate: float | partial) -> dict:
    """What PPO.load takes from us rather than from the file: the policy class, and the learning-rate
    schedule, so a file written with another schedule (or one pickled by an older version) loads all the
    same; the optimizer's current rate is restored from the file."""
    return {"policy_class": CTDEPolicy, "learning_rate": rate, "lr_schedule": None}


def load_policy(path: str | Path) -> PPO:
    """The PPO model saved at `path` (a run directory or a .zip); TrainError naming the file if it is
    missing or cannot be loaded (truncated, empty, not a policy)."""
    p = resolve_policy(path)
    if not p.is_file():
        raise TrainError(f"policy {p} is not a file (give a run directory holding policy.zip, or the .zip file)")
    try:
        return PPO.load(p, device="cpu", custom_objects=_loaded_objects(0.0))
    except Exception as err:  # noqa: BLE001 - SB3 raises whatever zipfile, pickle or torch raise on bad bytes
        reason = str(err).splitlines()[0][:200] if str(err) else ""
        raise TrainError(f"policy {p} cannot be loaded ({type(err).__name__}{': ' + reason if reason else ''}); "
                         "give a policy.zip written by `fcca-mj train` or `imitate`") from None


def build_model(cfg: TrainConfig, env) -> PPO:
    """The PPO model of a training config (also the one `imitate` fits, so its policy.zip warm-starts `train`)."""
    policy_kwargs = {"features_extractor_kwargs": {"encoder": cfg.encoder, "critic_input": cfg.critic_input,
                                                   "obstacle_context": cfg.obstacle_context, "hidden": cfg.hidden},
                     "bounded_mean": cfg.tanh_mean, "value_norm": cfg.value_norm}
    if cfg.action_space == "continuous":
        policy_kwargs["log_std_init"] = cfg.log_std_init
    else:
        policy_kwargs["stop_radius"] = load_scenario(cfg.scenario).goal_tolerance
    return ValueNormPPO(CTDEPolicy, env, learning_rate=learning_rate(cfg), n_steps=cfg.n_steps,
                        batch_size=cfg.batch_size, n_epochs=cfg.n_epochs, gamma=cfg.gamma,
                        gae_lambda=cfg.gae_lambda, clip_range=cfg.clip_range, ent_coef=cfg.ent_coef,
                        max_grad_norm=cfg.max_grad_norm, target_kl=cfg.target_kl, policy_kwargs=policy_kwargs,
                        seed=cfg.seed, device="cpu", verbose=0)


def train(cfg: TrainConfig, out: str | Path, resume: bool = False, progress: bool = True,
          overwrite: bool = False) -> dict:
    """Train and evaluate; returns the final status dict. Never leaves a half-written policy.

    Every input (scenario, reward, init_from) is checked before anything is written to `out`; a
    directory holding an earlier run is refused unless `resume` (continue it) or `overwrite` (replace
    it) is given, with a message naming the one that works (`run_state.check_start`).
    """
    run = Path(out)
    if resume:
        cfg = _resumed_config(run, cfg)
    scenario = load_scenario(cfg.scenario)  # fails early on an unknown scenario
    reward_fn = load_reward_fn(cfg.reward)
    if cfg.init_from and not resume:  # a missing, corrupt or mismatched policy is refused before `out` is touched
        _require_same_action_head(load_policy(cfg.init_from), cfg)
    try:
        run.mkdir(parents=True, exist_ok=True)
    except OSError as err:  # e.g. --out under a regular file
        raise TrainError(f"cannot create the run directory {run}: {err.strerror or err}") from None
    with RunLock(run, TrainError):
        check_start(run, resume, overwrite, TrainError)  # under the lock: two starts cannot both pass
        if resume:
            _require_steps_left(run, cfg)
        return _train(cfg, run, scenario, reward_fn, resume, progress)


def _require_same_action_head(init: PPO, cfg: TrainConfig) -> None:
    """A warm start copies the action head as it is: with the tanh added or removed it would act differently."""
    if init.policy.bounded_mean != cfg.tanh_mean:  # CTDEPolicy always sets it, old policy files included
        setting = "true" if init.policy.bounded_mean else "false"
        raise TrainError(f"--init-from {cfg.init_from}: that policy was trained with bounded_mean={setting}; "
                         f"give --set bounded_mean={setting} to continue it")


def _resumed_config(run: Path, cfg: TrainConfig) -> TrainConfig:
    """The saved config of the run in `run`, with the larger of the two step budgets."""
    try:
        saved = json.loads((run / "config.json").read_text())
        saved["total_steps"] = max(int(saved["total_steps"]), cfg.total_steps)
        # a run saved before a schedule field existed goes on as it ran: constant, or annealed over the whole run
        saved.setdefault("final_learning_rate", None)
        saved.setdefault("anneal_fraction", 1.0)
        saved.setdefault("value_norm", False)  # and one saved before value normalization, without it
    except FileNotFoundError:
        raise TrainError(f"--resume: {run} holds no run (no config.json); start one there without --resume"
                         ) from None
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise TrainError(f"--resume: {run}/config.json is unreadable ({type(err).__name__}: {err}); start the "
                         "run again with --overwrite") from None
    return make_config(**saved)


def _require_steps_left(run: Path, cfg: TrainConfig) -> None:
    """A resumed run must have steps left to train (`check_start` has found its checkpoint)."""
    done = int(json.loads((run / "checkpoints" / "state.json").read_text())["env_steps"])
    if done >= cfg.total_steps:
        raise TrainError(f"--resume: {run} has trained {done} of its {cfg.total_steps} env steps; give a larger "
                         "--total-steps to continue it")


def training_vec_env(cfg: TrainConfig, scenario, reward_fn) -> FCCAVecEnv:
    """The envs a training steps, as `cfg` sets them up."""
    return FCCAVecEnv(scenario, cfg.tier, n_envs=cfg.n_envs, reward_fn=reward_fn, seed=cfg.seed,
                      team_reward=cfg.team_reward, end_on_collision=cfg.end_on_collision, action_kind=cfg.action_space,
                      end_on_success=cfg.end_on_success)


def _train(cfg: TrainConfig, run: Path, scenario, reward_fn, resume: bool, progress: bool) -> dict:
    write_json_atomic(run / "config.json", cfg.model_dump())
    torch.set_num_threads(cfg.threads)

    vec = training_vec_env(cfg, scenario, reward_fn)
    state = {}
    vec.task.set_curriculum(cfg.curriculum)
    if resume:
        state = json.loads((run / "checkpoints" / "state.json").read_text())
        vec.task.set_curriculum(cfg.curriculum, state.get("curriculum_level", vec.task.levels))
        env = VecNormalize.load(str(run / "checkpoints" / "vecnormalize.pkl"), vec)
        # the schedule comes from the config, not the checkpoint: a larger budget moves the ramp's end to it
        model = ValueNormPPO.load(run / "checkpoints" / "policy.zip", env=env, device="cpu",
                                  custom_objects=_loaded_objects(learning_rate(cfg)))
        start = state["env_steps"]
    else:
        model = build_model(cfg, VecNormalize(vec, norm_obs=False, norm_reward=True, gamma=cfg.gamma))
        if cfg.init_from:
            fresh = warm_start(model, cfg.init_from)
            write_json_atomic(run / "warm_start.json", {"from": str(resolve_policy(cfg.init_from)), "fresh": fresh})
        start = 0
    model.set_logger(tensorboard_logger(run / "tb", vec.n_agents))  # SB3's own would log per agent step

    stats, terms = EpisodeStats(vec), RewardTerms(vec)
    bar = TrainProgress(stats, vec, cfg.total_steps, start, disable=not progress)
    best = KeepBest(run / "best", state)
    stop = PlateauStop(PlateauRule(cfg.patience, cfg.min_delta, cfg.loss_tolerance, cfg.eval_episodes), vec.task, state)
    checkpoint = Checkpoint(run / "checkpoints", vec.task, parts=[stop, best])
    evaluation = PeriodicEvaluation(partial(_evaluate_during_training, cfg), cfg.eval_every, vec.n_agents,
                                    after_eval=[TrainLog(run / "train_log.csv", stats, vec.task), best, stop,
                                                checkpoint], state=state)
    heartbeat = StatusHeartbeat(run, vec.n_agents, cfg.total_steps, start)
    heartbeat.write(start)
    callbacks = [ActorFreeze(cfg.freeze_actor_steps, vec.n_agents), stats, bar, terms, evaluation, heartbeat]
    if cfg.curriculum != "none":
        callbacks.append(Curriculum(vec, cfg.curriculum_threshold, cfg.curriculum_window, cfg.curriculum_steps))

    t0 = time.perf_counter()
    remaining = cfg.total_steps * vec.n_agents - model.num_timesteps
    _term_as_interrupt()
    try:
        if remaining > 0:
            model.learn(total_timesteps=remaining, callback=CallbackList(callbacks), reset_num_timesteps=False,
                        tb_log_name="ppo", progress_bar=False)
    except RewardFailure as err:
        return write_status(run, "failed", error=str(err), env_steps=team_steps(model, vec.n_agents),
                            wall_time_s=round(time.perf_counter() - t0, 1))
    except KeyboardInterrupt:
        checkpoint.save()
        write_status(run, "interrupted", env_steps=team_steps(model, vec.n_agents),
                     wall_time_s=round(time.perf_counter() - t0, 1))
        raise
    except Exception as err:  # noqa: BLE001 - e.g. NaN in the networks: the run failed, status.json says so
        return write_status(run, "failed", error=f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}",
                            env_steps=team_steps(model, vec.n_agents), wall_time_s=round(time.perf_counter() - t0, 1),
                            traceback=traceback.format_exc())
    finally:
        bar.close()
        model.logger.close()
    train_wall = time.perf_counter() - t0
    steps = team_steps(model, vec.n_agents)
    checkpoint.save()
    if terms.steps:  # mean of each scaled reward term per agent step, over the whole training
        write_json_atomic(run / "components.json", terms.means())
    if cfg.final_policy == "best" and best.best_steps is not None:
        copy_policy(run / "best", run)
        model = load_policy(run)
        kept = {"policy": "best", "policy_env_steps": best.best_steps, "best_eval_success": best.best_success}
    else:
        save_policy(model, run)
        kept = {"policy": "last", "policy_env_steps": steps}
    final = evaluate(scenario, cfg.tier, policy_actor(model), f"ppo:{Path(cfg.reward).name}", seeds=[cfg.seed],
                     n_per_seed=cfg.final_eval_episodes, progress=progress, out=run / "eval.json",
                     extra={"env_steps": steps, "train_wall_time_s": train_wall,
                            "stop_reason": stop.stop_reason, "reward": cfg.reward, **kept},
                     task_kwargs={"team_reward": cfg.team_reward})
    return write_status(run, "finished", env_steps=steps, stop_reason=stop.stop_reason,
                        train_wall_time_s=train_wall, success_rate=final["metrics"]["success_rate"], **kept)


def _evaluate_during_training(cfg: TrainConfig, model: PPO) -> dict:
    """The periodic evaluation's metrics: deterministic, on the full scenario, quietly."""
    report = evaluate(load_scenario(cfg.scenario), cfg.tier, policy_actor(model), "ppo", seeds=[cfg.seed],
                      n_per_seed=cfg.eval_episodes, n_envs=min(16, cfg.eval_episodes), progress=False,
                      task_kwargs={"team_reward": cfg.team_reward})
    return report["metrics"]


def _term_as_interrupt() -> None:
    """SIGTERM (a scheduler or `kill`) ends training like Ctrl-C: checkpoint, status "interrupted"."""
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():
        def handler(signum, frame):
            raise KeyboardInterrupt

        signal.signal(signal.SIGTERM, handler)
