"""Reward designers: who writes the next reward file.

- `anthropic`: Claude through the Anthropic Messages API (`ANTHROPIC_API_KEY`, `FCCA_MODEL`);
- `openai`: any OpenAI-compatible chat server, e.g. a local vLLM serving Qwen2.5-72B-Instruct;
- `scripted`: offline, deterministic, non-LLM baseline editing the weights of the reward template;
- `replay`: the stored replies of an earlier run;
- `manual`: the person carries each request to a chat LLM and saves its reply as `response.md`.

`make_designer(name, **options)` builds one; `design_reward(designer, request)` runs one
design step with bounded repair attempts and never raises for API or reward errors.
"""

from fcca_mj.design.designers.base import (
    ERROR_KINDS,
    Attempt,
    AwaitingReply,
    Designer,
    DesignerError,
    DesignReply,
    DesignRequest,
    ReplayExhausted,
    StaleReply,
    design_reward,
    make_designer,
    write_attempts,
)
from fcca_mj.design.designers.codeblock import CodeBlockError, extract_python, extract_reward_source

__all__ = [
    "ERROR_KINDS", "Attempt", "AwaitingReply", "Designer", "DesignerError", "DesignReply", "DesignRequest",
    "ReplayExhausted", "StaleReply",
    "design_reward", "make_designer", "write_attempts", "CodeBlockError", "extract_python", "extract_reward_source",
]
