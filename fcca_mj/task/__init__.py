"""The problem itself, from scenario to metrics: what an episode is, how it is stepped and how it is scored.

The modules in the order one episode passes through them:

- `scenario`: the scenario config and the seeded sampler of an episode's starts, obstacles and goals;
- `formation`: the goal triangle, the assignment of goals to robots and the normalized-Laplacian error;
- `env`: the Gymnasium, PettingZoo and SB3 VecEnv views an agent steps (`fcca_mj/FCCA-v0`);
- `actions`: a policy's action (a box or the paper's 18 x 5 grid) as a desired world velocity;
- `fcca_task`: `FCCATask`, which cleans the actions, steps the physics (`fcca_mj.sim`), judges collisions
  and arrival, and calls the reward function;
- `observe`: what the policy sees and what a reward function receives (`RewardObs`), numpy only;
- `metrics`: the episode's metrics, their aggregation over episodes and seeds, the eval JSON;
- `metric_schema`: the one list of those metrics, with titles, formats and which table shows them.

May import `fcca_mj.sim` and the shared top-level modules; nothing from `baselines`, `rl`, `design` or
`deploy`, with one exception: `FCCAEnv.render` draws with `fcca_mj.deploy.render`, imported only when a
frame is asked for. This file imports nothing: the robot runner uses `formation` and `observe` where only
numpy is installed (tests/test_layout.py checks the layering).
"""
