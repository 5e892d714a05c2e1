"""fcca-mj: LLM-guided reward design for formation control with collision avoidance, in MuJoCo.

One folder per area, each importing only the ones before it: `sim` (the physics tiers), `task` (the
problem, from scenario to metrics), `baselines` (classic controllers), `rl` (learning a policy),
`design` (reward design); `deploy` (taking a policy to robots) builds on `rl`. The few imports that
reach up are named in their folder's `__init__.py` and checked by tests/test_layout.py. The command
line, the configs and what every area shares (run state and lock, progress bars, plots, the confidence
intervals of success rates) stay at this level. README.md, "Code layout", has one line per module.

The files that ship with the package (MJCF models, prompt templates, the reward files and the trained
policy) are package data under `fcca_mj/data/`, found through importlib.resources: the same code reads
them from a wheel in site-packages, an editable install or a source checkout. In the repository they are
the top-level `models/`, `prompts/` and `rewards/` folders (`fcca_mj/data/*` link to them).
"""

from importlib.metadata import PackageNotFoundError, version
from importlib.resources import files
from pathlib import Path

try:
    __version__ = version("fcca-mj")
except PackageNotFoundError:  # a source checkout on sys.path that was never installed
    __version__ = "0+unknown"

DATA = Path(str(files(__name__) / "data"))
MODELS = DATA / "models"
REWARDS = DATA / "rewards"
PROMPTS = DATA / "prompts"


def shipped(path: str | Path) -> Path:
    """`path` where it exists (a relative path counts from the current directory), else the shipped copy.

    A relative path that does not exist names a file under the shipped rewards when there is one there:
    `rewards/human`, `human` and `progress_safe/policy.zip` work from any directory.
    """
    p = Path(path)
    if p.exists() or p.is_absolute():
        return p
    parts = p.parts[1:] if p.parts[:1] == ("rewards",) else p.parts
    copy = REWARDS.joinpath(*parts)
    return copy if parts and copy.exists() else p


# registered here, by its import string, so that `import fcca_mj` is enough for gymnasium.make and
# MuJoCo/torch load only when the env is made; the robot runner (fcca_mj.deploy.runner) runs where only numpy
# and onnxruntime are installed, so the package imports without gymnasium too
try:
    import gymnasium
except ImportError:
    pass
else:
    gymnasium.register(id="fcca_mj/FCCA-v0", entry_point="fcca_mj.task.env:FCCAEnv", max_episode_steps=None)
