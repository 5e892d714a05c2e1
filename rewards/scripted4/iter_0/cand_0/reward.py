"""Iteration 0 of the paper's Algorithm 1: "reach the destination" (progress plus a goal bonus)."""

PER_AGENT = True  # each agent's reward depends only on its own rows of obs (checked by the loader)

WEIGHTS = {
    "progress": 10.0,  # per metre of progress toward the own goal (<= 1.25 per step at full speed)
    "goal": 20.0,  # once, when the whole team has arrived (that step ends the episode)
}


def reward_progress(obs):
    return obs.previous.goal_distance - obs.agent.goal_distance


def reward_goal(obs):
    return 1.0 * obs.events.all_reached


TERMS = {
    "progress": reward_progress,
    "goal": reward_goal,
}


def compute_reward(obs):
    components = {name: WEIGHTS[name] * term(obs) for name, term in TERMS.items()}
    reward = sum(components.values())
    return reward, components
