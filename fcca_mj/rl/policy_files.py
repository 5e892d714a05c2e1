"""A policy on disk: a directory holding `policy.zip` (the SB3 model) and `vecnormalize.pkl` (its reward
normalization), each written through a rename so a reader never finds a half-written file."""

from __future__ import annotations

import shutil
from pathlib import Path

from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecNormalize


def save_policy(model: PPO, directory: Path) -> None:
    """policy.zip and vecnormalize.pkl into directory, each through a rename so no half-file is left."""
    directory.mkdir(parents=True, exist_ok=True)
    tmp = directory / ".policy.tmp.zip"
    model.save(tmp)
    tmp.replace(directory / "policy.zip")
    venv = model.get_env()
    if isinstance(venv, VecNormalize):
        tmp = directory / ".vecnormalize.tmp.pkl"
        venv.save(tmp)
        tmp.replace(directory / "vecnormalize.pkl")


def copy_policy(src: Path, dest: Path) -> None:
    """policy.zip and vecnormalize.pkl (if there) from directory src into dest, each through a rename."""
    for name in ("policy.zip", "vecnormalize.pkl"):
        if (src / name).exists():
            tmp = dest / f".{name}.tmp"
            shutil.copy2(src / name, tmp)
            tmp.replace(dest / name)
