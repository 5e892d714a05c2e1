"""Iteration 2: restore formation priority (req. 2) lost in iteration 1.

Iteration 1 raised navigation (20 -> 25) and added a -0.1 time penalty; the team rushed, formation error
rose from 0.027 to 0.036 (target 0.03) and collisions rose from 0.01 to 0.03 (at the limit).
Changes:
  navigation weight 25 -> 20 (as in iteration 0, which met the formation target)
  formation  weight 60 -> 80 (formation outranks speed)
  time       weight 10 -> 5  (-0.05 per agent per step: some pressure on time, the lowest priority)
Terms (per agent, before weighting):
  avoidance  -60 on a collision, else -exp(-d_min / 3) while d_min < 2 x 0.2 m, else 0
  formation  -sqrt(f)
  navigation 5 x (previous distance to goal - distance to goal)
  goal       +5 on the single step the whole team arrives, only without any collision
  time       -1 every step until the whole team has arrived
An agent within the goal tolerance gets only its goal and time terms.
Each term is multiplied by WEIGHTS[name] * SCALE.
"""

PER_AGENT = True

WEIGHTS = {
    "avoidance": 100.0,
    "formation": 80.0,
    "navigation": 20.0,
    "goal": 200.0,
    "time": 5.0,
}
SCALE = 0.01

COLLISION_PENALTY = -60.0
SAFE_DISTANCE = 2 * 0.2  # [m]
NAVIGATION_GAIN = 5.0
GOAL_BONUS = 5.0
TIME_PENALTY = -1.0  # x 0.05 -> -0.05 per agent per step; a full 300-step timeout (-15) << one collision (-60)
BIG_DISTANCE = 1.0e3  # replaces inf distances


def reward_avoidance(obs):
    d_min = np.nan_to_num(np.asarray(obs.events.min_obstacle_distance, dtype=float),
                          nan=BIG_DISTANCE, posinf=BIG_DISTANCE, neginf=0.0)
    d_min = np.clip(d_min, 0.0, BIG_DISTANCE)
    near = np.where(d_min < SAFE_DISTANCE, -np.exp(-d_min / 3.0), 0.0)
    return np.where(obs.events.collision, COLLISION_PENALTY, near)


def reward_formation(obs):
    f = np.nan_to_num(np.asarray(obs.formation.error, dtype=float), nan=0.0, posinf=1.0e3, neginf=0.0)
    f = np.clip(f, 0.0, 1.0e3)
    return -np.sqrt(f)


def reward_navigation(obs):
    progress = np.asarray(obs.previous.goal_distance, dtype=float) - np.asarray(obs.agent.goal_distance, dtype=float)
    progress = np.nan_to_num(progress, nan=0.0, posinf=0.0, neginf=0.0)
    return NAVIGATION_GAIN * np.clip(progress, -1.0, 1.0)


def reward_goal(obs):
    # paid once, on the step the whole team has arrived (that step ends the episode), never after a collision
    ok = np.asarray(obs.events.all_reached, dtype=bool) & ~np.asarray(obs.events.team_collided, dtype=bool)
    return GOAL_BONUS * ok.astype(float)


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
    arrived = np.asarray(obs.events.reached, dtype=bool)
    components = {}
    for name, term in TERMS.items():
        value = WEIGHTS[name] * SCALE * term(obs)
        if name not in ALWAYS_ACTIVE:
            value = np.where(arrived, 0.0, value)
        value = np.nan_to_num(np.asarray(value, dtype=float), nan=0.0, posinf=0.0, neginf=-60.0)
        components[name] = value
    reward = sum(components.values())
    return reward, components
