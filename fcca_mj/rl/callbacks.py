"""The callbacks of a training run, one concern each, that `train` combines in one SB3 `CallbackList`.

SB3 counts agent steps (each robot is one VecEnv entry); the progress bar, train_log.csv, the checkpoint
and, through `EnvStepLogger`, TensorBoard count environment (team) steps (`team_steps`).

`PeriodicEvaluation` (an SB3 `EventCallback`, as `EvalCallback` with `callback_after_eval`) evaluates the
policy every `eval_every` env steps and then runs its children on the result (`AfterEvaluation.evaluation`),
in this order: `TrainLog` (a row of train_log.csv), `KeepBest` (best/), `PlateauStop` (the stopping rule)
and `Checkpoint` (checkpoints/, last, so that its state.json holds what the others have just updated).
"""

from __future__ import annotations

import csv
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, EventCallback
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.utils import configure_logger
from tqdm import tqdm

from fcca_mj.confidence import difference_interval
from fcca_mj.progress import progress_bar
from fcca_mj.rl.evaluate import write_json_atomic
from fcca_mj.rl.policy import CTDEPolicy
from fcca_mj.rl.policy_files import save_policy
from fcca_mj.task.env import FCCAVecEnv
from fcca_mj.task.fcca_task import FCCATask

# the columns of train_log.csv, one row per evaluation
TRAIN_LOG_COLUMNS = ["env_steps", "wall_s", "train_success", "train_return", "eval_success", "eval_collision",
                     "eval_time_s", "eval_formation", "policy_loss", "value_loss", "curriculum_level"]


def team_steps(model: PPO, n_agents: int) -> int:
    """Environment (team) steps so far. The model's count, not a callback's own `num_timesteps`: that of a
    child of `PeriodicEvaluation` moves only when an evaluation calls it."""
    return model.num_timesteps // n_agents


class EnvStepLogger(Logger):
    """SB3's logger with the step of every record in env steps: SB3 dumps at its own count, agent steps."""

    def __init__(self, logger: Logger, n_agents: int):
        super().__init__(logger.dir, logger.output_formats)
        self.n_agents = n_agents

    def dump(self, step: int = 0) -> None:
        super().dump(step // self.n_agents)


def tensorboard_logger(folder: Path, n_agents: int) -> EnvStepLogger:
    """TensorBoard output under `folder`, in the run SB3 itself would write to (`ppo_0`; a resume appends to it)."""
    return EnvStepLogger(configure_logger(tensorboard_log=str(folder), tb_log_name="ppo", reset_num_timesteps=False),
                         n_agents)


class EpisodeStats(BaseCallback):
    """Success and return (team mean) of the last `window` training episodes, for the progress bar and the log."""

    def __init__(self, vec: FCCAVecEnv, window: int = 100):
        super().__init__()
        self.vec = vec
        self.success: deque[float] = deque(maxlen=window)
        self.returns: deque[float] = deque(maxlen=window)
        self._running = np.zeros(vec.n_envs)  # the return so far of each env's current episode

    def _on_step(self) -> bool:
        n_envs, n = self.vec.n_envs, self.vec.n_agents
        self._running += self.locals["rewards"].reshape(n_envs, n).mean(axis=1)
        for e in np.flatnonzero(self.locals["dones"].reshape(n_envs, n)[:, 0]):
            self.returns.append(float(self._running[e]))
            self._running[e] = 0.0
        for m in self.vec.pop_finished():
            self.success.append(float(m.success))
        return True


class TrainProgress(BaseCallback):
    """The progress bar in env steps, with the training success and return and an unfinished curriculum's level."""

    def __init__(self, stats: EpisodeStats, vec: FCCAVecEnv, total_steps: int, start_steps: int, disable: bool):
        super().__init__()
        self.stats, self.vec, self.total_steps = stats, vec, total_steps
        self.bar = progress_bar(total=total_steps, initial=start_steps, unit="step", desc="train", dynamic_ncols=True,
                                disable=disable, mininterval=1.0, smoothing=0.0)  # ETA from the mean rate: steady

    def _on_step(self) -> bool:
        self.bar.n = min(team_steps(self.model, self.vec.n_agents), self.total_steps)
        if self.n_calls % 20 == 0:
            task, stats = self.vec.task, self.stats
            extra = {task.curriculum: f"{task.level}/{task.levels}"} if task.level < task.levels else {}
            self.bar.set_postfix(success=f"{np.mean(stats.success) if stats.success else 0:.2f}",
                                 ret=f"{np.mean(stats.returns) if stats.returns else 0:.1f}", **extra)
            self.bar.refresh()
        return True

    def close(self) -> None:
        self.bar.close()

    def _on_training_end(self) -> None:
        self.close()


class RewardTerms(BaseCallback):
    """Each scaled reward term as reward/<name> in TensorBoard (its mean per agent step over the rollout), and
    its mean over the whole training (`means`)."""

    def __init__(self, vec: FCCAVecEnv):
        super().__init__()
        self.vec = vec
        self.totals: dict[str, float] = {}
        self.steps = 0

    def _on_rollout_end(self) -> None:
        vec = self.vec
        if vec.component_steps:
            for name, total in vec.component_sums.items():
                self.logger.record(f"reward/{name}", total / vec.component_steps)
                self.totals[name] = self.totals.get(name, 0.0) + total
            self.steps += vec.component_steps
            vec.component_sums, vec.component_steps = {}, 0

    def means(self) -> dict[str, float]:
        return {name: total / self.steps for name, total in self.totals.items()}

    def _on_step(self) -> bool:
        return True


def set_actor_trainable(policy: CTDEPolicy, trainable: bool) -> None:
    """Freeze or thaw the actor (trunk, action head, log std); frozen parameters get no gradient, Adam skips them."""
    params = [*policy.features_extractor.actor.parameters(), *policy.action_net.parameters()]
    if isinstance(getattr(policy, "log_std", None), torch.nn.Parameter):  # continuous actions only
        params.append(policy.log_std)
    for p in params:
        p.requires_grad_(trainable)


class ActorFreeze(BaseCallback):
    """Only the critic learns during the first `steps` env steps (`TrainConfig.freeze_actor_steps`)."""

    def __init__(self, steps: int, n_agents: int):
        super().__init__()
        self.steps, self.n_agents = steps, n_agents

    def _on_rollout_start(self) -> None:
        # before every rollout, hence before every update
        set_actor_trainable(self.model.policy, team_steps(self.model, self.n_agents) >= self.steps)

    def _on_step(self) -> bool:
        return True


@dataclass(frozen=True)
class Evaluation:
    """One periodic evaluation, what the callbacks after it act on."""

    env_steps: int
    metrics: dict  # `evaluate`'s metrics: success_rate, collision_rate, avg_time_s, formation_error, ...
    policy_loss: float  # mean PPO policy-gradient loss of the updates since the evaluation before (0.0: none)
    value_loss: float  # of the latest update (nan before the first)


class PeriodicEvaluation(EventCallback):
    """Every `every` env steps, `evaluate_policy(model)` -> metrics, logged as eval/*; then its children run.

    It also averages the policy loss of the updates between two evaluations, which the stopping rule judges.
    `state` (a checkpoint's) restores when the next evaluation is due.
    """

    def __init__(self, evaluate_policy: Callable[[PPO], dict], every: int, n_agents: int,
                 after_eval: list[AfterEvaluation], state: dict):
        super().__init__(CallbackList(after_eval))
        self.evaluate_policy, self.every, self.n_agents = evaluate_policy, every, n_agents
        self.next_eval = state.get("next_eval", every)
        self.latest: Evaluation | None = None
        self._losses: list[float] = []

    def state(self) -> dict:
        return {"next_eval": self.next_eval}

    def _on_rollout_start(self) -> None:
        # the previous update's loss: SB3 records it after its dump, so it is still in the logger here
        v = self.model.logger.name_to_value.get("train/policy_gradient_loss")
        if v is not None:
            self._losses.append(float(v))

    def _on_step(self) -> bool:
        env_steps = team_steps(self.model, self.n_agents)
        if env_steps < self.next_eval:
            return True
        self.next_eval += self.every
        metrics = self.evaluate_policy(self.model)
        self.latest = Evaluation(env_steps=env_steps, metrics=metrics,
                                 policy_loss=float(np.mean(self._losses)) if self._losses else 0.0,
                                 value_loss=self.model.logger.name_to_value.get("train/value_loss", float("nan")))
        self._losses = []
        for name in ("success_rate", "collision_rate", "formation_error"):
            self.logger.record(f"eval/{name}", metrics[name])
        return self._on_event()


class AfterEvaluation(BaseCallback):
    """A child of `PeriodicEvaluation`: called once after each evaluation, on its result."""

    @property
    def evaluation(self) -> Evaluation:
        assert isinstance(self.parent, PeriodicEvaluation) and self.parent.latest is not None, \
            f"{type(self).__name__} runs as a child of PeriodicEvaluation"
        return self.parent.latest


class TrainLog(AfterEvaluation):
    """train_log.csv: one row per evaluation (TRAIN_LOG_COLUMNS); a resumed run appends to it."""

    def __init__(self, path: Path, stats: EpisodeStats, task: FCCATask):
        super().__init__()
        self.path, self.stats, self.task = path, stats, task
        if not path.exists():
            self._write(TRAIN_LOG_COLUMNS)
        self.t0 = time.perf_counter()

    def _write(self, row: list) -> None:
        with open(self.path, "a", newline="") as f:  # a whole row at a time: a killed run leaves no half-line
            csv.writer(f).writerow(row)

    def _on_step(self) -> bool:
        e, stats = self.evaluation, self.stats
        m = e.metrics
        self._write([e.env_steps, round(time.perf_counter() - self.t0, 1),
                     np.mean(stats.success) if stats.success else "", np.mean(stats.returns) if stats.returns else "",
                     m["success_rate"], m["collision_rate"], m["avg_time_s"], m["formation_error"], e.policy_loss,
                     e.value_loss, self.task.level])
        return True


class KeepBest(AfterEvaluation):
    """best/: the evaluated policy with the highest success, the latest of equals (it has trained longest)."""

    def __init__(self, directory: Path, state: dict):
        super().__init__()
        self.directory = directory
        self.best_success: float = state.get("best_success", -1.0)
        self.best_steps: int | None = state.get("best_steps")  # None: no evaluation yet

    def state(self) -> dict:
        return {"best_success": self.best_success, "best_steps": self.best_steps}

    def _on_step(self) -> bool:
        e = self.evaluation
        if e.metrics["success_rate"] >= self.best_success:
            self.best_success, self.best_steps = e.metrics["success_rate"], e.env_steps
            save_policy(self.model, self.directory)
        return True


class PlateauRule:
    """'Train until the loss converges': stop once evaluation success and policy loss have both plateaued.

    Plateau: with 95 % confidence, the last `patience` evaluations succeed less than `min_delta` more
    often than the `patience` before them (the upper bound of Newcombe's interval for the difference of
    the two windows' pooled success rates, each window `patience` x `episodes` episodes), and the mean
    policy loss of the last window moved less than `loss_tolerance` (relative) from the window before it.
    A bound rather than the difference of the two means: an evaluation of 20 episodes varies by about 8
    points, so two windows' means differ by noise as much as by progress, and a rule on them stopped runs
    that were still improving. The bound is narrow only where the windows hold many episodes or a success
    rate near 0 or 1, so a noisy run goes on. The count starts at the first successful evaluation: from
    scratch, a policy can hold the triangle and wait (flat loss, 0 % success) for a long time before it,
    and near 0 % the bound is narrow, so a window of first successes against one of none would read as
    no gain. The step budget stays the hard bound.
    """

    def __init__(self, patience: int | None, min_delta: float, loss_tolerance: float, episodes: int):
        self.patience, self.min_delta, self.loss_tolerance = patience, min_delta, loss_tolerance
        self.episodes = episodes
        self.success: list[float] = []
        self.loss: list[float] = []

    def update(self, success: float, policy_loss: float) -> bool:
        self.success.append(success)
        self.loss.append(policy_loss)
        p = self.patience
        if p is None:  # the rule is off
            return False
        first = next((i for i, s in enumerate(self.success) if s > 0), None)
        if first is None or len(self.success) - first < 2 * p:  # waiting for success, or just begun to succeed
            return False
        new, old = (round(sum(self.success[w]) * self.episodes) for w in (slice(-p, None), slice(-2 * p, -p)))
        n = p * self.episodes
        no_gain = difference_interval(new, n, old, n)[1] < self.min_delta
        old_loss, new_loss = np.mean(self.loss[-2 * p:-p]), np.mean(self.loss[-p:])
        flat = abs(new_loss - old_loss) <= self.loss_tolerance * max(abs(old_loss), 1e-8)
        return bool(no_gain and flat)


class PlateauStop(AfterEvaluation):
    """Ends training when `rule` says the run has plateaued; `stop_reason` is then "plateau" (else "budget")."""

    def __init__(self, rule: PlateauRule, task: FCCATask, state: dict):
        super().__init__()
        self.rule, self.task = rule, task
        rule.success, rule.loss = state.get("eval_success", []), state.get("eval_loss", [])
        self.stop_reason = "budget"

    def state(self) -> dict:
        return {"eval_success": self.rule.success, "eval_loss": self.rule.loss}

    def _on_step(self) -> bool:
        if self.task.level < self.task.levels:  # the rule judges the full scenario only: during a curriculum it waits
            return True
        e = self.evaluation
        if not self.rule.update(e.metrics["success_rate"], e.policy_loss):
            return True
        self.stop_reason = "plateau"
        tqdm.write(f"stopping at {e.env_steps} steps: evaluation success and policy loss plateaued")
        return False


class Checkpoint(AfterEvaluation):
    """checkpoints/: the policy and state.json, what `--resume` continues from, after every evaluation.

    state.json holds the env steps, the state of `parts` and of the evaluation schedule (the parent), and
    the curriculum level. `save` is also called outside training: at its end and on an interrupt.
    """

    def __init__(self, directory: Path, task: FCCATask, parts: list[KeepBest | PlateauStop]):
        super().__init__()
        self.directory, self.task, self.parts = directory, task, parts

    def save(self) -> None:
        save_policy(self.model, self.directory)
        assert isinstance(self.parent, PeriodicEvaluation)
        state = {"env_steps": team_steps(self.model, self.task.n)}
        for part in (*self.parts, self.parent):
            state.update(part.state())
        state["curriculum_level"] = int(self.task.level)
        write_json_atomic(self.directory / "state.json", state)

    def _on_step(self) -> bool:
        self.save()
        return True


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
