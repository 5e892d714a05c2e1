"""Training: SB3 PPO with one policy shared by all robots, CTDE networks, a plateau stopping rule.

A run directory holds `config.json`, `policy.zip` (+ `vecnormalize.pkl`; the last policy, or with
`final_policy="best"` the copy of `best/`, the evaluated one with the highest success), `train_log.csv`,
TensorBoard logs under `tb/`, `checkpoints/` (for `--resume`), `eval.json`
and `status.json` ({"state": "running" | "finished" | "interrupted" | "failed", ...}).

Budgets count environment steps: one decision of the whole team (three agent steps).
"""

from __future__ import annotations

import csv
import json
import time
import traceback
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.vec_env import VecNormalize
from tqdm import tqdm

from fcca_mj import REWARDS, shipped
from fcca_mj.env import FCCAVecEnv
from fcca_mj.evaluate import evaluate, policy_actor, write_json_atomic
from fcca_mj.policy import CTDEPolicy
from fcca_mj.policy_files import copy_policy, save_policy
from fcca_mj.progress import progress_bar
from fcca_mj.run_lock import RunLock
from fcca_mj.run_state import StatusHeartbeat, check_start, write_status
from fcca_mj.scenario import load_scenario
from fcca_mj.task import RewardFailure

DEFAULT_REWARD = "human"


class TrainConfig(BaseModel):
    """Everything that defines a training run. Unknown keys are an error."""

    model_config = ConfigDict(extra="forbid")

    reward: str = Field(str(REWARDS / DEFAULT_REWARD), description="reward directory or reward.py")
    scenario: str = "complex"
    tier: Literal["planar", "wheeled"] = "planar"
    total_steps: int = Field(1_000_000, gt=0, description="hard budget in environment (team) steps")
    seed: int = 0
    n_envs: int = Field(16, gt=0)
    n_steps: int = Field(128, gt=0, description="rollout length per env slot")
    batch_size: int = Field(1024, gt=0)
    n_epochs: int = Field(5, gt=0, description="PPO epochs per update (the paper used 15: three times the compute "
                          "per step, and no faster learning measured here)")
    learning_rate: float = Field(5e-4, gt=0)
    gamma: float = Field(0.99, gt=0, le=1)
    gae_lambda: float = Field(0.95, gt=0, le=1)
    clip_range: float = Field(0.2, gt=0)
    ent_coef: float = Field(0.0, ge=0)
    max_grad_norm: float = Field(0.5, gt=0)
    target_kl: float | None = Field(None, gt=0, description="stop an update's epochs early once the approximate KL "
                                    "to the rollout policy exceeds 1.5 x this (SB3); keeps fine-tuning near a warm start")
    encoder: Literal["lstm", "deepset", "mlp"] = Field(
        "deepset", description="obstacle encoder of the actor: 'lstm' is the paper's (several times slower to update)")
    critic_input: Literal["global", "global+local"] = Field(
        "global+local", description="what the value network reads: the global state (the paper's CTDE critic), or the "
        "global state plus the agent's local view (MAPPO's agent-specific state; the actor is the same either way)")
    obstacle_context: bool = Field(False, description="the obstacle encoder sees, with every obstacle, the agent's own "
                                   "goal and velocity and the obstacle's velocity relative to it (see ActorEncoder)")
    hidden: int = Field(128, gt=0, description="width of the actor's layers (the paper's 128)")
    bounded_mean: bool = Field(False, description="tanh on the policy's mean action, so it cannot drift past the "
                               "env's [-1, 1] clip where every sample becomes the same action (see CTDEPolicy)")
    log_std_init: float = Field(-0.5, description="initial log std of the Gaussian policy (SB3's default is 0: "
                                "std 1 of the unit action, which makes the robots bump into each other at the start)")
    team_reward: float = Field(0.5, ge=0, le=1, description="weight of the team mean in each agent's reward")
    end_on_collision: bool = Field(True, description="training episodes end at the first collision (evaluation "
                                   "always ends them: success needs no collision either way)")
    end_on_success: bool = Field(True, description="training episodes end when the team has arrived; false: they go "
                                 "on to the time limit, so a reward paid while the team is at its goals is paid on "
                                 "every step it stays there (evaluation always ends at success)")
    eval_every: int = Field(50_000, gt=0, description="environment steps between evaluations")
    eval_episodes: int = Field(20, gt=0)
    patience: int = Field(6, gt=0, description="evaluations without progress before stopping")
    min_delta: float = Field(0.01, ge=0, description="eval success gain that counts as progress")
    loss_tolerance: float = Field(0.1, ge=0, description="relative policy-loss change that counts as converged")
    final_eval_episodes: int = Field(100, gt=0)
    final_policy: Literal["last", "best"] = Field(
        "last", description="the policy the run keeps: the last one, or the checkpoint with the highest evaluation "
        "success (the latest of equals), as SB3's EvalCallback keeps best_model")
    init_from: str | None = Field(None, description="run directory or policy.zip to warm-start from")
    freeze_actor_steps: int = Field(0, ge=0, description="env steps during which only the critic learns: after a "
                                    "warm start (e.g. behaviour cloning) a fresh critic's noisy advantages would "
                                    "otherwise undo the copied actor")
    torch_threads: int = Field(1, gt=0)
    action_space: Literal["continuous", "discrete"] = Field(
        "continuous", description="'continuous': a velocity in the unit box; 'discrete': the paper's 18 headings x "
        "5 speeds (0.2-1.0 of max speed, no standing still away from the goal; a robot inside the goal tolerance "
        "stops), as the authors' MAPPO trains")
    curriculum: Literal["none", "obstacles", "distance"] = Field(
        "distance", description="ease training episodes and harden them as training succeeds (see Curriculum): "
        "'obstacles' activates the scenario's obstacles one by one, 'distance' starts the team on its goals and "
        "moves the start out to the scenario's in tenths; evaluation always uses the full scenario")
    curriculum_threshold: float = Field(0.7, gt=0, le=1, description="training success rate, over the last "
                                        "curriculum_window episodes at the current level, that moves to the next")
    curriculum_window: int = Field(100, gt=0, description="training episodes that judge a curriculum level")
    curriculum_steps: int = Field(500_000, gt=0, description="env steps by which the last level is reached whatever "
                                  "the success (a linear ramp that bounds the gated one from below)")

    @field_validator("reward")
    @classmethod
    def _shipped_reward(cls, v: str) -> str:
        return str(shipped(v))  # a shipped name (rewards/human, human) works from any directory


class TrainError(ValueError):
    """Bad training input; the message names the field and the fix."""


def make_config(**kwargs) -> TrainConfig:
    try:
        return TrainConfig(**kwargs)
    except ValidationError as err:
        msgs = []
        for e in err.errors():
            field = ".".join(str(x) for x in e["loc"])
            msgs.append(f"train config: unknown key {field!r}" if e["type"] == "extra_forbidden"
                        else f"train config: field {field!r}: {e['msg']}")
        raise TrainError("\n".join(msgs)) from None


def load_reward_fn(path: str):
    from fcca_mj.reward_api import load_reward

    return load_reward(path)


class PlateauRule:
    """'Train until the loss converges': stop once evaluation success and policy loss have both plateaued.

    Plateau: over the last `patience` evaluations, success never beat the best before them by more
    than `min_delta`, and the mean policy loss of that window moved less than `loss_tolerance` (relative)
    from the window before it. A run without any successful evaluation yet never stops here: from
    scratch, a policy can hold the triangle and wait (flat loss, 0 % success) for a long time before
    its first success. The step budget stays the hard bound.
    """

    def __init__(self, patience: int, min_delta: float, loss_tolerance: float):
        self.patience, self.min_delta, self.loss_tolerance = patience, min_delta, loss_tolerance
        self.success: list[float] = []
        self.loss: list[float] = []

    def update(self, success: float, policy_loss: float) -> bool:
        self.success.append(success)
        self.loss.append(policy_loss)
        p = self.patience
        if len(self.success) < 2 * p or max(self.success) <= 0:  # a run that never succeeded has not converged
            return False
        before, window = self.success[:-p], self.success[-p:]
        no_gain = max(window) <= max(before) + self.min_delta
        old, new = np.mean(self.loss[-2 * p:-p]), np.mean(self.loss[-p:])
        flat = abs(new - old) <= self.loss_tolerance * max(abs(old), 1e-8)
        return bool(no_gain and flat)


class TrainMonitor(BaseCallback):
    """Progress bar, CSV log, periodic evaluation, checkpoints and the stopping rule."""

    def __init__(self, cfg: TrainConfig, run: Path, vec: FCCAVecEnv, start_steps: int = 0, state: dict | None = None,
                 progress: bool = True):
        super().__init__()
        self.cfg, self.run, self.vec = cfg, run, vec
        self.n_agents = vec.n_agents
        self.rule = PlateauRule(cfg.patience, cfg.min_delta, cfg.loss_tolerance)
        state = state or {}
        self.rule.success, self.rule.loss = state.get("eval_success", []), state.get("eval_loss", [])
        self.best_success = state.get("best_success", -1.0)
        self.best_steps = state.get("best_steps")
        self.next_eval = state.get("next_eval", cfg.eval_every)
        self.recent: list[float] = []
        self.ep_returns = np.zeros(vec.n_envs)
        self.recent_returns: list[float] = []
        self.losses: list[float] = []
        self.component_totals: dict[str, float] = {}
        self.component_count = 0
        self.stop_reason = "budget"
        self.bar = progress_bar(total=cfg.total_steps, initial=start_steps, unit="step", desc="train",
                                dynamic_ncols=True, disable=not progress, mininterval=1.0, smoothing=0.0)  # ETA from the mean rate: steady
        self.t0 = time.perf_counter()
        self.log_path = run / "train_log.csv"
        new = not self.log_path.exists()
        self.log_file = open(self.log_path, "a", newline="")
        self.log = csv.writer(self.log_file)
        if new:
            self.log.writerow(["env_steps", "wall_s", "train_success", "train_return", "eval_success",
                               "eval_collision", "eval_time_s", "eval_formation", "policy_loss", "value_loss",
                               "curriculum_level"])

    def env_steps(self) -> int:
        return self.num_timesteps // self.n_agents

    def _on_rollout_end(self) -> None:
        """Log each scaled reward term as reward/<name> (mean per agent step over the rollout)."""
        vec = self.vec
        if vec.component_steps:
            for name, total in vec.component_sums.items():
                self.logger.record(f"reward/{name}", total / vec.component_steps)
                self.component_totals[name] = self.component_totals.get(name, 0.0) + total
            self.component_count += vec.component_steps
            vec.component_sums, vec.component_steps = {}, 0

    def _on_rollout_start(self) -> None:
        # before every rollout, hence before every update: the actor learns once freeze_actor_steps have passed
        set_actor_trainable(self.model.policy, self.env_steps() >= self.cfg.freeze_actor_steps)
        v = self.model.logger.name_to_value.get("train/policy_gradient_loss")
        if v is not None:
            self.losses.append(float(v))

    def _on_step(self) -> bool:
        rewards = self.locals["rewards"].reshape(self.vec.n_envs, self.n_agents).mean(axis=1)
        self.ep_returns += rewards
        dones = self.locals["dones"].reshape(self.vec.n_envs, self.n_agents)[:, 0]
        for e in np.flatnonzero(dones):
            self.recent_returns = (self.recent_returns + [float(self.ep_returns[e])])[-100:]
            self.ep_returns[e] = 0.0
        for m in self.vec.pop_finished():
            self.recent = (self.recent + [float(m.success)])[-100:]
        self.bar.n = min(self.env_steps(), self.cfg.total_steps)
        if self.n_calls % 20 == 0:
            task = self.vec.task
            extra = {task.curriculum: f"{task.level}/{task.levels}"} if task.level < task.levels else {}
            self.bar.set_postfix(success=f"{np.mean(self.recent) if self.recent else 0:.2f}",
                                 ret=f"{np.mean(self.recent_returns) if self.recent_returns else 0:.1f}", **extra)
            self.bar.refresh()
        if self.env_steps() >= self.next_eval:
            self.next_eval += self.cfg.eval_every
            return self._evaluate_and_checkpoint()
        return True

    def _evaluate_and_checkpoint(self) -> bool:
        cfg = self.cfg
        report = evaluate(load_scenario(cfg.scenario), cfg.tier, policy_actor(self.model), "ppo", seeds=[cfg.seed],
                          n_per_seed=cfg.eval_episodes, n_envs=min(16, cfg.eval_episodes), progress=False,
                          task_kwargs={"team_reward": cfg.team_reward})
        m = report["metrics"]
        loss = float(np.mean(self.losses)) if self.losses else 0.0
        self.losses = []
        vloss = self.model.logger.name_to_value.get("train/value_loss", float("nan"))
        self.log.writerow([self.env_steps(), round(time.perf_counter() - self.t0, 1),
                           np.mean(self.recent) if self.recent else "", np.mean(self.recent_returns) if self.recent_returns else "",
                           m["success_rate"], m["collision_rate"], m["avg_time_s"], m["formation_error"], loss, vloss,
                           self.vec.task.level])
        self.log_file.flush()
        self.logger.record("eval/success_rate", m["success_rate"])
        self.logger.record("eval/collision_rate", m["collision_rate"])
        self.logger.record("eval/formation_error", m["formation_error"])
        if m["success_rate"] >= self.best_success:  # the latest of equals: it has trained longest
            self.best_success, self.best_steps = m["success_rate"], self.env_steps()
            save_policy(self.model, self.run / "best")
        # the stopping rule judges the full scenario only: during a curriculum it waits
        stop = self.rule.update(m["success_rate"], loss) if self.vec.task.level >= self.vec.task.levels else False
        self.checkpoint()
        if stop:
            self.stop_reason = "plateau"
            tqdm.write(f"stopping at {self.env_steps()} steps: evaluation success and policy loss plateaued")
        return not stop

    def checkpoint(self) -> None:
        ck = self.run / "checkpoints"
        save_policy(self.model, ck)
        write_json_atomic(ck / "state.json", {"env_steps": self.env_steps(), "eval_success": self.rule.success,
                                              "eval_loss": self.rule.loss, "best_success": self.best_success,
                                              "best_steps": self.best_steps, "next_eval": self.next_eval,
                                              "curriculum_level": int(self.vec.task.level)})

    def _on_training_end(self) -> None:
        self.bar.close()
        self.log_file.close()


class Curriculum(BaseCallback):
    """Ease training episodes and harden them level by level as the team learns.

    From scratch on `complex` a policy that has never reached the goal does best by holding the
    triangle near the start (moving costs collisions and formation error, and the goal's reward is
    only seen by a team that gets there). Eased episodes make success happen early: with
    `obstacles` the scenario's obstacles are activated one by one (Algorithm 1's "simple first"
    inside one run), with `distance` the team starts on its goals and the start moves out to the
    scenario's start line in tenths (a reverse curriculum, Florensa et al. 2017). The next level
    comes once the training success rate over the last `window` episodes played at the current level
    reaches `threshold`; a linear ramp to the last level at `ramp_steps` bounds the level from below,
    so a level the policy cannot pass does not hold the run. The task applies a level to the
    episodes that start after it is set (`FCCATask.set_curriculum`).
    """

    def __init__(self, vec: FCCAVecEnv, threshold: float, window: int, ramp_steps: int):
        super().__init__()
        self.vec, self.task = vec, vec.task
        self.threshold, self.window, self.ramp_steps = threshold, window, ramp_steps
        self.outcomes: list[bool] = []

    @property
    def complete(self) -> bool:
        return self.task.level >= self.task.levels

    def _on_step(self) -> bool:
        if self.complete:
            return True
        task, n = self.task, self.vec.n_agents
        level = task.level
        for env in np.flatnonzero(self.locals["dones"][::n]):
            metrics = self.locals["infos"][env * n]["episode_metrics"]
            if self._played_at[env] == level:
                self.outcomes = (self.outcomes + [metrics.success])[-self.window:]
        self._played_at = task.episode_level.copy()
        gated = level + (len(self.outcomes) >= self.window and np.mean(self.outcomes) >= self.threshold)
        ramp = int(task.levels * (self.num_timesteps // n) / self.ramp_steps)
        new = min(max(gated, ramp), task.levels)
        if new != level:
            task.level = new  # episodes that start from now on
            self.outcomes = []
        return True

    def _on_rollout_end(self) -> None:
        self.logger.record(f"curriculum/{self.task.curriculum}", self.task.level)

    def _on_training_start(self) -> None:
        self._played_at = self.task.episode_level.copy()


def set_actor_trainable(policy: CTDEPolicy, trainable: bool) -> None:
    """Freeze or thaw the actor (trunk, action head, log std); frozen parameters get no gradient, Adam skips them."""
    params = [*policy.features_extractor.actor.parameters(), *policy.action_net.parameters()]
    if isinstance(getattr(policy, "log_std", None), torch.nn.Parameter):  # continuous actions only
        params.append(policy.log_std)
    for p in params:
        p.requires_grad_(trainable)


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


def load_policy(path: str | Path) -> PPO:
    """The PPO model saved at `path` (a run directory or a .zip); TrainError naming the file if it is
    missing or cannot be loaded (truncated, empty, not a policy)."""
    p = resolve_policy(path)
    if not p.is_file():
        raise TrainError(f"policy {p} is not a file (give a run directory holding policy.zip, or the .zip file)")
    try:
        return PPO.load(p, device="cpu", custom_objects={"policy_class": CTDEPolicy})
    except Exception as err:  # noqa: BLE001 - SB3 raises whatever zipfile, pickle or torch raise on bad bytes
        reason = str(err).splitlines()[0][:200] if str(err) else ""
        raise TrainError(f"policy {p} cannot be loaded ({type(err).__name__}{': ' + reason if reason else ''}); "
                         "give a policy.zip written by `fcca-mj train` or `imitate`") from None


def build_model(cfg: TrainConfig, env, tensorboard_log: str | None = None) -> PPO:
    """The PPO model of a training config (also the one `imitate` fits, so its policy.zip warm-starts `train`)."""
    policy_kwargs = {"features_extractor_kwargs": {"encoder": cfg.encoder, "critic_input": cfg.critic_input,
                                                   "obstacle_context": cfg.obstacle_context, "hidden": cfg.hidden},
                     "bounded_mean": cfg.bounded_mean}
    if cfg.action_space == "continuous":
        policy_kwargs["log_std_init"] = cfg.log_std_init
    else:
        policy_kwargs["stop_radius"] = load_scenario(cfg.scenario).goal_tolerance
    return PPO(CTDEPolicy, env, learning_rate=cfg.learning_rate, n_steps=cfg.n_steps,
               batch_size=cfg.batch_size, n_epochs=cfg.n_epochs, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda,
               clip_range=cfg.clip_range, ent_coef=cfg.ent_coef, max_grad_norm=cfg.max_grad_norm,
               target_kl=cfg.target_kl, policy_kwargs=policy_kwargs, tensorboard_log=tensorboard_log,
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
    if cfg.init_from and not resume:
        load_policy(cfg.init_from)  # a missing or corrupt policy is refused before the run directory is touched
    try:
        run.mkdir(parents=True, exist_ok=True)
    except OSError as err:  # e.g. --out under a regular file
        raise TrainError(f"cannot create the run directory {run}: {err.strerror or err}") from None
    with RunLock(run, TrainError):
        check_start(run, resume, overwrite, TrainError)  # under the lock: two starts cannot both pass
        return _train(cfg, run, scenario, reward_fn, resume, progress)


def _resumed_config(run: Path, cfg: TrainConfig) -> TrainConfig:
    """The saved config of the run in `run`, with the larger of the two step budgets."""
    try:
        saved = json.loads((run / "config.json").read_text())
        saved["total_steps"] = max(int(saved["total_steps"]), cfg.total_steps)
    except FileNotFoundError:
        raise TrainError(f"--resume: {run} holds no run (no config.json); start one there without --resume"
                         ) from None
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise TrainError(f"--resume: {run}/config.json is unreadable ({type(err).__name__}: {err}); start the "
                         "run again with --overwrite") from None
    return make_config(**saved)


def _train(cfg: TrainConfig, run: Path, scenario, reward_fn, resume: bool, progress: bool) -> dict:
    write_json_atomic(run / "config.json", cfg.model_dump())
    torch.set_num_threads(cfg.torch_threads)

    vec = FCCAVecEnv(scenario, cfg.tier, n_envs=cfg.n_envs, reward_fn=reward_fn, seed=cfg.seed,
                     team_reward=cfg.team_reward, end_on_collision=cfg.end_on_collision, action_kind=cfg.action_space,
                     end_on_success=cfg.end_on_success)
    state = None
    vec.task.set_curriculum(cfg.curriculum)
    if resume:
        state = json.loads((run / "checkpoints" / "state.json").read_text())
        vec.task.set_curriculum(cfg.curriculum, state.get("curriculum_level", vec.task.levels))
        env = VecNormalize.load(str(run / "checkpoints" / "vecnormalize.pkl"), vec)
        model = PPO.load(run / "checkpoints" / "policy.zip", env=env, device="cpu",
                         custom_objects={"policy_class": CTDEPolicy}, tensorboard_log=str(run / "tb"))
        start = state["env_steps"]
    else:
        model = build_model(cfg, VecNormalize(vec, norm_obs=False, norm_reward=True, gamma=cfg.gamma),
                            tensorboard_log=str(run / "tb"))
        if cfg.init_from:
            fresh = warm_start(model, cfg.init_from)
            write_json_atomic(run / "warm_start.json", {"from": str(resolve_policy(cfg.init_from)), "fresh": fresh})
        start = 0
    monitor = TrainMonitor(cfg, run, vec, start_steps=start, state=state, progress=progress)
    heartbeat = StatusHeartbeat(run, vec.n_agents, cfg.total_steps, start)
    heartbeat.write(start)
    callbacks = [monitor, heartbeat]
    if cfg.curriculum != "none":
        callbacks.append(Curriculum(vec, cfg.curriculum_threshold, cfg.curriculum_window, cfg.curriculum_steps))
    t0 = time.perf_counter()
    remaining = cfg.total_steps * vec.n_agents - model.num_timesteps
    status: dict = {}
    _term_as_interrupt()
    try:
        if remaining > 0:
            model.learn(total_timesteps=remaining, callback=CallbackList(callbacks), reset_num_timesteps=False,
                        tb_log_name="ppo", progress_bar=False)
    except RewardFailure as err:
        monitor._on_training_end()
        return write_status(run, "failed", error=str(err), env_steps=monitor.env_steps(),
                            wall_time_s=round(time.perf_counter() - t0, 1))
    except KeyboardInterrupt:
        monitor.checkpoint()
        write_status(run, "interrupted", env_steps=monitor.env_steps(), wall_time_s=round(time.perf_counter() - t0, 1))
        raise
    except Exception as err:  # noqa: BLE001 - e.g. NaN in the networks: the run failed, status.json says so
        monitor._on_training_end()
        return write_status(run, "failed", error=f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}",
                            env_steps=monitor.env_steps(), wall_time_s=round(time.perf_counter() - t0, 1),
                            traceback=traceback.format_exc())
    train_wall = time.perf_counter() - t0
    monitor.checkpoint()
    if monitor.component_count:  # mean of each scaled reward term per agent step, over the whole training
        write_json_atomic(run / "components.json", {k: v / monitor.component_count
                                                    for k, v in monitor.component_totals.items()})
    if cfg.final_policy == "best" and monitor.best_steps is not None:
        copy_policy(run / "best", run)
        model = load_policy(run)
        kept = {"policy": "best", "policy_env_steps": monitor.best_steps, "best_eval_success": monitor.best_success}
    else:
        save_policy(model, run)
        kept = {"policy": "last", "policy_env_steps": monitor.env_steps()}
    final = evaluate(scenario, cfg.tier, policy_actor(model), f"ppo:{Path(cfg.reward).name}", seeds=[cfg.seed],
                     n_per_seed=cfg.final_eval_episodes, progress=progress, out=run / "eval.json",
                     extra={"env_steps": monitor.env_steps(), "train_wall_time_s": train_wall,
                            "stop_reason": monitor.stop_reason, "reward": cfg.reward, **kept},
                     task_kwargs={"team_reward": cfg.team_reward})
    return write_status(run, "finished", env_steps=monitor.env_steps(), stop_reason=monitor.stop_reason,
                        train_wall_time_s=train_wall, success_rate=final["metrics"]["success_rate"], **kept)


def _term_as_interrupt() -> None:
    """SIGTERM (a scheduler or `kill`) ends training like Ctrl-C: checkpoint, status "interrupted"."""
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():
        def handler(signum, frame):
            raise KeyboardInterrupt

        signal.signal(signal.SIGTERM, handler)
