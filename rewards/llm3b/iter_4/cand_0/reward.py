"""Iteration 4: revert to the best version (iteration 2). The iteration-3 smoothness term penalised
early evasive manoeuvres (it was only gated off once a threat was predicted), which led to late, harsh
dodges: more collisions, more hazard entries and even higher acceleration. The widened proximity window
(1.5 s / 0.7 m) also diluted the threat signal. Restored the 1.2 s / 0.6 m proximity, flat hazard -4,
no smoothness term; kept the input guards of iteration 3 so every value stays finite."""

PER_AGENT = True  # each agent's reward depends only on its own rows of obs

WEIGHTS = {
    "progress": 4.0,      # per metre of progress toward the own goal (<= 0.5 per step at full speed)
    "goal": 40.0,         # once, when the whole team has arrived (that step ends the episode)
    "collision": -100.0,  # once, when this robot collides (episode ends)
    "hazard": -4.0,       # per step inside the 0.2 m hazard margin of an obstacle
    "proximity": -3.0,    # dense, quadratic in the shortfall of the (predicted) gap below the safe gap
    "formation": -2.0,    # dense, per step, times the formation error f
}

SAFE_GAP_PRED = 0.6   # [m] predicted surface gap below which proximity is penalised
SAFE_GAP_NOW = 0.5    # [m] current surface gap below which proximity is penalised
LOOKAHEAD = 1.2       # [s] horizon for the closest-approach prediction
RADII_SUM = 0.6       # [m] robot radius + obstacle radius
F_CAP = 3.0           # cap on formation error used in the penalty
FAR = 100.0           # [m] placeholder position for padding / invalid slots


def reward_progress(obs):
    d_now = np.nan_to_num(np.asarray(obs.agent.goal_distance, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
    d_prev = np.nan_to_num(np.asarray(obs.previous.goal_distance, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
    return np.clip(d_prev - d_now, -0.5, 0.5)


def reward_goal(obs):
    return np.asarray(obs.events.all_reached).astype(float)


def reward_collision(obs):
    return np.asarray(obs.events.collision).astype(float)


def reward_hazard(obs):
    return np.asarray(obs.events.hazard).astype(float)


def reward_proximity(obs):
    mask = np.asarray(obs.obstacles.mask).astype(bool)                                   # (N, K)
    pos = np.nan_to_num(np.asarray(obs.obstacles.position, dtype=float), nan=FAR, posinf=FAR, neginf=-FAR)
    vel_o = np.nan_to_num(np.asarray(obs.obstacles.velocity, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
    vel_r = np.nan_to_num(np.asarray(obs.agent.velocity, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
    pos = np.where(mask[..., None], pos, FAR)
    vel_o = np.where(mask[..., None], vel_o, 0.0)

    # closest approach under constant velocities within the lookahead horizon
    rel_v = vel_o - vel_r[:, None, :]                      # obstacle velocity relative to robot
    v2 = np.sum(rel_v * rel_v, axis=-1) + 1e-6
    t_star = np.clip(-np.sum(pos * rel_v, axis=-1) / v2, 0.0, LOOKAHEAD)
    closest = pos + rel_v * t_star[..., None]
    pred_gap = np.sqrt(np.sum(closest * closest, axis=-1)) - RADII_SUM
    pred_short = np.clip((SAFE_GAP_PRED - pred_gap) / SAFE_GAP_PRED, 0.0, 1.0)
    urgency = 1.0 - 0.5 * (t_star / LOOKAHEAD)             # imminent threats weigh up to 2x more
    pred_pen = urgency * pred_short * pred_short

    # current gap
    cur_gap = np.nan_to_num(np.asarray(obs.obstacles.distance, dtype=float), nan=FAR, posinf=FAR, neginf=0.0)
    cur_short = np.clip((SAFE_GAP_NOW - cur_gap) / SAFE_GAP_NOW, 0.0, 1.0)
    cur_pen = cur_short * cur_short

    pen = np.where(mask, np.maximum(pred_pen, cur_pen), 0.0)
    pen = np.nan_to_num(pen, nan=0.0, posinf=0.0, neginf=0.0)
    return np.clip(np.sum(pen, axis=-1), 0.0, 3.0)


def reward_formation(obs):
    f = np.nan_to_num(np.asarray(obs.formation.error, dtype=float), nan=F_CAP, posinf=F_CAP, neginf=0.0)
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
