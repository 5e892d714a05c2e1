"""`rewards/human` with its avoidance zone narrowed to the hazard gap: an ablation (see README.md).

Terms (per agent, before weighting):
  avoidance  -60 on a collision, else -exp(-d_min / 3) while d_min < 0.2 m (rewards/human: 2 x 0.2 m), else 0
  formation  -sqrt(f)
  navigation 5 x (previous distance to goal - distance to goal)
  goal       +5 while the agent is within the goal tolerance, and only if no robot of the team has collided
An agent within the goal tolerance gets only its goal term (the other terms are zero once it has arrived).
Each term is multiplied by WEIGHTS[name] * SCALE: the published weights are percentages.
"""

PER_AGENT = True  # each agent's reward depends only on its own rows of obs (checked by the loader)

WEIGHTS = {
    "avoidance": 100.0,
    "formation": 60.0,
    "navigation": 20.0,
    "goal": 100.0,
}
SCALE = 0.01  # the published weights read as percentages: a collision costs -60 x 100 % = -60

COLLISION_PENALTY = -60.0
SAFE_DISTANCE = 0.2  # [m] the avoidance term is active inside the 0.2 m hazard gap only
NAVIGATION_GAIN = 5.0
GOAL_BONUS = 5.0


def reward_avoidance(obs):
    d_min = obs.events.min_obstacle_distance
    near = np.where(d_min < SAFE_DISTANCE, -np.exp(-d_min / 3.0), 0.0)
    return np.where(obs.events.collision, COLLISION_PENALTY, near)


def reward_formation(obs):
    return -np.sqrt(np.maximum(obs.formation.error, 0.0))


def reward_navigation(obs):
    return NAVIGATION_GAIN * (obs.previous.goal_distance - obs.agent.goal_distance)


def reward_goal(obs):
    # paid on the step the whole team has arrived (that step ends the episode), never after a collision
    return GOAL_BONUS * (obs.events.all_reached & ~obs.events.team_collided)


TERMS = {
    "avoidance": reward_avoidance,
    "formation": reward_formation,
    "navigation": reward_navigation,
    "goal": reward_goal,
}


def compute_reward(obs):
    arrived = obs.events.reached
    components = {}
    for name, term in TERMS.items():
        value = WEIGHTS[name] * SCALE * term(obs)
        if name != "goal":
            value = np.where(arrived, 0.0, value)  # once at the goal an agent gets only its goal term
        components[name] = value
    reward = sum(components.values())
    return reward, components
