"""The reward Qwen2.5-72B wrote in the paper, transcribed from the authors' public code (see README.md).

Terms (per agent, before weighting):
  goal               +200 while the agent is within the goal tolerance, only if no robot of the team collided
  collision          -100 when this robot collides in this step
  progress           previous distance to goal - distance to goal [m]
  formation          -10 f
  velocity_stability -|v - v_prev| (speed change) [m/s]
  time_efficiency    progress x v
  proximity          -1 / d_min while d_min < 0.2 m (d_min floored at 0.01 m so the term stays finite)
The constants are the published ones; WEIGHTS (all 1) only exists so every term is logged and can be tuned.
"""

PER_AGENT = True  # each agent's reward depends only on its own rows of obs (checked by the loader)

WEIGHTS = {
    "goal": 1.0,
    "collision": 1.0,
    "progress": 1.0,
    "formation": 1.0,
    "velocity_stability": 1.0,
    "time_efficiency": 1.0,
    "proximity": 1.0,
}

GOAL_BONUS = 200.0
COLLISION_PENALTY = -100.0
FORMATION_GAIN = 10.0
PROXIMITY_RANGE = 0.2  # [m]
MIN_GAP = 0.01  # [m] floor on d_min in the proximity term (the published -1/d_min is unbounded at contact)


def reward_goal(obs):
    # paid on the step the whole team has arrived (that step ends the episode), never after a collision
    return GOAL_BONUS * (obs.events.all_reached & ~obs.events.team_collided)


def reward_collision(obs):
    return COLLISION_PENALTY * obs.events.collision


def reward_progress(obs):
    return obs.previous.goal_distance - obs.agent.goal_distance


def reward_formation(obs):
    return -FORMATION_GAIN * obs.formation.error


def reward_velocity_stability(obs):
    return -np.abs(obs.agent.speed - obs.previous.speed)


def reward_time_efficiency(obs):
    return reward_progress(obs) * obs.agent.speed


def reward_proximity(obs):
    d_min = obs.events.min_obstacle_distance
    return np.where(d_min < PROXIMITY_RANGE, -1.0 / np.maximum(d_min, MIN_GAP), 0.0)


TERMS = {
    "goal": reward_goal,
    "collision": reward_collision,
    "progress": reward_progress,
    "formation": reward_formation,
    "velocity_stability": reward_velocity_stability,
    "time_efficiency": reward_time_efficiency,
    "proximity": reward_proximity,
}


def compute_reward(obs):
    components = {name: WEIGHTS[name] * term(obs) for name, term in TERMS.items()}
    reward = sum(components.values())
    return reward, components
