"""Iteration 2: anticipatory, always-active collision avoidance.

Terms (per agent, before weighting; each multiplied by WEIGHTS[name] * SCALE):
  collision  -60 on a collision (obstacle, teammate or wall), also for agents already at the goal
  proximity  -(R - gap) / R for the nearest obstacle gap below R = 0.8 m (linear, dense gradient), also at the goal
  approach   -danger of the predicted closest approach within 1.5 s (relative velocity), also at the goal
  formation  -sqrt(f)                                                   (unchanged)
  navigation 5 x (previous distance to goal - distance to goal)         (unchanged)
  goal       +5 on the single step the whole team arrives, only without any collision (unchanged)
  time       -1 every step until the whole team has arrived             (unchanged)
Navigation and formation are zeroed for an agent within the goal tolerance; safety, goal and time are not.
"""

PER_AGENT = True

WEIGHTS = {
    "collision": 100.0,
    "proximity": 120.0,
    "approach": 50.0,
    "formation": 60.0,
    "navigation": 25.0,
    "goal": 200.0,
    "time": 10.0,
}
SCALE = 0.01

COLLISION_PENALTY = -60.0
PROXIMITY_RANGE = 0.8  # [m] surface gap where the proximity penalty starts
RADIUS_SUM = 0.6  # robot 0.3 m + obstacle 0.3 m
APPROACH_HORIZON = 1.5  # [s] look-ahead for the closest approach
APPROACH_MARGIN = 0.5  # [m] predicted gap below which the approach penalty starts
APPROACH_SPAN = 0.8  # [m] predicted gap drop from the margin to the full penalty
NAVIGATION_GAIN = 5.0
GOAL_BONUS = 5.0
TIME_PENALTY = -1.0
BIG_DISTANCE = 1.0e3  # replaces inf distances
MAX_VEL = 10.0


def obstacle_arrays(obs):
    mask = np.asarray(obs.obstacles.mask, dtype=bool)
    pos = np.asarray(obs.obstacles.position, dtype=float)
    pos = np.nan_to_num(pos, nan=BIG_DISTANCE, posinf=BIG_DISTANCE, neginf=-BIG_DISTANCE)
    pos = np.clip(pos, -BIG_DISTANCE, BIG_DISTANCE)
    vel = np.asarray(obs.obstacles.velocity, dtype=float)
    vel = np.clip(np.nan_to_num(vel, nan=0.0, posinf=0.0, neginf=0.0), -MAX_VEL, MAX_VEL)
    gap = np.asarray(obs.obstacles.distance, dtype=float)
    gap = np.clip(np.nan_to_num(gap, nan=BIG_DISTANCE, posinf=BIG_DISTANCE, neginf=0.0), 0.0, BIG_DISTANCE)
    return mask, pos, vel, gap


def reward_collision(obs):
    return np.where(np.asarray(obs.events.collision, dtype=bool), COLLISION_PENALTY, 0.0)


def reward_proximity(obs):
    mask, pos, vel, gap = obstacle_arrays(obs)
    pen_slots = np.clip((PROXIMITY_RANGE - gap) / PROXIMITY_RANGE, 0.0, 1.0)
    pen_slots = np.where(mask, pen_slots, 0.0)
    pen_slots_max = np.max(pen_slots, axis=1, initial=0.0)
    d_min = np.asarray(obs.events.min_obstacle_distance, dtype=float)
    d_min = np.clip(np.nan_to_num(d_min, nan=BIG_DISTANCE, posinf=BIG_DISTANCE, neginf=0.0), 0.0, BIG_DISTANCE)
    pen_min = np.clip((PROXIMITY_RANGE - d_min) / PROXIMITY_RANGE, 0.0, 1.0)
    return -np.maximum(pen_slots_max, pen_min)


def reward_approach(obs):
    mask, pos, vel, gap = obstacle_arrays(obs)
    va = np.asarray(obs.agent.velocity, dtype=float)
    va = np.clip(np.nan_to_num(va, nan=0.0, posinf=0.0, neginf=0.0), -MAX_VEL, MAX_VEL)
    vr = vel - va[:, None, :]  # obstacle velocity relative to the agent
    vr2 = np.sum(vr * vr, axis=-1)
    pv = np.sum(pos * vr, axis=-1)
    t_star = np.clip(-pv / np.maximum(vr2, 1.0e-6), 0.0, APPROACH_HORIZON)
    closest = pos + vr * t_star[..., None]
    gap_pred = np.sqrt(np.sum(closest * closest, axis=-1)) - RADIUS_SUM
    danger = np.clip((APPROACH_MARGIN - gap_pred) / APPROACH_SPAN, 0.0, 1.0)
    urgency = 1.0 - 0.5 * t_star / APPROACH_HORIZON
    value = np.where(mask, danger * urgency, 0.0)
    return -np.max(value, axis=1, initial=0.0)


def reward_formation(obs):
    f = np.nan_to_num(np.asarray(obs.formation.error, dtype=float), nan=0.0, posinf=1.0e3, neginf=0.0)
    return -np.sqrt(np.clip(f, 0.0, 1.0e3))


def reward_navigation(obs):
    progress = np.asarray(obs.previous.goal_distance, dtype=float) - np.asarray(obs.agent.goal_distance, dtype=float)
    progress = np.nan_to_num(progress, nan=0.0, posinf=0.0, neginf=0.0)
    return NAVIGATION_GAIN * np.clip(progress, -1.0, 1.0)


def reward_goal(obs):
    done = np.asarray(obs.events.all_reached, dtype=bool) & ~np.asarray(obs.events.team_collided, dtype=bool)
    return GOAL_BONUS * done.astype(float)


def reward_time(obs):
    return np.where(np.asarray(obs.events.all_reached, dtype=bool), 0.0, TIME_PENALTY)


TERMS = {
    "collision": reward_collision,
    "proximity": reward_proximity,
    "approach": reward_approach,
    "formation": reward_formation,
    "navigation": reward_navigation,
    "goal": reward_goal,
    "time": reward_time,
}

ALWAYS_ACTIVE = ("collision", "proximity", "approach", "goal", "time")  # not zeroed once an agent has arrived


def compute_reward(obs):
    arrived = np.asarray(obs.events.reached, dtype=bool)
    components = {}
    for name, term in TERMS.items():
        value = WEIGHTS[name] * SCALE * np.asarray(term(obs), dtype=float)
        if name not in ALWAYS_ACTIVE:
            value = np.where(arrived, 0.0, value)
        value = np.nan_to_num(value, nan=0.0, posinf=0.0, neginf=0.0)
        components[name] = np.asarray(value, dtype=float)
    reward = sum(components.values())
    return reward, components
