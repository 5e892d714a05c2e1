"""Weight template: fixed terms, tunable WEIGHTS (rewritten by `fcca_mj.design.reward_api.render_template`).

Every term is a dimensionless or SI quantity with a fixed sign (penalties <= 0, bonuses >= 0); a
weight >= 0 scales it, and each scaled term is logged as reward/<name>. Only the WEIGHTS values are
meant to change: the scripted designer edits them by fixed rules from the evaluation metrics.
"""

PER_AGENT = True  # each agent's reward depends only on its own rows of obs (checked by the loader)

WEIGHTS = {
    "goal": 20.0,  # once, when the whole team has arrived (the episode ends then), only without a collision
    "collision": 253.2,  # per collision of this robot
    "progress": 10.0,  # per metre of progress toward the own goal
    "formation": 2.25,  # per unit of formation error f
    "proximity": 5.062,  # 0 beyond 2 x hazard_distance, 1 at contact
    "velocity_stability": 0.1,  # per m/s of velocity change between decisions
    "time": 0.05,  # per step while not yet at the goal
}


def reward_goal(obs):
    return 1.0 * (obs.events.all_reached & ~obs.events.team_collided)


def reward_collision(obs):
    return -1.0 * obs.events.collision


def reward_progress(obs):
    return obs.previous.goal_distance - obs.agent.goal_distance


def reward_formation(obs):
    return -obs.formation.error


def reward_proximity(obs):
    reach = 2.0 * obs.hazard_distance
    return -np.clip(1.0 - obs.events.min_obstacle_distance / reach, 0.0, 1.0)


def reward_velocity_stability(obs):
    return -np.linalg.norm(obs.agent.velocity - obs.previous.velocity, axis=-1)


def reward_time(obs):
    return -1.0 * ~obs.events.reached


TERMS = {
    "goal": reward_goal,
    "collision": reward_collision,
    "progress": reward_progress,
    "formation": reward_formation,
    "proximity": reward_proximity,
    "velocity_stability": reward_velocity_stability,
    "time": reward_time,
}


def compute_reward(obs):
    components = {name: WEIGHTS[name] * term(obs) for name, term in TERMS.items()}
    reward = sum(components.values())
    return reward, components
