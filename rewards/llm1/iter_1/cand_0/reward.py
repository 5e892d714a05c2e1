"""Iteration 1: add collision avoidance (terminal + dense proximity + hazard), formation keeping, mild smoothness."""

PER_AGENT = True  # each agent's reward depends only on its own rows of obs (checked by the loader)

WEIGHTS = {
    "progress": 10.0,   # per metre of progress toward the own goal (<= 1.25 per step at full speed)
    "goal": 20.0,       # once, when the whole team has arrived (that step ends the episode)
    "collision": -60.0, # once, when this robot collides (episode ends)
    "proximity": -3.0,  # dense, per step, quadratic in intrusion into the 1.0 m safety gap (summed over obstacles)
    "hazard": -2.0,     # per step spent inside the hazard zone (gap < 0.2 m)
    "formation": -1.5,  # per step, times formation error f (clipped)
    "accel": -0.1,      # per step, times |acceleration| [m/s^2] (clipped)
}

SAFE_GAP = 1.0     # [m] surface-to-surface gap where the proximity penalty starts
F_CLIP = 2.0       # clip for the formation error
ACCEL_CLIP = 15.0  # clip for |acceleration| [m/s^2]


def finite_or(x, fill):
    return np.nan_to_num(np.asarray(x, dtype=float), nan=fill, posinf=fill, neginf=fill)


def reward_progress(obs):
    d = finite_or(obs.previous.goal_distance, 0.0) - finite_or(obs.agent.goal_distance, 0.0)
    return np.clip(d, -0.5, 0.5)


def reward_goal(obs):
    return np.asarray(obs.events.all_reached).astype(float)


def reward_collision(obs):
    return np.asarray(obs.events.collision).astype(float)


def reward_proximity(obs):
    mask = np.asarray(obs.obstacles.mask).astype(bool)
    gap = finite_or(obs.obstacles.distance, 1e6)
    gap = np.where(mask, gap, 1e6)
    intrusion = np.clip((SAFE_GAP - gap) / SAFE_GAP, 0.0, 1.0)
    pen = np.where(mask, intrusion ** 2, 0.0)
    return np.sum(pen, axis=-1)


def reward_hazard(obs):
    return np.asarray(obs.events.hazard).astype(float)


def reward_formation(obs):
    f = finite_or(obs.formation.error, F_CLIP)
    return np.clip(f, 0.0, F_CLIP)


def reward_accel(obs):
    dv = finite_or(obs.agent.velocity, 0.0) - finite_or(obs.previous.velocity, 0.0)
    dt = obs.dt if obs.dt > 0 else 0.1
    a = np.linalg.norm(dv, axis=-1) / dt
    return np.clip(a, 0.0, ACCEL_CLIP)


TERMS = {
    "progress": reward_progress,
    "goal": reward_goal,
    "collision": reward_collision,
    "proximity": reward_proximity,
    "hazard": reward_hazard,
    "formation": reward_formation,
    "accel": reward_accel,
}


def compute_reward(obs):
    components = {}
    for name, term in TERMS.items():
        val = WEIGHTS[name] * term(obs)
        components[name] = np.nan_to_num(np.asarray(val, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
    reward = sum(components.values())
    return reward, components
