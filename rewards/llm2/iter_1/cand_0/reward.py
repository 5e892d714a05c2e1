"""Iteration 1: add collision/hazard safety (priority 1) and formation keeping (priority 2) to progress + goal."""

PER_AGENT = True  # each agent's reward depends only on its own rows of obs

SAFE_GAP = 1.0    # [m] surface gap below which proximity is penalised
ALERT_GAP = 1.5   # [m] surface gap below which approaching obstacles are penalised
BIG = 1.0e3

WEIGHTS = {
    "progress": 10.0,    # per metre of progress toward own goal (<= 1.25 per step)
    "goal": 30.0,        # once, when the whole team has arrived (last step)
    "collision": 50.0,   # once, when this robot collides (episode ends)
    "hazard": 2.0,       # per step inside the hazard gap
    "proximity": 1.5,    # per step, quadratic in intrusion into SAFE_GAP
    "closing": 1.0,      # per step, closing speed of nearby obstacles (normalised)
    "formation": 1.5,    # per step, times formation error f (capped at 2)
}


def obstacle_gaps(obs):
    d = np.nan_to_num(np.asarray(obs.obstacles.distance, dtype=float), nan=BIG, posinf=BIG, neginf=0.0)
    return np.where(obs.obstacles.mask, d, BIG)


def reward_progress(obs):
    dp = np.asarray(obs.previous.goal_distance, dtype=float) - np.asarray(obs.agent.goal_distance, dtype=float)
    return np.nan_to_num(dp, nan=0.0, posinf=0.0, neginf=0.0)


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


def reward_closing(obs):
    d = obstacle_gaps(obs)
    p = np.nan_to_num(np.asarray(obs.obstacles.position, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
    vo = np.nan_to_num(np.asarray(obs.obstacles.velocity, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
    va = np.nan_to_num(np.asarray(obs.agent.velocity, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
    vrel = vo - va[:, None, :]
    r = np.sqrt(np.sum(p ** 2, axis=-1)) + 1e-6
    closing = np.maximum(-np.sum(p * vrel, axis=-1) / r, 0.0)
    closing = closing / max(2.0 * float(obs.max_speed), 1e-3)
    near = np.clip((ALERT_GAP - d) / ALERT_GAP, 0.0, 1.0)
    val = np.where(obs.obstacles.mask, np.minimum(closing, 1.0) * near, 0.0)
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
    "closing": reward_closing,
    "formation": reward_formation,
}


def compute_reward(obs):
    components = {}
    for name, term in TERMS.items():
        val = WEIGHTS[name] * np.asarray(term(obs), dtype=float)
        components[name] = np.nan_to_num(val, nan=0.0, posinf=0.0, neginf=0.0)
    reward = sum(components.values())
    return reward, components
