"""rewards/progress_tight with a three times heavier collision penalty (ours; see README.md).

Terms (per agent), each scaled by WEIGHTS[name] and logged as reward/<name>:
  progress   metres of progress toward the own goal in this step (the only steady positive term)
  goal       +1 on the step the whole team has arrived (that step ends the episode), never after a collision
  collision  -1 when this robot touches an obstacle, a teammate or the arena boundary (the episode ends)
  formation  -min(f, 1), the team's formation error, bounded
  clearance  -(1 - gap / REACH) while the nearest obstacle's surface is closer than REACH, bounded
Every per-step penalty is bounded and small next to the progress a robot can make in a step, so ending
an episode early by crashing never pays (the loophole that sank the dense-penalty rewards).
"""

PER_AGENT = True  # each agent's reward depends only on its own rows of obs (checked by the loader)

WEIGHTS = {
    "progress": 2.0,
    "goal": 20.0,
    "collision": 60.0,  # three times rewards/progress_tight: its fine-tuned policy still crashed in ~7 % of episodes
    "formation": 2.0,  # ten times rewards/progress: f is what fine-tuning let drift
    "clearance": 0.2,
}
REACH = 0.5  # [m] footprint gap inside which the nearest obstacle counts as close


def reward_progress(obs):
    return obs.previous.goal_distance - obs.agent.goal_distance


def reward_goal(obs):
    return 1.0 * (obs.events.all_reached & ~obs.events.team_collided)


def reward_collision(obs):
    return -1.0 * obs.events.collision


def reward_formation(obs):
    return -np.minimum(obs.formation.error, 1.0)


def reward_clearance(obs):
    return -np.clip(1.0 - obs.events.min_obstacle_distance / REACH, 0.0, 1.0)


TERMS = {
    "progress": reward_progress,
    "goal": reward_goal,
    "collision": reward_collision,
    "formation": reward_formation,
    "clearance": reward_clearance,
}


def compute_reward(obs):
    components = {name: WEIGHTS[name] * term(obs) for name, term in TERMS.items()}
    return sum(components.values()), components
