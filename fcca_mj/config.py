"""The settings of a training run (`TrainConfig`) and of a tuning run (`TuneConfig`), validated by pydantic.

They live apart from `fcca_mj.rl.train` and `fcca_mj.design.tune` because those import torch, SB3 and
MuJoCo, and the command line builds `fcca-mj train` and `fcca-mj tune` options (names, choices, help and
defaults) from these fields while `fcca-mj --help` imports none of that. Each field's description is its
option's help text; a field whose default is None says in its description what None means. Both modules
re-export their config, so `from fcca_mj.rl.train import TrainConfig` works too.
"""

from __future__ import annotations

import math
import os
import re
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, field_validator

from fcca_mj import REWARDS, shipped
from fcca_mj.task.metric_schema import REQUIREMENT

DEFAULT_REWARD = "human"
TIER_DESCRIPTION = ("simulation tier; planar: the rigid-body model policies train and are scored on; wheeled: "
                    "240 Hz Mecanum wheels and contacts, slower (docs/tiers.md)")
SCENARIO_DESCRIPTION = "open | simple | complex | dense | a .toml/.yaml file"


def usable_cores() -> int:
    """CPU cores this process may run on (its affinity mask where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS, Windows
        return os.cpu_count() or 1


# --- training ----------------------------------------------------------------------------------------------
class TrainConfig(BaseModel):
    """Everything that defines a training run. Unknown keys are an error."""

    model_config = ConfigDict(extra="forbid")

    reward: str = Field(str(REWARDS / DEFAULT_REWARD),
                        description="reward directory, reward.py or a shipped reward's name, e.g. rewards/goal_only")
    scenario: str = Field("complex", description=SCENARIO_DESCRIPTION)
    tier: Literal["planar", "wheeled"] = Field("planar", description=TIER_DESCRIPTION)
    total_steps: int = Field(3_000_000, gt=0, description="hard budget in environment (team) steps; PPO collects "
                             "whole rollouts, so it is rounded up to a multiple of n_steps x n_envs")
    seed: int = Field(0, description="seed of PPO and the training environments; evaluations during and after "
                      "training play this evaluation seed's fixed episodes")
    n_envs: int = Field(64, gt=0, description="environments stepped together")
    # MAPPO's large batches: 64 x 128 x 3 robots = 24576 samples per update. The same update as 32 x 256, but
    # the env step and the policy's inference cost per call more than per env, so a wider, shorter rollout
    # spends less of the loop outside the update
    n_steps: int = Field(128, gt=0, description="rollout length per env slot")
    batch_size: int = Field(1024, gt=0, description="PPO minibatch, in agent samples (a rollout holds n_envs x "
                            "n_steps x 3 robots)")
    n_epochs: int = Field(5, gt=0, description="PPO epochs per update (the paper used 15: three times the compute "
                          "per step, and no faster learning measured here)")
    learning_rate: float = Field(5e-4, gt=0, description="Adam learning rate (until the annealing begins, if "
                                 "final_learning_rate is set)")
    final_learning_rate: float | None = Field(0.0, ge=0, description="the rate the learning rate anneals to, "
                                              "linearly, over the last anneal_fraction of total_steps (--set "
                                              "final_learning_rate=null: constant; a --resume with a larger "
                                              "--total-steps stretches the ramp to it)")
    anneal_fraction: float = Field(1 / 3, gt=0, le=1, description="the last share of total_steps over which the "
                                   "rate anneals to final_learning_rate (1: the whole run, as MAPPO does); "
                                   "constant before it")
    gamma: float = Field(0.98, gt=0, le=1, description="discount factor (the paper's: 0.99)")
    gae_lambda: float = Field(0.95, gt=0, le=1, description="GAE lambda")
    clip_range: float = Field(0.2, gt=0, description="PPO clip range")
    ent_coef: float = Field(0.003, ge=0, description="entropy bonus coefficient (--ent-coef 0: none)")
    max_grad_norm: float = Field(0.5, gt=0, description="gradient-norm clip")
    target_kl: float | None = Field(None, gt=0, description="stop an update's epochs early once the approximate KL "
                                    "to the rollout policy exceeds 1.5 x this (SB3); keeps fine-tuning near a warm "
                                    "start (default: none, every epoch runs)")
    encoder: Literal["lstm", "deepset", "mlp"] = Field(
        "deepset", description="obstacle encoder of the actor: 'lstm' is the paper's (several times slower to update)")
    critic_input: Literal["global", "global+local"] = Field(
        "global+local", description="what the value network reads: the global state (the paper's CTDE critic), or the "
        "global state plus the agent's local view (MAPPO's agent-specific state; the actor is the same either way)")
    obstacle_context: bool = Field(False, description="the obstacle encoder sees, with every obstacle, the agent's own "
                                   "goal and velocity and the obstacle's velocity relative to it (see ActorEncoder)")
    hidden: int = Field(128, gt=0, description="width of the actor's layers (the paper's 128)")
    value_norm: bool = Field(True, description="MAPPO's value normalization: the critic learns returns in units "
                             "of their running mean and std (the reward is normalized either way)")
    bounded_mean: bool = Field(True, description="tanh on the policy's mean action, so it cannot drift past the "
                               "env's [-1, 1] clip where every sample becomes the same action (see CTDEPolicy); "
                               "continuous actions only, the discrete grid has no mean")
    log_std_init: float = Field(-0.5, description="initial log std of the Gaussian policy (SB3's is 0: std 1 of the "
                                "unit action, which makes the robots bump into each other at the start)")
    team_reward: float = Field(0.5, ge=0, le=1, description="weight of the team mean in each agent's reward")
    end_on_collision: bool = Field(True, description="training episodes end at the first collision (evaluation "
                                   "always ends them: success needs no collision either way)")
    end_on_success: bool = Field(True, description="training episodes end when the team has arrived; false: they go "
                                 "on to the time limit, so a reward paid while the team is at its goals is paid on "
                                 "every step it stays there (evaluation always ends at success)")
    eval_every: int = Field(50_000, gt=0, description="environment steps between evaluations")
    eval_episodes: int = Field(20, gt=0, description="episodes of each evaluation during training")
    patience: int | None = Field(None, gt=0, description="the plateau stopping rule: stop once the last "
                                 "`patience` evaluations are, with 95 % confidence, less than min_delta more "
                                 "successful than the `patience` before, and the policy loss is flat (default: "
                                 "off, the step budget ends the run)")
    min_delta: float = Field(0.05, gt=0, le=1, description="the gain in eval success between two windows that the "
                             "plateau rule must rule out before it stops a run")
    loss_tolerance: float = Field(0.1, ge=0, description="relative policy-loss change that counts as converged")
    final_eval_episodes: int = Field(100, gt=0, description="episodes of the evaluation after training (eval.json)")
    final_policy: Literal["last", "best"] = Field(
        "last", description="the policy the run keeps: the last one, or the checkpoint with the highest evaluation "
        "success (the latest of equals), as SB3's EvalCallback keeps best_model")
    init_from: str | None = Field(None, description="run directory or policy.zip to warm-start from (default: none, "
                                  "from scratch)")
    freeze_actor_steps: int = Field(0, ge=0, description="env steps during which only the critic learns: after a "
                                    "warm start (e.g. behaviour cloning) a fresh critic's noisy advantages would "
                                    "otherwise undo the copied actor")
    torch_threads: int | None = Field(None, gt=0, description="torch CPU threads of the training process "
                                      "(default: 2, or 1 on a one-core machine; give 1 to each of several "
                                      "trainings that share the cores, as `tune` does for parallel candidates)")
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

    @property
    def threads(self) -> int:
        """The torch threads to use: `torch_threads`, or 2 where the machine has them (more were not measured)."""
        return self.torch_threads or min(2, usable_cores())

    @property
    def tanh_mean(self) -> bool:
        """Whether the policy bounds its mean: `bounded_mean` where it applies (the grid has no mean)."""
        return self.bounded_mean and self.action_space == "continuous"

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


# --- tuning ------------------------------------------------------------------------------------------------
# keys of TrainConfig that the loop sets itself (not allowed in train_overrides)
LOOP_KEYS = frozenset({"reward", "scenario", "tier", "total_steps", "seed", "init_from"})
_RUN_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
# the levels at which the designer's prompt calls each requirement met: the paper's 95 % success; at most 3 %
# collisions and one robot-step per episode inside a hazard zone; a triangle tighter than the human reward's
# (mean f 0.034 with the recipe before the entropy bonus); faster than tuned ORCA-F (11.42 s)
DEFAULT_TARGETS = {"collision_rate": 0.03, "hazard_steps": 1.0, "formation_error": 0.03, "success_rate": 0.95,
                   "avg_time_s": 11.4}


class TuneError(ValueError):
    """Bad tuning input or a run that cannot go on; the message says what to do."""


class TuneConfig(BaseModel):
    """One tuning run. Unknown keys are an error. Stored in run.json; `--resume` reads it back."""

    model_config = ConfigDict(extra="forbid")

    run: str = Field(..., description="run name: runs/tune/<run>/ (and runs/train/<run>/ for training dirs)")
    designer: Literal["scripted", "anthropic", "openai", "replay", "manual"] = Field(
        "scripted", description="who writes the rewards: scripted is the offline non-LLM baseline; manual: you "
        "paste each prompt into a chat LLM and save its reply")
    model: str | None = Field(None, description="LLM model (default: $FCCA_MODEL or the designer's default); "
                              "manual: a free-text label of the chat LLM, stored in run.json")
    base_url: str | None = Field(None, description="API base URL (openai: e.g. http://localhost:8000/v1 for a local "
                                 "vLLM server; default: $OPENAI_BASE_URL or $ANTHROPIC_BASE_URL, else the API's)")
    replay_from: str | None = Field(None, description="replay designer: the stored run directory it reads "
                                    "(default: none; the replay designer needs one)")
    max_attempts: int = Field(3, gt=0, description="design attempts per candidate (errors are fed back)")
    timeout: float = Field(300.0, gt=0, description="LLM client timeout per request in seconds (anthropic, openai)")
    iterations: int = Field(5, gt=0, description="total iterations, Algorithm 1 and 2 together")
    candidates: int = Field(1, gt=0, description="K reward candidates per iteration")
    total_steps: int = Field(1_000_000, gt=0, description="environment-step budget per candidate")
    eta: float = Field(0.8, ge=0, le=1, description="Algorithm 1 success threshold: it ends once success_rate >= eta")
    init_iterations: int = Field(3, ge=0, description="at most this many Algorithm 1 iterations")
    init_scenario: str = Field("simple", description="Algorithm 1 scenario")
    scenario: str = Field("complex", description="Algorithm 2 scenario: the task every Algorithm 2 version is "
                          "evaluated and selected on")
    train_scenario: str | None = Field(
        None, description="scenario the Algorithm 2 iterations train on (default: scenario); evaluation, selection "
        "and the metrics fed back always use scenario, e.g. train among more obstacles than the task has")
    start_reward: str | None = Field(None, description="reward dir/file used as iteration 0 instead of a design, "
                                     "e.g. rewards/goal_only (default: none, the designer writes it)")
    start_policy: str | None = Field(None, description="policy (run dir or policy.zip) iteration 0 trains from, "
                                     "e.g. an `fcca-mj imitate` clone; later iterations start from the last chosen "
                                     "one (default: none, from scratch)")
    warm_start_min_success: float = Field(
        0.05, ge=0, le=1, description="an iteration warm-starts from the last chosen version only if its "
        "success_rate reached this (0.05: one success in 20 episodes), else it trains from start_policy "
        "(or from scratch); 0: always, as Algorithm 2 is written")
    tier: Literal["planar", "wheeled"] = Field("planar", description=TIER_DESCRIPTION)
    seed: int = Field(0, description="training seed of iteration k is seed + k; evaluation seed is seed")
    eval_episodes: int = Field(20, gt=0, description="evaluation episodes per candidate")
    backend: Literal["local", "ray"] = Field("local", description="local processes or a Ray cluster")
    workers: int | None = Field(None, gt=0, description="parallel candidates (local; default: the usable CPU cores)")
    runs_root: str | None = Field(None, description="training run dirs (default: $FCCA_RUNS_DIR or runs/train)")
    train_overrides: dict = Field(default_factory=dict, description="extra TrainConfig fields (n_envs, ...)")
    warm_train_overrides: dict = Field(
        default_factory=dict, description="TrainConfig fields for the iterations that warm-start from the last "
        "chosen version, over train_overrides: e.g. a lower learning_rate to fine-tune rather than retrain")
    targets: dict[str, float] = Field(
        default_factory=lambda: dict(DEFAULT_TARGETS), description="metric -> the level at which the designer's "
        "prompt calls its requirement met (a bound in the metric's better direction); {}: no levels, as before "
        "the option")

    @field_validator("run")
    @classmethod
    def _run_name(cls, v: str) -> str:
        if not _RUN_NAME.match(v):
            raise ValueError(f"run name {v!r}: use letters, digits, '.', '_' or '-' (it names a directory)")
        return v

    @field_validator("targets")
    @classmethod
    def _targets(cls, v: dict) -> dict:
        bad = sorted(set(v) - REQUIREMENT.keys())
        if bad:
            raise ValueError(f"no requirement is measured by {', '.join(bad)}; set targets on "
                             f"{', '.join(REQUIREMENT)}")
        infinite = sorted(k for k, x in v.items() if not math.isfinite(x))
        if infinite:
            raise ValueError(f"the target of {', '.join(infinite)} must be a finite number")
        return dict(v)

    @field_validator("train_overrides", "warm_train_overrides")
    @classmethod
    def _overrides(cls, v: dict, info: ValidationInfo) -> dict:
        clash = sorted(LOOP_KEYS & v.keys())
        if clash:
            raise ValueError(f"{info.field_name} may not set {', '.join(clash)}: the tuning loop sets them "
                             "(use the tune options instead)")
        try:
            make_config(**v)
        except TrainError as err:
            raise ValueError(str(err)) from None
        return dict(v)


def make_tune_config(**kwargs) -> TuneConfig:
    try:
        return TuneConfig(**kwargs)
    except ValidationError as err:
        msgs = []
        for e in err.errors():
            field = ".".join(str(x) for x in e["loc"]) or "config"
            msgs.append(f"tune config: unknown key {field!r}" if e["type"] == "extra_forbidden"
                        else f"tune config: field {field!r}: {e['msg'].removeprefix('Value error, ')}")
        raise TuneError("\n".join(msgs)) from None
