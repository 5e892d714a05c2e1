"""Iteration 2: anticipatory collision avoidance.

Terms (per agent, before weighting):
  collision  -60 on the step this robot collides                                        (as before, now also after arrival)
  proximity  -clip((0.6 - d_min)/0.6, 0, 1) - 0.5 * hazard                               (wider, graded; replaces the flat exp term)
  predicted  -max over real, approaching obstacles of
               clip((0.5 - gap_at_closest_approach)/0.5, 0, 1) * exp(-t_closest / 1 s),
               with t_closest limited to a 2 s horizon (new: look-ahead using obstacle velocities)
  formation  -sqrt(f)                                                                    (unchanged)
  navigation 5 x (previous distance to goal - distance to goal)                          (unchanged)
  goal       +5 on the single step the whole team arrives, only without any collision    (unchanged)
  time       -1 every step until the whole team has arrived                              (unchanged)
Collision, proximity, predicted, goal and time stay active for an agent that has arrived
(a robot waiting at the goal must still dodge obstacles); formation and navigation are zeroed there.
Each term is multiplied by WEIGHTS[name] * SCALE.
"""

PER_AGENT = True

WEIGHTS = {
    "collision": 100.0,
    "proximity": 100.0,
    "predicted": 100.0,
    "formation": 60.0,
    "navigation": 25.0,
    "goal": 200.0,
    "time": 10.0,
}
SCALE = 0.01

COLLISION_PENALTY = -60.0
PROXIMITY_RANGE = 0.6  # [m] surface gap where the graded proximity penalty starts
HAZARD_EXTRA = 0.5  # extra penalty while inside the hazard zone
RADII_SUM = 0.6  # robot radius 0.3 m + obstacle radius 0.3 m
PRED_MARGIN = 0.5  # [m] predicted surface gap below which a future near miss is penalised
PRED_HORIZON = 2.0  # [s] look-ahead horizon
PRED_TAU = 1.0  # [s] urgency decay: sooner close approaches weigh more
NAVIGATION_GAIN = 5.0
GOAL_BONUS = 5.0
TIME_PENALTY = -1.0
BIG_DISTANCE = 1.0e3  # replaces inf / nan distances and positions


def reward_collision(obs):
    return np.where(np.asarray(obs.events.collision, dtype=bool), COLLISION_PENALTY, 0.0)


def reward_proximity(obs):
    d_min = np.nan_to_num(obs.events.min_obstacle_distance, nan=BIG_DISTANCE, posinf=BIG_DISTANCE, neginf=0.0)
    d_min = np.clip(d_min, 0.0, BIG_DISTANCE)
    ramp = np.clip((PROXIMITY_RANGE - d_min) / PROXIMITY_RANGE, 0.0, 1.0)
    hazard = np.asarray(obs.events.hazard, dtype=float)
    return -ramp - HAZARD_EXTRA * hazard


def reward_predicted(obs):
    pos = np.nan_to_num(np.asarray(obs.obstacles.position, dtype=float),
                        nan=BIG_DISTANCE, posinf=BIG_DISTANCE, neginf=-BIG_DISTANCE)
    pos = np.clip(pos, -BIG_DISTANCE, BIG_DISTANCE)
    vel_o = np.nan_to_num(np.asarray(obs.obstacles.velocity, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
    vel_a = np.nan_to_num(np.asarray(obs.agent.velocity, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
    vel_o = np.clip(vel_o, -10.0, 10.0)
    vel_a = np.clip(vel_a, -10.0, 10.0)
    mask = np.asarray(obs.obstacles.mask, dtype=bool)
    n = vel_a.shape[0]
    if pos.ndim != 3 or pos.shape[1] == 0:
        return np.zeros(n)
    v_rel = vel_o - vel_a[:, None, :]  # obstacle velocity relative to the robot
    pv = np.sum(pos * v_rel, axis=-1)
    vv = np.sum(v_rel * v_rel, axis=-1)
    t_ca = np.clip(-pv / np.maximum(vv, 1.0e-6), 0.0, PRED_HORIZON)
    closest = pos + v_rel * t_ca[..., None]
    gap = np.sqrt(np.sum(closest * closest, axis=-1)) - RADII_SUM
    risk = np.clip((PRED_MARGIN - gap) / PRED_MARGIN, 0.0, 1.0) * np.exp(-t_ca / PRED_TAU)
    approaching = pv < 0.0
    risk = np.where(mask & approaching, risk, 0.0)
    risk = np.nan_to_num(risk, nan=0.0, posinf=1.0, neginf=0.0)
    return -np.max(risk, axis=1, initial=0.0)


def reward_formation(obs):
    f = np.nan_to_num(obs.formation.error, nan=0.0, posinf=1.0e3, neginf=0.0)
    return -np.sqrt(np.clip(f, 0.0, 1.0e3))


def reward_navigation(obs):
    progress = obs.previous.goal_distance - obs.agent.goal_distance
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
    "predicted": reward_predicted,
    "formation": reward_formation,
    "navigation": reward_navigation,
    "goal": reward_goal,
    "time": reward_time,
}

ALWAYS_ACTIVE = ("collision", "proximity", "predicted", "goal", "time")


def compute_reward(obs):
    arrived = np.asarray(obs.events.reached, dtype=bool)
    components = {}
    for name, term in TERMS.items():
        value = WEIGHTS[name] * SCALE * np.asarray(term(obs), dtype=float)
        if name not in ALWAYS_ACTIVE:
            value = np.where(arrived, 0.0, value)
        value = np.nan_to_num(value, nan=0.0, posinf=0.0, neginf=COLLISION_PENALTY)
        components[name] = np.asarray(value, dtype=float)
    reward = sum(components.values())
    return reward, components
