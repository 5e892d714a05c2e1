"""Shaped reward for `complex`, hand-designed here after the first trainings (see README.md).

Terms (per agent), each scaled by WEIGHTS[name] and logged as reward/<name>:
  goal        +1 on the step the whole team has arrived (that step ends the episode), never after a collision
  collision   -1 when this robot touches an obstacle or a teammate (the episode ends)
  progress    metres of progress toward the own goal in this step
  proximity   -(1 - gap / reach)^2 for each observed obstacle closer than `reach` (early warning)
  closing     -closing speed toward each obstacle inside `reach`, weighted like proximity (anticipation)
  formation   -f, the team's formation error
  time        -1 per step while this robot is not at its goal
"""

PER_AGENT = True  # each agent's reward depends only on its own rows of obs (checked by the loader)

WEIGHTS = {
    "goal": 50.0,
    "collision": 300.0,  # above the whole episode's progress (about 13 m x 10): crashing never pays
    "progress": 10.0,
    "proximity": 2.0,
    "closing": 1.0,
    "formation": 1.0,
    "time": 0.05,
}
REACH = 1.0  # [m] footprint gap inside which an obstacle counts as close


def nearness(obs):
    """(N, K) in [0, 1]: 1 at contact, 0 beyond REACH or for padding slots."""
    near = np.clip(1.0 - obs.obstacles.distance / REACH, 0.0, 1.0)
    return np.where(obs.obstacles.mask, near, 0.0)


def reward_goal(obs):
    return 1.0 * (obs.events.all_reached & ~obs.events.team_collided)


def reward_collision(obs):
    return -1.0 * obs.events.collision


def reward_progress(obs):
    return obs.previous.goal_distance - obs.agent.goal_distance


def reward_proximity(obs):
    return -np.sum(nearness(obs) ** 2, axis=-1)


def reward_closing(obs):
    rel_pos = obs.obstacles.position  # (N, K, 2), obstacle minus robot
    rel_vel = obs.obstacles.velocity - obs.agent.velocity[:, None, :]
    dist = np.maximum(np.linalg.norm(rel_pos, axis=-1), 1e-6)
    closing = np.maximum(-np.sum(rel_pos * rel_vel, axis=-1) / dist, 0.0)  # [m/s] approach speed
    return -np.sum(nearness(obs) * closing, axis=-1)


def reward_formation(obs):
    return -obs.formation.error


def reward_time(obs):
    return -1.0 * ~obs.events.reached


TERMS = {
    "goal": reward_goal,
    "collision": reward_collision,
    "progress": reward_progress,
    "proximity": reward_proximity,
    "closing": reward_closing,
    "formation": reward_formation,
    "time": reward_time,
}


def compute_reward(obs):
    components = {name: WEIGHTS[name] * term(obs) for name, term in TERMS.items()}
    reward = sum(components.values())
    return reward, components
