"""fcca-mj: LLM-guided reward design for formation control with collision avoidance, in MuJoCo."""

from pathlib import Path

__version__ = "0.1.0"

ROOT = Path(__file__).resolve().parent.parent  # the source checkout (models/, rewards/, prompts/)
MODELS = ROOT / "models"
REWARDS = ROOT / "rewards"
PROMPTS = ROOT / "prompts"
