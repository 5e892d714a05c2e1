"""Iteration 1: add collision/hazard/proximity safety terms and a formation term; rebalance progress and goal."""

PER_AGENT = True  # each agent's reward depends only on its own rows of obs

WEIGHTS = {
    "progress": 6.0,     # per metre of progress toward the own goal (<= 0.75 per step at full speed)
    "goal": 30.0,        # once, when the whole team has arrived (that step ends the episode)
    "collision": -50.0,  # once, when this robot collides (episode ends)
    "hazard": -2.0,      # per step inside the 0.2 m hazard margin of an obstacle
    "proximity": -2.0,   # dense, quadratic in the shortfall of the predicted gap below SAFE_GAP
    "formation": -2.0,   # dense, per step, times the formation error f
}

SAFE_GAP = 0.7       # [m] surface-to-surface gap below which proximity is penalised
LOOKAHEAD = 0.5      # [s] horizon for the closest-approach prediction
RADII_SUM = 0.6      # [m] robot radius + obstacle radius
F_CAP = 3.0          # cap on formation error used in the penalty


def reward_progress(obs):
    d_now = np.nan_to_num(obs.agent.goal_distance, nan=0.0, posinf=0.0, neginf=0.0)
    d_prev = np.nan_to_num(obs.previous.goal_distance, nan=0.0, posinf=0.0, neginf=0.0)
    return np.clip(d_prev - d_now, -0.5, 0.5)


def reward_goal(obs):
    return obs.events.all_reached.astype(float)


def reward_collision(obs):
    return obs.events.collision.astype(float)


def reward_hazard(obs):
    return obs.events.hazard.astype(float)


def reward_proximity(obs):
    mask = obs.obstacles.mask.astype(bool)                       # (N, K)
    pos = np.nan_to_num(obs.obstacles.position, nan=100.0, posinf=100.0, neginf=-100.0)  # (N, K, 2)
    vel_o = np.nan_to_num(obs.obstacles.velocity, nan=0.0, posinf=0.0, neginf=0.0)       # (N, K, 2)
    vel_r = np.nan_to_num(obs.agent.velocity, nan=0.0, posinf=0.0, neginf=0.0)           # (N, 2)
    pos = np.where(mask[..., None], pos, 100.0)
    vel_o = np.where(mask[..., None], vel_o, 0.0)

    rel_v = vel_o - vel_r[:, None, :]                            # obstacle velocity relative to robot
    v2 = np.sum(rel_v * rel_v, axis=-1) + 1e-6
    t_star = np.clip(-np.sum(pos * rel_v, axis=-1) / v2, 0.0, LOOKAHEAD)
    closest = pos + rel_v * t_star[..., None]
    pred_gap = np.sqrt(np.sum(closest * closest, axis=-1)) - RADII_SUM

    cur_gap = np.nan_to_num(obs.obstacles.distance, nan=100.0, posinf=100.0, neginf=0.0)
    gap = np.minimum(cur_gap, pred_gap)
    shortfall = np.clip((SAFE_GAP - gap) / SAFE_GAP, 0.0, 1.0)
    pen = np.where(mask, shortfall * shortfall, 0.0)
    return np.sum(pen, axis=-1)


def reward_formation(obs):
    f = np.nan_to_num(obs.formation.error, nan=F_CAP, posinf=F_CAP, neginf=0.0)
    return np.clip(f, 0.0, F_CAP)


TERMS = {
    "progress": reward_progress,
    "goal": reward_goal,
    "collision": reward_collision,
    "hazard": reward_hazard,
    "proximity": reward_proximity,
    "formation": reward_formation,
}


def compute_reward(obs):
    components = {}
    for name, term in TERMS.items():
        value = WEIGHTS[name] * np.asarray(term(obs), dtype=float)
        components[name] = np.nan_to_num(value, nan=0.0, posinf=0.0, neginf=0.0)
    reward = sum(components.values())
    return reward, components
