"""Simulation tiers: `planar` (fast, training) and `wheeled` (240 Hz wheels, sim-to-sim check and video).

The bottom of the package: it builds and steps the worlds of a `fcca_mj.task.scenario` config and
episode, the one thing it takes from above, and imports nothing else from the areas. `kinematics`
(numpy only) also serves the robot runner, so this file imports neither MuJoCo nor the scenario code.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # type hints only: importing `fcca_mj.sim.kinematics` must not load MuJoCo or pydantic
    from fcca_mj.sim.base import Sim
    from fcca_mj.task.scenario import ScenarioConfig

TIERS = ("planar", "wheeled")


def make_sim(cfg: ScenarioConfig, tier: str, n_envs: int = 1) -> Sim:
    if tier == "planar":
        from fcca_mj.sim.planar import PlanarSim

        return PlanarSim(cfg, n_envs)
    if tier == "wheeled":
        from fcca_mj.sim.wheeled import WheeledSim

        return WheeledSim(cfg, n_envs)
    raise ValueError(f"unknown tier {tier!r}: use one of {', '.join(TIERS)}")
