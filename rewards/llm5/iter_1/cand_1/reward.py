"""Reward v1 (fixed): the authors' reward plus a per-step time penalty and a larger team-arrival bonus.

Terms (per agent, before weighting):
  avoidance  -60 on a collision, else -exp(-d_min / 3) while d_min < 2 x 0.2 m, else 0   (unchanged)
  formation  -sqrt(f)                                                                    (weight 60 -> 70)
  navigation 5 x (previous distance to goal - distance to goal)                          (unchanged)
  time       -0.05 per step while the agent has not arrived                              (new: pace incentive)
  goal       +10 on the step the whole team has arrived, only if no robot has collided   (5 -> 10)
An agent within the goal tolerance gets only its goal term.
"""

PER_AGENT = True

WEIGHTS = {
    "avoidance": 100.0,
    "formation": 70.0,
    "navigation": 20.0,
    "time": 100.0,
    "goal": 100.0,
}
SCALE = 0.01

COLLISION_PENALTY = -60.0
SAFE_DISTANCE = 2 * 0.2  # [m]
NAVIGATION_GAIN = 5.0
TIME_PENALTY = -0.05  # per step per not-yet-arrived agent
GOAL_BONUS = 10.0
FAR = 1.0e3  # replaces inf distances


def reward_avoidance(obs):
    d_min = np.asarray(obs.events.min_obstacle_distance, dtype=float)
    d_min = np.where(np.isfinite(d_min), d_min, FAR)
    d_min = np.maximum(d_min, 0.0)
    near = np.where(d_min < SAFE_DISTANCE, -np.exp(-d_min / 3.0), 0.0)
    return np.where(obs.events.collision, COLLISION_PENALTY, near)


def reward_formation(obs):
    f = np.asarray(obs.formation.error, dtype=float)
    f = np.where(np.isfinite(f), f, 0.0)
    return -np.sqrt(np.maximum(f, 0.0))


def reward_navigation(obs):
    prog = np.asarray(obs.previous.goal_distance, dtype=float) - np.asarray(obs.agent.goal_distance, dtype=float)
    prog = np.where(np.isfinite(prog), prog, 0.0)
    return NAVIGATION_GAIN * prog


def reward_time(obs):
    ones = np.ones_like(np.asarray(obs.agent.goal_distance, dtype=float))
    return TIME_PENALTY * ones


def reward_goal(obs):
    done = np.asarray(obs.events.all_reached, dtype=bool) & ~np.asarray(obs.events.team_collided, dtype=bool)
    return GOAL_BONUS * done.astype(float)


TERMS = {
    "avoidance": reward_avoidance,
    "formation": reward_formation,
    "navigation": reward_navigation,
    "time": reward_time,
    "goal": reward_goal,
}


def compute_reward(obs):
    arrived = np.asarray(obs.events.reached, dtype=bool)
    components = {}
    for name, term in TERMS.items():
        value = WEIGHTS[name] * SCALE * np.asarray(term(obs), dtype=float)
        if name != "goal":
            value = np.where(arrived, 0.0, value)
        value = np.where(np.isfinite(value), value, 0.0)
        components[name] = value
    reward = sum(components.values())
    return reward, components
