"""Iteration 3: restore iteration 1's closing-speed obstacle term (best safety so far), widen its margin and
look-ahead moderately, collision penalty back to 50, stronger hazard penalty, NaN/inf-safe everywhere."""

PER_AGENT = True  # each agent's reward depends only on its own rows of obs

WEIGHTS = {
    "progress": 10.0,   # per metre of progress toward the own goal (<= 1.25 per step)
    "goal": 20.0,       # once, when the whole team has arrived
    "collision": 50.0,  # once, when the team collides (episode fails)
    "obstacle": 2.0,    # look-ahead proximity penalty, summed over observed obstacles (capped)
    "hazard": 2.0,      # per step inside an obstacle's hazard zone
    "formation": 1.0,   # per step, formation error f (clipped)
    "teammate": 1.0,    # per step, teammate gap closer than 0.4 m
}

BIG = 100.0
MARGIN = 1.0        # [m] safety margin on the look-ahead surface gap
TAU = 0.7           # [s] look-ahead for closing speed
X_CAP = 1.5         # cap of the normalised intrusion per obstacle
PEN_CAP = 5.0       # cap of the summed obstacle penalty (before weight)
TEAM_MARGIN = 0.4   # [m] teammate gap margin
F_CAP = 2.0         # cap on formation error


def clean(x, nan=0.0, posinf=0.0, neginf=0.0):
    return np.nan_to_num(np.asarray(x, dtype=float), nan=nan, posinf=posinf, neginf=neginf)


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
    mask = np.asarray(obs.obstacles.mask).astype(bool)
    d = np.where(mask, clean(obs.obstacles.distance, nan=BIG, posinf=BIG, neginf=0.0), BIG)
    p = np.where(mask[..., None], clean(obs.obstacles.position), 0.0)
    vo = np.where(mask[..., None], clean(obs.obstacles.velocity), 0.0)
    va = clean(obs.agent.velocity)
    rel_v = np.clip(vo - va[:, None, :], -5.0, 5.0)  # velocity of obstacle relative to agent
    norm = np.sqrt(np.sum(p * p, axis=-1))
    u = p / np.maximum(norm, 1e-6)[..., None]
    closing = np.clip(-np.sum(u * rel_v, axis=-1), 0.0, 5.0)  # > 0 when approaching
    d_eff = d - TAU * closing
    x = np.clip((MARGIN - d_eff) / MARGIN, 0.0, X_CAP)
    pen = np.where(mask, x * x, 0.0).sum(axis=-1)
    return -np.clip(clean(pen), 0.0, PEN_CAP)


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
