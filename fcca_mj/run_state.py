"""The state of a training run directory, told truthfully, and what may start in it.

`status.json` is {"state": "running" | "finished" | "interrupted" | "failed", "env_steps", "wall_time_s",
"updated", ...}; while running it is rewritten after every rollout (`StatusHeartbeat`). A process that
holds the run's lock and finds "running" knows the writer is gone: that run was killed.

`check_start` decides, under the lock, whether a new start, a `--resume` or an `--overwrite` may use
a directory, with one message that names the flag that works (never "use --resume" for a run that
cannot be resumed).
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

from stable_baselines3.common.callbacks import BaseCallback

from fcca_mj.rl.evaluate import write_json_atomic

# what `train` writes into a run directory: `--overwrite` removes these and nothing else
RUN_FILES = ("config.json", "status.json", "policy.zip", "vecnormalize.pkl", "train_log.csv", "eval.json",
             "components.json", "warm_start.json", "tb", "checkpoints", "best")


def write_status(run: Path, state: str, **fields) -> dict:
    status = {"state": state, **fields, "updated": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    write_json_atomic(run / "status.json", status)
    return status


def read_status(run: Path) -> dict | None:
    try:
        status = json.loads((run / "status.json").read_text())
    except (OSError, ValueError):
        return None
    return status if isinstance(status, dict) else None


def holds_run(run: Path) -> bool:
    return (run / "config.json").exists() or (run / "status.json").exists()


def has_checkpoint(run: Path) -> bool:
    ck = run / "checkpoints"
    return (ck / "policy.zip").exists() and (ck / "state.json").exists() and (run / "config.json").exists()


def describe(run: Path) -> str:
    """What the (unlocked) run in `run` is, as a phrase: 'a finished run', 'a run that failed at ...'."""
    status = read_status(run)
    if status is None:
        return "a run that stopped before training began (no status.json)"
    state, steps = status.get("state"), status.get("env_steps", 0)
    if state == "running":  # we hold the lock, so the process that wrote this is gone
        return f"a run that was killed at {steps} env steps (status.json still said running)"
    if state == "failed":
        error = str(status.get("error", "")).splitlines()[0][:300] if status.get("error") else "unknown reason"
        return f"a run that failed at {steps} env steps ({error})"
    if state == "interrupted":
        return f"an interrupted run (at {steps} env steps)"
    if state == "finished":
        return f"a finished run ({steps} env steps)"
    return f"a run in an unknown state {state!r}"


def check_start(run: Path, resume: bool, overwrite: bool, error: type[Exception]) -> None:
    """Refuse (raise `error`) a start the directory cannot take; with `overwrite`, clear the old run.
    Call it holding the run's lock."""
    if resume and overwrite:
        raise error("--resume continues a run and --overwrite replaces it: give one of them")
    if resume:
        if not holds_run(run):
            raise error(f"--resume: {run} holds no run; start one there without --resume")
        if not has_checkpoint(run):
            raise error(f"--resume: {run} holds {describe(run)}, with no checkpoint to continue from; start it "
                        "again with --overwrite")
        return
    if not holds_run(run):
        return
    if overwrite:
        clear_run(run)
        return
    status = read_status(run) or {}
    if status.get("state") == "finished":
        hint = "choose another --out, or replace it with --overwrite"
    elif has_checkpoint(run):
        hint = "continue it with --resume, or start over with --overwrite"
    else:
        hint = "start it again with --overwrite"
    raise error(f"run directory {run} already holds {describe(run)}; {hint}")


def clear_run(run: Path) -> None:
    """Remove what `train` wrote (RUN_FILES); anything else in the directory stays."""
    for name in RUN_FILES:
        path = run / name
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        elif path.exists() or path.is_symlink():
            path.unlink()


class StatusHeartbeat(BaseCallback):
    """status.json "running" with the env steps and wall time so far, after every rollout."""

    def __init__(self, run: Path, n_agents: int, total_steps: int, start_steps: int = 0):
        super().__init__()
        self.run, self.n_agents, self.total_steps = run, n_agents, total_steps
        self.start_steps = start_steps
        self.t0 = time.perf_counter()

    def write(self, env_steps: int) -> None:
        write_status(self.run, "running", env_steps=env_steps, total_steps=self.total_steps,
                     wall_time_s=round(time.perf_counter() - self.t0, 1))

    def _on_training_start(self) -> None:
        self.write(self.start_steps)

    def _on_rollout_end(self) -> None:
        self.write(self.num_timesteps // self.n_agents)

    def _on_step(self) -> bool:
        return True
