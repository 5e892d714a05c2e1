"""Observation classes: what the policy sees and what a reward function receives.

These dataclasses are also rendered into the LLM prompt (`prompt_context()`), so
the designer sees exactly what `compute_reward(obs)` gets. Every array has a
leading agent axis of length N (the robots of one environment). Positions are
in the agent's frame: translated to the agent, axes aligned with the world (the
Mecanum robots hold heading 0, so this is also their body frame). Velocities
are in the world frame. Units: metres, seconds, radians.
"""

from __future__ import annotations

import inspect
import textwrap
from dataclasses import dataclass

import numpy as np

from fcca_mj.task import formation as fm

K_OBSTACLES = 5  # nearest obstacles each agent observes
ACTOR_INPUTS = ("agent", "obstacles", "obstacle_mask")  # the actor's inputs, in the exported network's order


@dataclass
class AgentObs:
    """The agent itself: the paper's [gx, gy, v, theta] plus its velocity."""

    goal: np.ndarray  # (N, 2) own goal position in the agent's frame [gx, gy] [m]
    goal_distance: np.ndarray  # (N,) distance to own goal [m]
    speed: np.ndarray  # (N,) current speed v [m/s]
    heading: np.ndarray  # (N,) direction of motion theta in the world frame [rad]
    velocity: np.ndarray  # (N, 2) current velocity (vx, vy), world frame [m/s]


@dataclass
class FormationObs:
    """The formation: its error and where the teammates are."""

    error: np.ndarray  # (N,) team formation error f = ||L_hat - L_hat_des||_F^2 (0 = perfect triangle; same for all agents)
    teammates: np.ndarray  # (N, N-1, 2) teammates' positions in the agent's frame [m]
    desired: np.ndarray  # (N, N-1, 2) where those teammates sit in the goal triangle, relative to the agent [m]


@dataclass
class ObstacleObs:
    """The K nearest obstacles (moving or static), nearest first."""

    position: np.ndarray  # (N, K, 2) obstacle centre in the agent's frame [p_ox, p_oy] [m]
    velocity: np.ndarray  # (N, K, 2) obstacle velocity, world frame [v_ox, v_oy] [m/s]
    distance: np.ndarray  # (N, K) gap between the robot's and the obstacle's footprints (surface to surface) [m]
    mask: np.ndarray  # (N, K) bool, True where the slot holds a real obstacle (False: padding, ignore it)


@dataclass
class EventObs:
    """What happened in this step."""

    collision: np.ndarray  # (N,) bool, this robot touched an obstacle, a teammate or the arena boundary in this step
    team_collided: np.ndarray  # (N,) bool, some robot of the team has collided in this episode (same for all)
    reached: np.ndarray  # (N,) bool, this robot is within the goal tolerance of its goal now
    all_reached: np.ndarray  # (N,) bool, every robot is within tolerance now (the episode succeeds; same for all)
    hazard: np.ndarray  # (N,) bool, this robot is within the hazard distance of an obstacle's surface
    min_obstacle_distance: np.ndarray  # (N,) gap to the nearest obstacle's surface, d_min [m] (inf if none)
    min_teammate_distance: np.ndarray  # (N,) gap to the nearest teammate's surface [m]


@dataclass
class PreviousObs:
    """Values of the previous step, for progress and acceleration terms."""

    goal_distance: np.ndarray  # (N,) distance to own goal one step ago [m]
    velocity: np.ndarray  # (N, 2) velocity one step ago, world frame [m/s]
    speed: np.ndarray  # (N,) speed one step ago [m/s]
    formation_error: np.ndarray  # (N,) formation error one step ago


@dataclass
class RewardObs:
    """Everything `compute_reward(obs)` receives for one environment step."""

    agent: AgentObs
    formation: FormationObs
    obstacles: ObstacleObs
    events: EventObs
    previous: PreviousObs
    dt: float  # decision period [s] (0.1)
    max_speed: float  # robot speed cap [m/s]
    goal_tolerance: float  # arrival radius [m]
    hazard_distance: float  # hazard gap [m]
    step: int  # decisions since the episode started


OBS_CLASSES = (AgentObs, FormationObs, ObstacleObs, EventObs, PreviousObs, RewardObs)


def prompt_context() -> str:
    """The observation classes as source text, rendered into the LLM prompt."""
    return "\n\n".join(textwrap.dedent(inspect.getsource(c)) for c in OBS_CLASSES)


def sample_reward_obs(n_agents: int = 3, seed: int = 0) -> RewardObs:
    """Plausible random observations, used to validate reward files before training."""
    rng = np.random.default_rng(seed)
    k = K_OBSTACLES
    vel = rng.normal(0, 0.5, (n_agents, 2))
    prev_vel = vel + rng.normal(0, 0.1, (n_agents, 2))
    goal = rng.uniform(-8, 8, (n_agents, 2))
    dist = rng.uniform(0.0, 6.0, (n_agents, k))
    mask = rng.random((n_agents, k)) < 0.8
    collision = rng.random(n_agents) < 0.2
    reached = rng.random(n_agents) < 0.3
    return RewardObs(
        agent=AgentObs(goal=goal, goal_distance=np.linalg.norm(goal, axis=1), speed=np.linalg.norm(vel, axis=1),
                       heading=np.arctan2(vel[:, 1], vel[:, 0]), velocity=vel),
        formation=FormationObs(error=np.full(n_agents, rng.uniform(0, 1)),
                               teammates=rng.uniform(-3, 3, (n_agents, n_agents - 1, 2)),
                               desired=rng.uniform(-2, 2, (n_agents, n_agents - 1, 2))),
        obstacles=ObstacleObs(position=rng.uniform(-5, 5, (n_agents, k, 2)), velocity=rng.normal(0, 0.7, (n_agents, k, 2)),
                              distance=dist, mask=mask),
        events=EventObs(collision=collision, team_collided=np.full(n_agents, collision.any()), reached=reached,
                        all_reached=np.full(n_agents, reached.all()), hazard=(dist < 0.2).any(axis=1),
                        min_obstacle_distance=np.where(mask, dist, np.inf).min(axis=1),
                        min_teammate_distance=rng.uniform(0.1, 3.0, n_agents)),
        previous=PreviousObs(goal_distance=np.linalg.norm(goal, axis=1) + rng.normal(0, 0.1, n_agents),
                             velocity=prev_vel, speed=np.linalg.norm(prev_vel, axis=1),
                             formation_error=np.full(n_agents, rng.uniform(0, 1))),
        dt=0.1, max_speed=1.25, goal_tolerance=0.3, hazard_distance=0.2, step=int(rng.integers(0, 300)),
    )


# --- building observations from the simulator state (batched over envs) ------

POS_SCALE = 10.0  # policy inputs: goal and world positions / POS_SCALE, velocities / max_speed
NEAR_SCALE = 2.0  # goal, teammates, desired offsets, obstacles / NEAR_SCALE: 0.3 m must not read as 0.03
NEAR_CLIP = 10.0  # ... clipped to +-NEAR_CLIP (20 m), inside the observation space's bounds
OBSTACLE_FEATURES = 5  # [p_ox, p_oy, v_ox, v_oy, distance] per obstacle slot
# where policy_inputs puts things: agent features [goal (2), goal distance, velocity (2), f, ...],
# obstacle slots [position (2), velocity (2), gap]
AGENT_GOAL = slice(0, 2)
GOAL_DISTANCE_FEATURE = 2
AGENT_VELOCITY = slice(3, 5)
OBSTACLE_VELOCITY = slice(2, 4)


def agent_feature_size(n_agents: int) -> int:
    return 6 + 4 * (n_agents - 1)


def state_size(n_agents: int, n_obstacles: int) -> int:
    return 6 * n_agents + 4 * n_obstacles + 1 + n_agents


def nearest_obstacles(rel: np.ndarray, gap: np.ndarray, vel: np.ndarray, k: int = K_OBSTACLES):
    """The k nearest of M obstacles per agent, padded when M < k.

    rel (E, N, M, 2) obstacle positions in the agents' frames, gap (E, N, M)
    surface gaps and vel (E, M, 2) world velocities -> position, velocity,
    distance and mask arrays of (E, N, k, ...).
    """
    e, n, m = gap.shape
    take = min(k, m)
    order = np.argsort(gap, axis=-1)[..., :take]
    pos = np.zeros((e, n, k, 2))
    v = np.zeros((e, n, k, 2))
    dist = np.full((e, n, k), 10.0)  # padding reads as "far away"
    mask = np.zeros((e, n, k), dtype=bool)
    if take:
        pos[:, :, :take] = np.take_along_axis(rel, order[..., None], axis=2)
        dist[:, :, :take] = np.take_along_axis(gap, order, axis=2)
        v_all = np.broadcast_to(vel[:, None], (e, n, m, 2))
        v[:, :, :take] = np.take_along_axis(v_all, order[..., None], axis=2)
        mask[:, :, :take] = True
    return pos, v, dist, mask


def surface_gaps(pos: np.ndarray, opos: np.ndarray, robot_radius: float, obstacle_radius) -> np.ndarray:
    """Gaps (E, N, M) between robot footprints (E, N, 2) and obstacle footprints (E, M, 2) [m].

    obstacle_radius: a scalar or (E, M) radii.
    """
    r_obs = np.asarray(obstacle_radius, dtype=float)
    r_obs = r_obs[:, None, :] if r_obs.ndim == 2 else r_obs
    return np.linalg.norm(pos[:, :, None] - opos[:, None], axis=-1) - robot_radius - r_obs


@dataclass
class LocalView:
    """What one robot perceives of the world: the groups `policy_inputs` reads."""

    agent: AgentObs
    formation: FormationObs
    obstacles: ObstacleObs


def local_view(pos: np.ndarray, vel: np.ndarray, goals: np.ndarray, opos: np.ndarray, ovel: np.ndarray,
               gap: np.ndarray, desired_laplacian: np.ndarray | None = None,
               desired_rel: np.ndarray | None = None) -> LocalView:
    """The local observation from world-frame state, batched over envs: training and the robots both use it.

    pos, vel, goals (E, N, 2); opos, ovel (E, M, 2); gap (E, N, M) from `surface_gaps`.
    desired_laplacian (E, N, N) and desired_rel (E, N, N-1, 2) are functions of the goals alone;
    pass them when cached per episode (the task does), else they are computed here.
    """
    e, n, _ = pos.shape
    goal_rel = goals - pos
    others = ~np.eye(n, dtype=bool)  # (i, j) pairs with j != i, row by row
    if desired_laplacian is None:
        desired_laplacian = fm.desired_laplacian(goals)  # the goal shape in the robots' assigned order
    if desired_rel is None:
        desired_rel = (goals[:, None] - goals[:, :, None])[:, others].reshape(e, n, n - 1, 2)
    f = fm.formation_error(pos, desired_laplacian)
    teammates = (pos[:, None] - pos[:, :, None])[:, others].reshape(e, n, n - 1, 2)
    o_pos, o_vel, o_dist, o_mask = nearest_obstacles(opos[:, None] - pos[:, :, None], gap, ovel, K_OBSTACLES)
    return LocalView(
        agent=AgentObs(goal=goal_rel, goal_distance=np.linalg.norm(goal_rel, axis=-1),
                       speed=np.linalg.norm(vel, axis=-1), heading=np.arctan2(vel[..., 1], vel[..., 0]),
                       velocity=vel),
        formation=FormationObs(error=np.broadcast_to(f[:, None], (e, n)).copy(), teammates=teammates,
                               desired=desired_rel),
        obstacles=ObstacleObs(position=o_pos, velocity=o_vel, distance=o_dist, mask=o_mask),
    )


def policy_inputs(obs: RewardObs | LocalView, max_speed: float) -> dict[str, np.ndarray]:
    """Normalized network inputs from a batched RewardObs (or LocalView) with leading axes (E, N).

    Returns `agent` (E, N, agent_feature_size), `obstacles` (E, N, K, 5) and
    `obstacle_mask` (E, N, K): the actor's local view.
    """
    a, f, o = obs.agent, obs.formation, obs.obstacles
    e, n = a.speed.shape
    agent = np.concatenate([
        np.clip(a.goal / NEAR_SCALE, -NEAR_CLIP, NEAR_CLIP),  # metres matter near the goal: 0.3 m reads 0.15
        np.minimum(a.goal_distance[..., None] / NEAR_SCALE, NEAR_CLIP),
        a.velocity / max_speed,
        np.minimum(f.error, 4.0)[..., None],
        np.clip(f.teammates.reshape(e, n, -1) / NEAR_SCALE, -NEAR_CLIP, NEAR_CLIP),
        np.clip(f.desired.reshape(e, n, -1) / NEAR_SCALE, -NEAR_CLIP, NEAR_CLIP),
    ], axis=-1)
    obstacles = np.concatenate([
        np.clip(o.position / NEAR_SCALE, -NEAR_CLIP, NEAR_CLIP),
        o.velocity / max_speed,
        np.minimum(o.distance, 10.0)[..., None] / NEAR_SCALE,
    ], axis=-1) * o.mask[..., None]
    return {"agent": agent.astype(np.float32), "obstacles": obstacles.astype(np.float32),
            "obstacle_mask": o.mask.astype(np.float32)}


def global_state(robot_pos, robot_vel, goals, obstacle_pos, obstacle_vel, time_fraction, max_speed) -> np.ndarray:
    """The centralized critic's view (E, N, state_size): the whole world plus the slot's one-hot agent id."""
    e, n, _ = robot_pos.shape
    world = np.concatenate([
        robot_pos.reshape(e, -1) / POS_SCALE,
        robot_vel.reshape(e, -1) / max_speed,
        goals.reshape(e, -1) / POS_SCALE,
        obstacle_pos.reshape(e, -1) / POS_SCALE,
        obstacle_vel.reshape(e, -1) / max_speed,
        time_fraction[:, None],
    ], axis=-1)
    ids = np.broadcast_to(np.eye(n), (e, n, n))
    return np.concatenate([np.broadcast_to(world[:, None], (e, n, world.shape[-1])), ids], axis=-1).astype(np.float32)
