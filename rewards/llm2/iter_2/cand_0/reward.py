"""Iteration 2: anticipatory (time-to-closest-approach) obstacle avoidance, stronger safety, less dominant progress."""

PER_AGENT = True  # each agent's reward depends only on its own rows of obs

SAFE_GAP = 1.2      # [m] surface gap below which proximity is penalised
MISS_MARGIN = 0.8   # [m] predicted surface gap at closest approach below which a threat is penalised
HORIZON = 3.0       # [s] look-ahead horizon for predicted encounters
RADII_SUM = 0.6     # [m] robot radius + obstacle radius
BIG = 1.0e3

WEIGHTS = {
    "progress": 6.0,     # per metre of progress toward own goal (<= 0.75 per step)
    "goal": 50.0,        # once, when the whole team has arrived (last step)
    "collision": 150.0,  # once, when this robot collides (episode ends)
    "hazard": 5.0,       # per step inside the hazard gap
    "proximity": 2.0,    # per step, quadratic in intrusion into SAFE_GAP
    "threat": 2.0,       # per step, predicted near-miss within HORIZON, weighted by urgency
    "formation": 1.5,    # per step, times formation error f (capped at 2)
}


def clean(x, fill=0.0):
    return np.nan_to_num(np.asarray(x, dtype=float), nan=fill, posinf=fill, neginf=fill)


def obstacle_gaps(obs):
    d = np.nan_to_num(np.asarray(obs.obstacles.distance, dtype=float), nan=BIG, posinf=BIG, neginf=0.0)
    return np.where(obs.obstacles.mask, d, BIG)


def reward_progress(obs):
    dp = clean(obs.previous.goal_distance) - clean(obs.agent.goal_distance)
    return np.clip(dp, -1.0, 1.0)


def reward_goal(obs):
    return np.asarray(obs.events.all_reached).astype(float)


def reward_collision(obs):
    return -np.asarray(obs.events.collision).astype(float)


def reward_hazard(obs):
    return -np.asarray(obs.events.hazard).astype(float)


def reward_proximity(obs):
    d = obstacle_gaps(obs)
    span = max(SAFE_GAP - float(obs.hazard_distance), 1e-3)
    x = np.clip((SAFE_GAP - d) / span, 0.0, 1.0)
    x = np.where(obs.obstacles.mask, x, 0.0)
    return -np.minimum(np.sum(x ** 2, axis=1), 2.0)


def reward_threat(obs):
    mask = np.asarray(obs.obstacles.mask, dtype=bool)
    p = clean(obs.obstacles.position)
    vo = clean(obs.obstacles.velocity)
    va = clean(obs.agent.velocity)
    vrel = vo - va[:, None, :]                       # relative position evolves as p + vrel * t
    vv = np.sum(vrel ** 2, axis=-1)
    pv = np.sum(p * vrel, axis=-1)
    approaching = pv < 0.0
    t_star = np.clip(-pv / np.maximum(vv, 1e-6), 0.0, HORIZON)
    closest = p + vrel * t_star[..., None]
    miss_gap = np.sqrt(np.sum(closest ** 2, axis=-1)) - RADII_SUM
    deficit = np.clip((MISS_MARGIN - miss_gap) / MISS_MARGIN, 0.0, 1.0)
    urgency = 1.0 - t_star / HORIZON
    val = np.where(mask & approaching, deficit * urgency, 0.0)
    val = np.nan_to_num(val, nan=0.0, posinf=0.0, neginf=0.0)
    return -np.minimum(np.sum(val, axis=1), 2.0)


def reward_formation(obs):
    f = np.nan_to_num(np.asarray(obs.formation.error, dtype=float), nan=2.0, posinf=2.0, neginf=0.0)
    return -np.clip(f, 0.0, 2.0)


TERMS = {
    "progress": reward_progress,
    "goal": reward_goal,
    "collision": reward_collision,
    "hazard": reward_hazard,
    "proximity": reward_proximity,
    "threat": reward_threat,
    "formation": reward_formation,
}


def compute_reward(obs):
    components = {}
    for name, term in TERMS.items():
        val = WEIGHTS[name] * np.asarray(term(obs), dtype=float)
        components[name] = np.nan_to_num(val, nan=0.0, posinf=0.0, neginf=0.0)
    reward = sum(components.values())
    return reward, components
