"""Iteration 3: anticipate moving obstacles earlier (1.5 s lookahead, 0.7 m predicted safe gap,
stronger proximity weight), hazard penalty graded by depth, and a small smoothness term that is
switched off whenever an obstacle threat is present (never competes with evasion).
Progress, goal, collision and formation terms kept from iteration 2."""

PER_AGENT = True  # each agent's reward depends only on its own rows of obs

WEIGHTS = {
    "progress": 4.0,      # per metre of progress toward the own goal (<= 0.5 per step at full speed)
    "goal": 40.0,         # once, when the whole team has arrived (that step ends the episode)
    "collision": -100.0,  # once, when this robot collides (episode ends)
    "hazard": -5.0,       # per step inside the hazard margin, times (1 + depth fraction) in [1, 2]
    "proximity": -4.0,    # dense, quadratic in the shortfall of the (predicted) gap below the safe gap
    "formation": -2.0,    # dense, per step, times the formation error f
    "smooth": -0.1,       # per m/s^2 of acceleration, only when no obstacle threat is present
}

SAFE_GAP_PRED = 0.7   # [m] predicted surface gap below which proximity is penalised
SAFE_GAP_NOW = 0.5    # [m] current surface gap below which proximity is penalised
LOOKAHEAD = 1.5       # [s] horizon for the closest-approach prediction
RADII_SUM = 0.6       # [m] robot radius + obstacle radius
F_CAP = 3.0           # cap on formation error used in the penalty
ACC_CAP = 5.0         # [m/s^2] cap on acceleration used in the smoothness penalty
FAR = 100.0           # [m] placeholder position for padding / invalid slots


def safe_dt(obs):
    dt = float(np.nan_to_num(np.asarray(obs.dt, dtype=float), nan=0.1, posinf=0.1, neginf=0.1))
    return dt if dt > 1e-6 else 0.1


def safe_hazard_distance(obs):
    hd = float(np.nan_to_num(np.asarray(obs.hazard_distance, dtype=float), nan=0.2, posinf=0.2, neginf=0.2))
    return hd if hd > 1e-6 else 0.2


def proximity_raw(obs):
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


def reward_progress(obs):
    d_now = np.nan_to_num(np.asarray(obs.agent.goal_distance, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
    d_prev = np.nan_to_num(np.asarray(obs.previous.goal_distance, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
    return np.clip(d_prev - d_now, -0.5, 0.5)


def reward_goal(obs):
    return np.asarray(obs.events.all_reached).astype(float)


def reward_collision(obs):
    return np.asarray(obs.events.collision).astype(float)


def reward_hazard(obs):
    flag = np.asarray(obs.events.hazard).astype(float)
    hd = safe_hazard_distance(obs)
    gap = np.nan_to_num(np.asarray(obs.events.min_obstacle_distance, dtype=float),
                        nan=FAR, posinf=FAR, neginf=0.0)
    depth = np.clip((hd - gap) / hd, 0.0, 1.0)
    return flag * (1.0 + depth)


def reward_proximity(obs):
    return proximity_raw(obs)


def reward_formation(obs):
    f = np.nan_to_num(np.asarray(obs.formation.error, dtype=float), nan=F_CAP, posinf=F_CAP, neginf=0.0)
    return np.clip(f, 0.0, F_CAP)


def reward_smooth(obs):
    v = np.nan_to_num(np.asarray(obs.agent.velocity, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
    v_prev = np.nan_to_num(np.asarray(obs.previous.velocity, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
    dv = v - v_prev
    acc = np.sqrt(np.sum(dv * dv, axis=-1)) / safe_dt(obs)
    acc = np.clip(np.nan_to_num(acc, nan=0.0, posinf=ACC_CAP, neginf=0.0), 0.0, ACC_CAP)
    threat = np.clip(proximity_raw(obs), 0.0, 1.0)     # any obstacle threat switches smoothing off
    hazard = np.asarray(obs.events.hazard).astype(float)
    gate = (1.0 - threat) * (1.0 - hazard)
    return acc * gate


TERMS = {
    "progress": reward_progress,
    "goal": reward_goal,
    "collision": reward_collision,
    "hazard": reward_hazard,
    "proximity": reward_proximity,
    "formation": reward_formation,
    "smooth": reward_smooth,
}


def compute_reward(obs):
    components = {}
    for name, term in TERMS.items():
        value = WEIGHTS[name] * np.asarray(term(obs), dtype=float)
        components[name] = np.nan_to_num(value, nan=0.0, posinf=0.0, neginf=0.0)
    reward = sum(components.values())
    return reward, components
