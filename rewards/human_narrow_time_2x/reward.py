"""`rewards/human_narrow_time` with the charge inside the zone doubled: an ablation (see README.md).

`rewards/llm5` iteration 1 with two numbers changed: the avoidance zone (0.4 m there) and its charge.

Terms (per agent, before weighting):
  avoidance  -60 on a collision, else -2 exp(-d_min / 3) while d_min < 0.2 m     (-exp, 0.4 m in rewards/human)
  formation  -sqrt(f)                                                                     (unchanged)
  navigation 5 x (previous distance to goal - distance to goal)                           (weight 20 -> 25)
  goal       +5 on the single step the whole team arrives, only without any collision     (weight 100 -> 200)
  time       -1 every step until the whole team has arrived, also for agents already waiting at the goal (new)
An agent within the goal tolerance gets only its goal and time terms.
Each term is multiplied by WEIGHTS[name] * SCALE.
"""

PER_AGENT = True

WEIGHTS = {
    "avoidance": 100.0,
    "formation": 60.0,
    "navigation": 25.0,
    "goal": 200.0,
    "time": 10.0,
}
SCALE = 0.01

COLLISION_PENALTY = -60.0
SAFE_DISTANCE = 0.2  # [m] the hazard gap
NEAR_CHARGE = 2.0  # x the charge per step inside the zone (1 in rewards/human); a collision is unchanged
NAVIGATION_GAIN = 5.0
GOAL_BONUS = 5.0
TIME_PENALTY = -1.0  # x 0.1 -> -0.1 per agent per step; a whole 300-step timeout (-30) stays below one collision (-60)
BIG_DISTANCE = 1.0e3  # replaces inf distances


def reward_avoidance(obs):
    d_min = np.nan_to_num(obs.events.min_obstacle_distance, nan=BIG_DISTANCE, posinf=BIG_DISTANCE, neginf=0.0)
    d_min = np.clip(d_min, 0.0, BIG_DISTANCE)
    near = np.where(d_min < SAFE_DISTANCE, -NEAR_CHARGE * np.exp(-d_min / 3.0), 0.0)
    return np.where(obs.events.collision, COLLISION_PENALTY, near)


def reward_formation(obs):
    f = np.nan_to_num(obs.formation.error, nan=0.0, posinf=1.0e3, neginf=0.0)
    return -np.sqrt(np.maximum(f, 0.0))


def reward_navigation(obs):
    progress = obs.previous.goal_distance - obs.agent.goal_distance
    progress = np.nan_to_num(progress, nan=0.0, posinf=0.0, neginf=0.0)
    return NAVIGATION_GAIN * np.clip(progress, -1.0, 1.0)


def reward_goal(obs):
    # paid once, on the step the whole team has arrived (that step ends the episode), never after a collision
    return GOAL_BONUS * (obs.events.all_reached & ~obs.events.team_collided).astype(float)


def reward_time(obs):
    # every step the team has not finished costs time, including for agents already waiting at the goal
    return np.where(obs.events.all_reached, 0.0, TIME_PENALTY)


TERMS = {
    "avoidance": reward_avoidance,
    "formation": reward_formation,
    "navigation": reward_navigation,
    "goal": reward_goal,
    "time": reward_time,
}

ALWAYS_ACTIVE = ("goal", "time")  # not zeroed once an agent has arrived


def compute_reward(obs):
    arrived = obs.events.reached
    components = {}
    for name, term in TERMS.items():
        value = WEIGHTS[name] * SCALE * term(obs)
        if name not in ALWAYS_ACTIVE:
            value = np.where(arrived, 0.0, value)
        components[name] = np.asarray(value, dtype=float)
    reward = sum(components.values())
    return reward, components
