"""Reward design: reward files, the designers that write them, and the loop that trains and selects them.

- `reward_api`: loading, validating and sandboxing a reward file; the weight template;
- `reward_isolation`: the first run of an untrusted reward file, in a child process with limits;
- `prompts`: the prompt templates (`prompts/*.md`) and the prompts of each stage;
- `designers/`: who writes the next reward (Anthropic, OpenAI-compatible, manual, replay, scripted);
- `tune`: the paper's Algorithms 1 and 2, K candidates per iteration, resumable;
- `tune_store`: where a tuning run keeps its files;
- `report`: a tuning run's Table I and figures.

May import `fcca_mj.sim`, `fcca_mj.task`, `fcca_mj.baselines`, `fcca_mj.rl` and the shared top-level
modules; nothing from `deploy`. This file imports nothing.
"""
