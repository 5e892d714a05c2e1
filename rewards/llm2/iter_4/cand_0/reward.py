"""Iteration 4: potential-based danger shaping (no per-step 'threat tax', no termination relief),
team-wide collision penalty, light level proximity for margin; formation relaxation and
danger-gated cruise progress kept from iteration 3."""

PER_AGENT = True  # each agent's reward depends only on its own rows of obs

SAFE_GAP = 1.5        # [m] surface gap below which proximity counts as danger
MISS_MARGIN = 1.0     # [m] predicted surface gap at closest approach below which a threat counts
HORIZON = 4.0         # [s] look-ahead horizon for predicted encounters
RADII_SUM = 0.6       # [m] fallback robot radius + obstacle radius
CRUISE_FRAC = 0.8     # progress credited only up to this fraction of max speed
PROGRESS_GATE = 0.8   # forward progress scaled by (1 - PROGRESS_GATE * danger)
FORMATION_GATE = 0.5  # formation penalty scaled by (1 - FORMATION_GATE * danger)
SHAPING_CLIP = 0.7    # per-step cap on the (unweighted) danger-potential change
BIG = 1.0e3

WEIGHTS = {
    "progress": 6.0,     # per metre of progress toward own goal (<= 0.6 per step at cruise)
    "goal": 50.0,        # once, when the whole team has arrived (last step)
    "collision": 200.0,  # once, for every robot, when any robot of the team collides
    "hazard": 5.0,       # per step inside the hazard gap
    "proximity": 1.0,    # per step, light level penalty for the margin (quadratic intrusion)
    "danger": 15.0,      # potential-based: -(D_now - D_prev), D = proximity + predicted near-miss
    "formation": 1.5,    # per step, times formation error f (capped at 2), relaxed in danger
}


def clean(x, fill=0.0):
    return np.nan_to_num(np.asarray(x, dtype=float), nan=fill, posinf=fill, neginf=fill)


def scalar(x, fill):
    return float(np.nan_to_num(np.asarray(x, dtype=float), nan=fill, posinf=fill, neginf=fill))


def obstacle_mask(obs):
    return np.asarray(obs.obstacles.mask, dtype=bool)


def obstacle_gaps(obs):
    d = np.nan_to_num(np.asarray(obs.obstacles.distance, dtype=float), nan=BIG, posinf=BIG, neginf=0.0)
    return np.where(obstacle_mask(obs), d, BIG)


def norm2(v):
    return np.sqrt(np.sum(v ** 2, axis=-1))


def radii_sums(obs):
    # per-slot footprint radius sum, recovered from centre distance minus surface gap
    mask = obstacle_mask(obs)
    p = clean(obs.obstacles.position)
    d = obstacle_gaps(obs)
    r = np.clip(norm2(p) - d, 0.0, 2.0)
    ok = mask & (d < 100.0) & (r > 0.05)
    return np.where(ok, r, RADII_SUM)


def prox_from_gap(gap, mask, hz):
    span = max(SAFE_GAP - hz, 1e-3)
    x = np.clip((SAFE_GAP - gap) / span, 0.0, 1.0)
    return np.where(mask, x, 0.0)


def threat_from(p, vrel, rsum, mask):
    vv = np.sum(vrel ** 2, axis=-1)
    pv = np.sum(p * vrel, axis=-1)
    approaching = pv < 0.0
    t_star = np.clip(-pv / np.maximum(vv, 1e-6), 0.0, HORIZON)
    closest = p + vrel * t_star[..., None]
    miss_gap = norm2(closest) - rsum
    deficit = np.clip((MISS_MARGIN - miss_gap) / MISS_MARGIN, 0.0, 1.0)
    urgency = 1.0 - t_star / HORIZON
    val = np.where(mask & approaching, deficit * urgency, 0.0)
    return np.nan_to_num(val, nan=0.0, posinf=0.0, neginf=0.0)


def current_terms(obs):
    mask = obstacle_mask(obs)
    hz = scalar(obs.hazard_distance, 0.2)
    p = clean(obs.obstacles.position)
    vo = clean(obs.obstacles.velocity)
    va = clean(obs.agent.velocity)
    rsum = radii_sums(obs)
    prox = prox_from_gap(obstacle_gaps(obs), mask, hz)
    thr = threat_from(p, vo - va[:, None, :], rsum, mask)
    return prox, thr


def previous_terms(obs):
    # estimate the same obstacles' relative state one step ago (slot order does not matter)
    mask = obstacle_mask(obs)
    hz = scalar(obs.hazard_distance, 0.2)
    dt = scalar(obs.dt, 0.1)
    p = clean(obs.obstacles.position)
    vo = clean(obs.obstacles.velocity)
    va = clean(obs.agent.velocity)
    vp = clean(obs.previous.velocity)
    rsum = radii_sums(obs)
    disp = 0.5 * (va + vp) * dt
    p_prev = p - vo * dt + disp[:, None, :]
    gap_prev = np.where(mask, norm2(p_prev) - rsum, BIG)
    prox = prox_from_gap(gap_prev, mask, hz)
    thr = threat_from(p_prev, vo - vp[:, None, :], rsum, mask)
    return prox, thr


def danger_potential(prox, thr):
    a = np.minimum(np.sum(prox ** 2, axis=1), 2.0)
    b = np.minimum(np.sum(thr, axis=1), 2.0)
    return a + b


def danger_level(obs):
    prox, thr = current_terms(obs)
    m1 = np.max(thr, axis=1, initial=0.0)
    m2 = np.max(prox, axis=1, initial=0.0)
    return np.clip(np.maximum(m1, m2), 0.0, 1.0)


def reward_progress(obs):
    vmax = scalar(obs.max_speed, 1.25)
    dt = scalar(obs.dt, 0.1)
    cap = max(CRUISE_FRAC * vmax * dt, 1e-3)
    dp = clean(obs.previous.goal_distance) - clean(obs.agent.goal_distance)
    dp = np.clip(dp, -1.0, cap)
    gate = 1.0 - PROGRESS_GATE * danger_level(obs)
    return np.maximum(dp, 0.0) * gate + np.minimum(dp, 0.0)


def reward_goal(obs):
    return np.asarray(obs.events.all_reached).astype(float)


def reward_collision(obs):
    own = np.asarray(obs.events.collision, dtype=bool)
    team = np.asarray(obs.events.team_collided, dtype=bool)
    return -(own | team).astype(float)


def reward_hazard(obs):
    return -np.asarray(obs.events.hazard).astype(float)


def reward_proximity(obs):
    prox, thr = current_terms(obs)
    return -np.minimum(np.sum(prox ** 2, axis=1), 2.0)


def reward_danger(obs):
    pn, tn = current_terms(obs)
    pp, tp = previous_terms(obs)
    diff = danger_potential(pn, tn) - danger_potential(pp, tp)
    diff = np.nan_to_num(diff, nan=0.0, posinf=0.0, neginf=0.0)
    return -np.clip(diff, -SHAPING_CLIP, SHAPING_CLIP)


def reward_formation(obs):
    f = np.nan_to_num(np.asarray(obs.formation.error, dtype=float), nan=2.0, posinf=2.0, neginf=0.0)
    relax = 1.0 - FORMATION_GATE * danger_level(obs)
    return -np.clip(f, 0.0, 2.0) * relax


TERMS = {
    "progress": reward_progress,
    "goal": reward_goal,
    "collision": reward_collision,
    "hazard": reward_hazard,
    "proximity": reward_proximity,
    "danger": reward_danger,
    "formation": reward_formation,
}


def compute_reward(obs):
    components = {}
    for name, term in TERMS.items():
        val = WEIGHTS[name] * np.asarray(term(obs), dtype=float)
        components[name] = np.nan_to_num(val, nan=0.0, posinf=0.0, neginf=0.0)
    reward = sum(components.values())
    reward = np.nan_to_num(np.asarray(reward, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
    return reward, components
