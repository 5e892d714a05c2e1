"""Manual designer: the person at the keyboard carries each request to a chat LLM and its reply back.

For people whose LLM is a chat window (no API key, an air-gapped lab, a model behind a web UI).
Every request lives in one attempt directory (`step_dir(iteration, candidate) / attempt_<a>`):

- `prompt.md`: the request in readable form, exactly what an API designer would send
  (system prompt, then every message of the conversation under its role);
- `messages.json`: the messages as data (the layout `write_attempts` stores; the system prompt is
  `system.md` one level up);
- `response.md`: written by the person: the model's reply, verbatim.

`design` returns the stored `response.md` when it is there (and refuses it, `StaleReply`, when the
request it answers is no longer the one the loop sends); when it is not, it writes the
prompt files and raises `AwaitingReply`, which `design_reward` lets through and the tuning
loop turns into a run that waits (run.json state "waiting"). A resumed run asks again and
gets the saved reply, so code extraction, checking and the repair prompts are those of every
other designer. No model is called from here: whatever the reply says is what the person pasted.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

from fcca_mj.design.designers.base import AwaitingReply, DesignReply, DesignRequest, StaleReply, render_request
from fcca_mj.design.designers.codeblock import find_python

PROMPT = "prompt.md"
MESSAGES = "messages.json"
RESPONSE = "response.md"
DEFAULT_LABEL = "manual"


def render_prompt(request: DesignRequest) -> str:
    """The request as one markdown file: the system prompt, then each message under its role."""
    return render_request(request.system, request.messages)


class ManualDesigner:
    name = "manual"
    is_llm = True  # the replies come from the person's chat LLM; `model` is their label for it

    def __init__(self, step_dir: Callable[[int, int], Path], model: str | None = None):
        self.step_dir = step_dir
        self.model = model or DEFAULT_LABEL

    def attempt_dir(self, request: DesignRequest) -> Path:
        return Path(self.step_dir(int(request.iteration), int(request.candidate))) / f"attempt_{int(request.attempt)}"

    def design(self, request: DesignRequest) -> DesignReply:
        directory = self.attempt_dir(request)
        response = directory / RESPONSE
        prompt = directory / PROMPT
        if response.is_file():
            if prompt.is_file() and prompt.read_text(encoding="utf-8") != render_prompt(request):
                raise StaleReply(f"{response} answers the request in {prompt}, which differs from the one the loop "
                                 f"sends now (the prompt templates changed in between); move {directory} aside to "
                                 f"write the new request, or restore the templates the request was written with")
            text = response.read_text(encoding="utf-8")
            # stop_reason None: a pasted reply says nothing about refusals or token limits
            return DesignReply(text=text, source=find_python(text), model=self.model)
        directory.mkdir(parents=True, exist_ok=True)
        (directory.parent / "system.md").write_text(request.system, encoding="utf-8")
        (directory / MESSAGES).write_text(json.dumps(request.messages, indent=1), encoding="utf-8")
        prompt.write_text(render_prompt(request), encoding="utf-8")
        raise AwaitingReply(prompt, response)
