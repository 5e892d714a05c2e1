"""Iteration 4: restore iteration 1's obstacle proximity term (best safety so far) and add a
closest-point-of-approach 'conflict' term: penalise predicted future intrusions (1.5 s horizon,
urgency-weighted) beyond current proximity, so evasion starts early for fast-closing obstacles
without false alarms for obstacles that pass wide or recede. NaN/inf-safe everywhere."""

PER_AGENT = True  # each agent's reward depends only on its own rows of obs

WEIGHTS = {
    "progress": 10.0,   # per metre of progress toward the own goal (<= 1.25 per step)
    "goal": 20.0,       # once, when the whole team has arrived
    "collision": 50.0,  # once, when the team collides (episode fails)
    "obstacle": 2.0,    # iteration-1 look-ahead proximity penalty, summed over obstacles
    "conflict": 1.5,    # predicted closest-approach intrusion beyond current proximity
    "hazard": 2.0,      # per step inside an obstacle's hazard zone
    "formation": 1.0,   # per step, formation error f (clipped)
    "teammate": 1.0,    # per step, teammate gap closer than 0.4 m
}

BIG = 100.0
MARGIN = 0.8        # [m] safety margin on the look-ahead surface gap (iteration 1)
TAU = 0.5           # [s] look-ahead for closing speed (iteration 1)
X_CAP = 1.5         # cap of the normalised intrusion per obstacle
PEN_CAP = 5.0       # cap of the summed obstacle penalty (before weight)
CPA_MARGIN = 0.6    # [m] margin on the predicted closest surface gap
T_H = 1.5           # [s] prediction horizon for closest approach
CPA_CAP = 4.0       # cap of the summed conflict penalty (before weight)
TEAM_MARGIN = 0.4   # [m] teammate gap margin
F_CAP = 2.0         # cap on formation error


def clean(x, nan=0.0, posinf=0.0, neginf=0.0):
    return np.nan_to_num(np.asarray(x, dtype=float), nan=nan, posinf=posinf, neginf=neginf)


def obstacle_geometry(obs):
    mask = np.asarray(obs.obstacles.mask).astype(bool)
    d = np.where(mask, clean(obs.obstacles.distance, nan=BIG, posinf=BIG, neginf=0.0), BIG)
    p = clean(obs.obstacles.position, nan=BIG, posinf=BIG, neginf=-BIG)
    p = np.where(mask[..., None], p, BIG)
    vo = np.where(mask[..., None], clean(obs.obstacles.velocity), 0.0)
    va = clean(obs.agent.velocity)
    rel_v = np.clip(vo - va[:, None, :], -3.0, 3.0)  # obstacle velocity relative to agent
    return mask, d, p, rel_v


def reward_progress(obs):
    prog = clean(obs.previous.goal_distance) - clean(obs.agent.goal_distance)
    return np.clip(clean(prog), -1.0, 1.0)


def reward_goal(obs):
    return np.asarray(obs.events.all_reached).astype(float)


def reward_collision(obs):
    crashed = np.logical_or(np.asarray(obs.events.collision).astype(bool),
                            np.asarray(obs.events.team_collided).astype(bool))
    return -crashed.astype(float)


def reward_obstacle(obs):
    mask, d, p, rel_v = obstacle_geometry(obs)
    norm = np.sqrt(np.sum(p * p, axis=-1))
    u = p / np.maximum(norm, 1e-6)[..., None]
    closing = np.clip(-np.sum(u * rel_v, axis=-1), 0.0, 5.0)  # > 0 when approaching
    d_eff = d - TAU * closing
    x = np.clip((MARGIN - d_eff) / MARGIN, 0.0, X_CAP)
    pen = np.where(mask, x * x, 0.0).sum(axis=-1)
    return -np.clip(clean(pen), 0.0, PEN_CAP)


def reward_conflict(obs):
    mask, d, p, rel_v = obstacle_geometry(obs)
    norm = np.sqrt(np.sum(p * p, axis=-1))
    radii = np.clip(norm - d, 0.0, 2.0)              # sum of footprint radii (centre dist - gap)
    rv = np.sum(p * rel_v, axis=-1)
    vv = np.sum(rel_v * rel_v, axis=-1)
    t_star = np.where(vv > 1e-6, -rv / np.maximum(vv, 1e-6), 0.0)
    t_star = np.clip(clean(t_star), 0.0, T_H)         # time of closest approach within horizon
    closest = p + rel_v * t_star[..., None]
    gap_cpa = np.sqrt(np.sum(closest * closest, axis=-1)) - radii
    y_cpa = np.clip((CPA_MARGIN - gap_cpa) / CPA_MARGIN, 0.0, X_CAP)
    y_now = np.clip((CPA_MARGIN - d) / CPA_MARGIN, 0.0, X_CAP)
    extra = np.clip(y_cpa * y_cpa - y_now * y_now, 0.0, None)  # danger beyond current proximity
    urgency = 1.0 - 0.5 * t_star / T_H                # sooner conflicts weigh more
    pen = np.where(mask, extra * urgency, 0.0).sum(axis=-1)
    return -np.clip(clean(pen), 0.0, CPA_CAP)


def reward_hazard(obs):
    return -np.asarray(obs.events.hazard).astype(float)


def reward_formation(obs):
    f = clean(obs.formation.error, nan=F_CAP, posinf=F_CAP, neginf=0.0)
    return -np.clip(f, 0.0, F_CAP)


def reward_teammate(obs):
    d = clean(obs.events.min_teammate_distance, nan=BIG, posinf=BIG, neginf=0.0)
    x = np.clip((TEAM_MARGIN - d) / TEAM_MARGIN, 0.0, 1.0)
    return -(x * x)


TERMS = {
    "progress": reward_progress,
    "goal": reward_goal,
    "collision": reward_collision,
    "obstacle": reward_obstacle,
    "conflict": reward_conflict,
    "hazard": reward_hazard,
    "formation": reward_formation,
    "teammate": reward_teammate,
}


def compute_reward(obs):
    components = {}
    for name, term in TERMS.items():
        val = WEIGHTS[name] * np.asarray(term(obs), dtype=float)
        components[name] = np.nan_to_num(val, nan=0.0, posinf=0.0, neginf=0.0)
    reward = sum(components.values())
    return reward, components
