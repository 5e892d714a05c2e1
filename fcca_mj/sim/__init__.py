"""Simulation tiers: `planar` (fast, training) and `wheeled` (240 Hz wheels, sim-to-sim check and video)."""

from __future__ import annotations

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
