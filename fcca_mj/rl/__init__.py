"""Learning a policy for the task: the networks, training, imitation, evaluation and comparison.

- `policy`: the shared CTDE policy (decentralized actor, centralized critic) and its deployable actor;
- `value_norm`: MAPPO's value normalization, the value head's running return statistics and the PPO
  that takes its value loss in their units;
- `policy_files`: a policy on disk (`policy.zip` and `vecnormalize.pkl`), saved and copied together;
- `callbacks`: the callbacks of a training run, one concern each;
- `train`: PPO with one policy shared by all robots, the plateau stopping rule, `load_policy`;
- `imitate`: DAgger, the shared actor learning a classic controller (`fcca_mj.baselines`);
- `evaluate`: the evaluation protocol (fixed episode seeds) and its metrics JSON;
- `compare`: several eval JSONs as the paper's Table II.

May import `fcca_mj.sim`, `fcca_mj.task`, `fcca_mj.baselines` and the shared top-level modules; nothing
from `deploy` and, from `design`, only `reward_api` (imported when `train` loads its reward file). This
file imports nothing, so `import fcca_mj.rl.compare` does not load torch.
"""
