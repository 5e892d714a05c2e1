"""Classic controllers: the scripted formation go-to-goal, ORCA-F (pyrvo) and APF.

A controller maps the batched observation of `FCCATask.last_obs` (leading axes
(E, N), agent frame) to actions (E, N, 2) in the env's units: desired world
velocity / max_speed. Each robot uses only its own local observation.

They read `fcca_mj.task.observe`'s observation classes and import nothing from `rl`, `design` or
`deploy` (`rl.imitate` clones them).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from fcca_mj.task.observe import RewardObs


class Controller(Protocol):
    name: str

    def act(self, obs: RewardObs) -> np.ndarray: ...


def make_controller(name: str, **kwargs) -> Controller:
    if name == "scripted":
        from fcca_mj.baselines.scripted import ScriptedController

        return ScriptedController(**kwargs)
    if name in ("orca-f", "orca"):
        from fcca_mj.baselines.orca import OrcaFController

        return OrcaFController(**kwargs)
    if name == "apf":
        from fcca_mj.baselines.apf import APFController

        return APFController(**kwargs)
    raise ValueError(f"unknown controller {name!r}: use scripted, orca-f or apf")


CONTROLLERS = ("scripted", "orca-f", "apf")
