"""Scenario configs and the seeded sampler of starts, goals and obstacles.

Numbers follow the paper and its authors' evaluation code (docs/scenario.md).
An `Episode` is everything random about one episode; the simulation tiers only
replay it, so the same seed gives the same episode in `planar` and `wheeled`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from fcca_mj.task.formation import assign_goals


MAX_EPISODE_STEPS = 100_000  # decisions per episode (time_limit / dt)
EVAL_SEED_BASE = 10**9  # clear of the small raw seeds that tests and examples pass to `sample` directly
EVAL_SEED_STRIDE = 1_000_003  # evaluation seeds stay disjoint from training's random episode seeds in practice


class ScenarioError(ValueError):
    """A scenario that cannot be loaded or sampled; the message names the field."""


class ScenarioConfig(BaseModel):
    """One scenario. Unknown keys are an error, not a warning."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = "custom"
    arena_half: float = Field(10.0, gt=0, description="arena is [-h, h]^2 [m]")
    dt: float = Field(0.1, gt=0, description="decision period [s] (10 Hz)")
    time_limit: float = Field(30.0, gt=0, description="episode limit [s]")
    # robots
    n_robots: int = Field(3, ge=2)
    robot_radius: float = Field(0.3, gt=0, description="footprint judged for collision/hazard [m]")
    max_speed: float = Field(1.25, gt=0, description="robot speed cap [m/s] (0.5 in the real-world setting)")
    max_accel: float = Field(2.5, gt=0, description="planar-tier acceleration limit [m/s^2]")
    start_anchor: tuple[float, float] = (-5.0, -5.0)
    start_spacing: float = Field(1.0, gt=0, description="robots start on a line along +y [m]")
    goal_anchors: tuple[tuple[float, float], ...] = ((5.0, 6.0), (4.0, 6.0), (3.0, 6.0), (2.0, 6.0))
    goal_offset: float = Field(0.5, ge=0, description="uniform [0, offset) added to the goal anchor [m]")
    formation_edge: float = Field(2.0, gt=0, description="edge of the goal triangle [m]")
    goal_assignment: Literal["non_crossing", "index"] = Field(
        "non_crossing", description="non_crossing: goals matched so the straight paths do not cross; "
                                    "index: robot i gets vertex i of the triangle, whatever the paths")
    goal_tolerance: float = Field(0.3, gt=0, description="a robot has arrived within this distance [m]")
    hazard_distance: float = Field(0.2, gt=0, description="surface gap that counts as a hazard [m]")
    # obstacles
    n_obstacles: int = Field(7, ge=0)
    moving_fraction: float = Field(0.7, ge=0, le=1)
    obstacle_radius: float = Field(0.3, gt=0, description="obstacle footprint [m]; what the robots' "
                                                          "observations assume")
    obstacle_radius_range: tuple[float, float] | None = Field(
        None, description="(low, high): each obstacle's true footprint is drawn uniformly in it per episode "
                          "(collisions and hazards are judged on it); None: obstacle_radius")
    obstacle_max_speed: float = Field(1.25, gt=0, description="moving obstacles draw a speed in [min, max]")
    obstacle_min_speed: float = Field(0.5, gt=0)
    obstacle_region: tuple[float, float, float, float] | None = Field(
        None, description="(xmin, xmax, ymin, ymax) where obstacles live; None: the whole arena"
    )
    obstacle_clearance: float = Field(0.6, ge=0, description="extra gap to starts, goals and each other [m]")
    obstacle_orca: bool = Field(False, description="moving obstacles avoid each other with ORCA (pyrvo)")
    obstacle_motion: Literal["patrol", "stop"] = Field(
        "patrol", description="patrol: moving obstacles shuttle between start and end; stop: they drive to "
                              "the end once and stay there")
    instant_velocity: bool = Field(False, description="planar tier: each robot's velocity jumps to its command "
                                                      "at every decision (no acceleration limit)")

    @model_validator(mode="after")
    def _check(self) -> "ScenarioConfig":
        for name, value in self:
            values = value if isinstance(value, tuple) else (value,)
            flat = [v for x in values for v in (x if isinstance(x, tuple) else (x,))]
            if any(isinstance(v, float) and not math.isfinite(v) for v in flat):
                raise ValueError(f"{name} must be finite, got {value}")
        steps = self.time_limit / self.dt
        if not 1 <= steps <= MAX_EPISODE_STEPS:
            raise ValueError(f"time_limit / dt must give 1 to {MAX_EPISODE_STEPS} decisions per episode, "
                             f"got {steps:.3g}")
        radii = self.obstacle_radius_range
        if radii is not None and not 0 < radii[0] <= radii[1]:
            raise ValueError(f"obstacle_radius_range must be (low, high) with 0 < low <= high, got "
                             f"{self.obstacle_radius_range}")
        if self.obstacle_min_speed > self.obstacle_max_speed:
            raise ValueError("obstacle_min_speed must be <= obstacle_max_speed")
        if not self.goal_anchors:
            raise ValueError("goal_anchors must name at least one anchor")
        if self.obstacle_region is not None:
            x0, x1, y0, y1 = self.obstacle_region
            if not (-self.arena_half <= x0 < x1 <= self.arena_half and -self.arena_half <= y0 < y1 <= self.arena_half):
                raise ValueError("obstacle_region must be (xmin < xmax, ymin < ymax) inside the arena")
        for p in (self.start_anchor, *self.goal_anchors):
            if max(abs(p[0]), abs(p[1])) > self.arena_half - 1.0:
                raise ValueError(f"start/goal anchor {p} must lie at least 1 m inside the arena")
        return self

    @property
    def n_steps(self) -> int:
        """Decisions per episode."""
        return int(round(self.time_limit / self.dt))

    @property
    def n_moving(self) -> int:
        return int(round(self.moving_fraction * self.n_obstacles))

    def desired_offsets(self) -> np.ndarray:
        """Goal triangle vertices relative to the anchor, (n_robots, 2).

        Three robots: an equilateral triangle of edge `formation_edge`; more robots
        sit on a regular polygon of the same edge.
        """
        n, e = self.n_robots, self.formation_edge
        radius = e / (2 * math.sin(math.pi / n))
        ang = math.pi / 2 + 2 * math.pi * np.arange(n) / n
        pts = radius * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        return pts - pts[0]

    def sample(self, seed: int) -> "Episode":
        return sample_episode(self, seed)

    def eval_episode(self, seed: int, episode: int) -> "Episode":
        """Episode `episode` of evaluation seed `seed`: what eval, rollout, render and scenario show run."""
        return self.sample(episode_seed(seed, episode))


@dataclass(frozen=True)
class Episode:
    """Everything random about one episode (world frame, metres, m/s)."""

    seed: int
    starts: np.ndarray  # (N, 2) robot start positions
    goals: np.ndarray  # (N, 2) robot goal positions (the triangle)
    obstacle_start: np.ndarray  # (M, 2)
    obstacle_end: np.ndarray  # (M, 2) equal to start for static obstacles
    obstacle_speed: np.ndarray  # (M,) cruise speed, 0 for static obstacles
    obstacle_radius: np.ndarray | None = None  # (M,) true footprints [m]; None: the scenario's obstacle_radius

    @property
    def obstacle_moving(self) -> np.ndarray:
        return self.obstacle_speed > 0


def episode_seed(seed: int, episode: int) -> int:
    """The sampler seed of episode `episode` (0, 1, ...) of evaluation seed `seed`.

    The one mapping from the command line's `--seed S --episode K` (eval and rollout: `--seeds`,
    episodes 0..N-1) to an episode, so every command, method and tier sees the same episodes.
    """
    if not 0 <= episode < EVAL_SEED_STRIDE:
        raise ScenarioError(f"episode index must be in 0..{EVAL_SEED_STRIDE - 1}, got {episode}")
    return EVAL_SEED_BASE + seed * EVAL_SEED_STRIDE + episode


def sample_episode(cfg: ScenarioConfig, seed: int) -> Episode:
    """Draw starts, goals and obstacles; the same (cfg, seed) gives the same episode."""
    rng = np.random.default_rng(seed)
    n = cfg.n_robots
    starts = np.asarray(cfg.start_anchor) + np.stack([np.zeros(n), cfg.start_spacing * np.arange(n)], axis=1)
    anchor = np.asarray(cfg.goal_anchors[rng.integers(len(cfg.goal_anchors))], dtype=float)
    anchor = anchor + rng.uniform(0.0, cfg.goal_offset, size=2) if cfg.goal_offset > 0 else anchor
    goals = anchor + cfg.desired_offsets()
    if cfg.goal_assignment == "non_crossing":
        goals = assign_goals(starts, goals)

    m, h = cfg.n_obstacles, cfg.arena_half
    region = cfg.obstacle_region or (-h + 1.0, h - 1.0, -h + 1.0, h - 1.0)
    keep_clear = np.concatenate([starts, goals])
    gap = cfg.robot_radius + cfg.obstacle_radius + cfg.obstacle_clearance
    obstacle_gap = 2 * cfg.obstacle_radius + cfg.obstacle_clearance
    placed: list[np.ndarray] = []
    ends: list[np.ndarray] = []
    low = np.array([region[0], region[2]])
    span = np.array([region[1], region[3]]) - low

    def distance(cand: np.ndarray, points: np.ndarray) -> np.ndarray:
        # np.linalg.norm's own arithmetic (the same bits), without its per-call checks
        d = cand[:, None] - points[None]
        return np.sqrt((d * d).sum(axis=-1))

    def draw_free(avoid_obstacles: bool) -> np.ndarray:
        # draw candidates in blocks and keep the first free one: same distribution as one-at-a-time
        # rejection sampling, without a Python loop per candidate
        others = np.asarray(placed) if avoid_obstacles and placed else None
        for _ in range(250):
            cand = low + span * rng.random((8, 2))  # rng.uniform(low, high)'s arithmetic and draws
            ok = distance(cand, keep_clear).min(axis=1) >= gap
            if others is not None:
                ok &= distance(cand, others).min(axis=1) >= obstacle_gap
            hits = ok.nonzero()[0]
            if len(hits):
                return cand[hits[0]]
        raise ScenarioError(
            f"scenario {cfg.name!r}: cannot place {m} obstacles in obstacle_region {region} clear of starts and "
            f"goals; make obstacle_region larger or reduce n_obstacles / obstacle_radius / obstacle_clearance"
        )

    for _ in range(m):
        placed.append(draw_free(True))
    n_moving = cfg.n_moving
    for i in range(m):
        ends.append(draw_free(False) if i < n_moving else placed[i])
    speed = np.zeros(m)
    speed[:n_moving] = rng.uniform(cfg.obstacle_min_speed, cfg.obstacle_max_speed, size=n_moving)
    radius = None
    if cfg.obstacle_radius_range is not None:
        # a stream of its own: the rest of the episode is the same as without the range (paired comparisons)
        radius = np.random.default_rng([seed, 3]).uniform(*cfg.obstacle_radius_range, size=m)
    return Episode(
        seed=seed,
        starts=starts,
        goals=goals,
        obstacle_start=np.asarray(placed, dtype=float).reshape(m, 2),
        obstacle_end=np.asarray(ends, dtype=float).reshape(m, 2),
        obstacle_speed=speed,
        obstacle_radius=radius,
    )


def with_active_obstacles(cfg: ScenarioConfig, ep: Episode, active: int) -> Episode:
    """The episode with all but `active` of its obstacles parked, static, in the arena's far corner.

    The obstacle curriculum of training: the world keeps all its obstacles (the critic's global state
    and the simulated bodies keep their size) while only `active` of them, chosen per episode, move and
    stand where the scenario drew them. Parked obstacles are real static obstacles in the corner
    opposite the start-to-goal corridor, one footprint plus clearance apart, so nothing meets them on the
    way to the goal.
    """
    m = len(ep.obstacle_speed)
    if active >= m:
        return ep
    keep = np.zeros(m, dtype=bool)
    keep[np.random.default_rng([ep.seed, 1]).permutation(m)[:max(active, 0)]] = True
    corner = np.array([cfg.arena_half - 1.0, -(cfg.arena_half - 1.0)])  # (+x, -y): away from start and goals
    step = 2 * cfg.obstacle_radius + cfg.obstacle_clearance
    per_row = max(1, int((cfg.arena_half - 1.0) // step))
    slots = np.array([corner + step * np.array([-(k % per_row), k // per_row]) for k in range(m)])
    start, end, speed = ep.obstacle_start.copy(), ep.obstacle_end.copy(), ep.obstacle_speed.copy()
    start[~keep] = end[~keep] = slots[: (~keep).sum()]
    speed[~keep] = 0.0
    return replace(ep, obstacle_start=start, obstacle_end=end, obstacle_speed=speed)


def with_start_fraction(ep: Episode, fraction: float) -> Episode:
    """The episode with each robot starting `fraction` of the way from its goal to its drawn start.

    The distance curriculum of training (a reverse curriculum, Florensa et al. 2017): at 0 the team
    starts on its goals, at 1 on the scenario's start line; obstacles stay where they were drawn.
    """
    if fraction >= 1.0:
        return ep
    return replace(ep, starts=ep.goals + max(fraction, 0.0) * (ep.starts - ep.goals))


# Built-in scenarios. `complex` caps obstacle speed at the paper's 1.25 m/s;
# the authors' code uses 1.0 (set obstacle_max_speed to match it).
BUILTIN: dict[str, dict] = {
    "open": dict(name="open", n_obstacles=0),
    "simple": dict(name="simple", n_obstacles=3, moving_fraction=1.0),
    "complex": dict(name="complex", n_obstacles=7, moving_fraction=0.7),
    "dense": dict(name="dense", n_obstacles=7, moving_fraction=0.7, obstacle_region=(-2.5, 2.5, -2.5, 2.5),
                  obstacle_clearance=0.3),
}

Kind = Literal["open", "simple", "complex", "dense"]


def _format_validation(err: ValidationError, source: str) -> str:
    lines = []
    for e in err.errors():
        field = ".".join(str(x) for x in e["loc"]) or "(root)"
        if not e["loc"]:  # a check across fields
            lines.append(f"{source}: {e['msg'].removeprefix('Value error, ')}")
        elif e["type"] == "extra_forbidden":
            valid = ", ".join(sorted(ScenarioConfig.model_fields))
            lines.append(f"{source}: unknown key {field!r}; valid keys are: {valid}")
        else:
            lines.append(f"{source}: field {field!r}: {e['msg']}")
    return "\n".join(lines)


def make_scenario(data: dict, source: str = "scenario") -> ScenarioConfig:
    try:
        return ScenarioConfig(**data)
    except ValidationError as err:
        raise ScenarioError(_format_validation(err, source)) from None


def _parse(path: Path, text: str):
    """The TOML or YAML document in `text`; ScenarioError naming the file, line and problem."""
    if path.suffix == ".toml":
        import tomllib

        try:
            return tomllib.loads(text)
        except tomllib.TOMLDecodeError as err:
            raise ScenarioError(f"scenario file {path}: invalid TOML: {err}") from None
    import yaml

    try:
        return yaml.safe_load(text) or {}
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(err, "problem", None) or str(err).splitlines()[0]
        raise ScenarioError(f"scenario file {path}: invalid YAML{where}: {problem}") from None


def load_scenario(name_or_path: str | Path, **overrides) -> ScenarioConfig:
    """A built-in scenario by name, or a TOML/YAML file (optionally `base = "complex"`)."""
    key = str(name_or_path)
    if key in BUILTIN:
        return make_scenario({**BUILTIN[key], **overrides}, source=f"scenario {key!r}")
    path = Path(key)
    if not path.exists():
        raise ScenarioError(
            f"unknown scenario {key!r}: use one of {', '.join(BUILTIN)} or a path to a .toml/.yaml file"
        )
    if path.suffix not in (".toml", ".yaml", ".yml"):
        raise ScenarioError(f"scenario file {path}: expected a .toml, .yaml or .yml suffix")
    if not path.is_file():
        raise ScenarioError(f"scenario file {path}: not a file")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ScenarioError(f"scenario file {path}: not UTF-8 text (a binary file?)") from None
    except OSError as err:
        raise ScenarioError(f"scenario file {path}: cannot be read ({err.strerror or err})") from None
    data = _parse(path, text)
    if not isinstance(data, dict):
        raise ScenarioError(f"scenario file {path}: top level must be a table of keys")
    base = data.pop("base", None)
    if base is not None and base not in BUILTIN:
        raise ScenarioError(f"scenario file {path}: field 'base' must be one of {', '.join(BUILTIN)}")
    merged = {**(BUILTIN[base] if base else {}), "name": path.stem, **data, **overrides}
    return make_scenario(merged, source=f"scenario file {path}")
