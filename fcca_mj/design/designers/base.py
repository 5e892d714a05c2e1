"""The designer interface and one design step with bounded repair attempts.

A designer turns a `DesignRequest` (chat history, system prompt, latest metrics,
history of earlier iterations) into a `DesignReply` (raw text + the code of its
python block). `design_reward` runs one design step: ask, extract the code, check
it with `ast`, compile it with `fcca_mj.design.reward_api.compile_reward` (validation +
sample runs), and on failure feed the error back with `prompts/execution_error.md`
and ask again, at most `max_attempts` times. It never raises for an API failure,
a refusal or a bad reward: every try is an `Attempt` with its error, and the
result is the first valid reward or None, so the tuning loop keeps its best version.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import math
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Protocol, runtime_checkable

from fcca_mj.design.designers.codeblock import CodeBlockError, extract_python, check_python

STAGES = ("initial", "feedback", "execution_error")

# Attempt.kind values
OK = "ok"
ERROR_KINDS = {
    "config": "the designer is misconfigured or the request is unusable (e.g. a bad chat history)",
    "api": "the API call failed after the client's retries (HTTP error, connection)",
    "timeout": "no reply within the client timeout (after retries)",
    "refusal": "the model refused to write the reward",
    "truncated": "the reply was cut off at the token limit",
    "no_code": "the reply has no fenced python block",
    "unclosed": "the python block is not closed",
    "ambiguous": "several python blocks, not exactly one defines compute_reward",
    "syntax": "the code does not parse",
    "no_function": "the code defines no compute_reward(obs)",
    "rejected": "the reward checker refused the code (rule and line in the message)",
    "non_finite": "the reward returned NaN or inf on sample observations",
    "runtime": "the reward raised while compiling or on sample observations",
    "time_limit": "the reward ran longer than the time limit on sample observations",
}
# RewardRejected.rule -> Attempt.kind (other rules: "rejected")
_RULE_KINDS = {"runtime-error": "runtime", "non-finite": "non_finite", "time-limit": "time_limit"}
API_KINDS = frozenset({"api", "timeout", "config"})  # no reply came


class DesignerError(RuntimeError):
    """A designer that cannot be built or cannot get a reply. `kind`: config | api | timeout."""

    def __init__(self, message: str, kind: str = "api"):
        super().__init__(message)
        self.kind = kind


class ReplayExhausted(DesignerError):
    """A replay designer has no stored reply left for a request. Not swallowed by `design_reward`."""

    def __init__(self, message: str):
        super().__init__(message, kind="config")


class StaleReply(ReplayExhausted):
    """A saved manual reply answers a request that has changed since it was written (the prompt templates
    changed in between): using it would store a prompt the model never saw. Not swallowed either."""


class AwaitingReply(DesignerError):
    """The manual designer wrote a request and has no reply to it yet. Not swallowed by `design_reward`:
    the tuning loop records the run as waiting, and `--resume` asks again once `response` exists."""

    def __init__(self, prompt: Path, response: Path):
        super().__init__(f"waiting for the reply to {prompt}: save it as {response}", kind="config")
        self.prompt, self.response = Path(prompt), Path(response)


@dataclass
class DesignRequest:
    stage: str  # "initial" | "feedback" | "execution_error"
    iteration: int
    messages: list[dict]  # chat history [{"role": "user"|"assistant", "content": str}]; system prompt separate
    system: str
    metrics: dict | None = None  # latest eval metrics (for the scripted designer)
    history: list[dict] = field(default_factory=list)  # earlier iterations: {"iteration", "metrics", "weights"?, ...}
    previous_source: str | None = None  # the current reward file (the one that produced `metrics`)
    error: str | None = None  # the execution error being fed back (stage "execution_error")
    candidate: int = 0  # candidate index j of K in this iteration (scripted: perturbation; replay: which reply)
    attempt: int = 0  # repair attempt within design_reward (0 = first ask)

    def __post_init__(self):
        if self.stage not in STAGES:
            raise ValueError(f"DesignRequest.stage must be one of {STAGES}, not {self.stage!r}")

    @classmethod
    def initial(cls, *, scenario=None, candidate: int = 0, reach_and_stay: bool = False,
                targets: dict | None = None) -> "DesignRequest":
        """Algorithm 1, first ask: system prompt + `initial.md` (task, observation classes, output format).

        reach_and_stay: training episodes go on after the team has arrived (the prompt says so).
        targets: metric -> the level at which its requirement counts as met (the task states them)."""
        from fcca_mj.design.prompts import initial_prompt, system_prompt

        return cls(stage="initial", iteration=0, system=system_prompt(), candidate=candidate,
                   messages=[{"role": "user", "content": initial_prompt(scenario, reach_and_stay, targets)}])

    @classmethod
    def feedback(cls, *, iteration: int, metrics: dict | None, history: list[dict], previous_source: str,
                 components: dict | None = None, evaluation: str | None = None, scenario=None, candidate: int = 0,
                 conversation: list[dict] | None = None, reach_and_stay: bool = False,
                 best: tuple[int, str] | None = None, targets: dict | None = None) -> "DesignRequest":
        """Algorithm 2: `feedback.md` with the metrics, component statistics, ALL earlier iterations and the
        requirements restated; `best` = (iteration, code) of a better earlier version, shown beside the current;
        `targets` as for `initial`, also marked met or not in the metrics table.
        By default a fresh conversation (the prompt restates everything, which keeps it bounded); pass
        `conversation` (ending with an assistant message) to continue an earlier chat."""
        from fcca_mj.design.prompts import feedback_prompt, system_prompt

        content = feedback_prompt(iteration=iteration, metrics=metrics, components=components, history=history,
                                  reward_source=previous_source, evaluation=evaluation, scenario=scenario,
                                  reach_and_stay=reach_and_stay, best=best, targets=targets)
        messages = [dict(m) for m in (conversation or [])] + [{"role": "user", "content": content}]
        return cls(stage="feedback", iteration=iteration, system=system_prompt(), messages=messages,
                   metrics=dict(metrics) if metrics else None, history=[dict(h) for h in history],
                   previous_source=previous_source, candidate=candidate)


@dataclass
class DesignReply:
    text: str  # raw reply
    source: str | None  # code of the fenced python block, None if none
    model: str
    usage: dict | None = None  # token counts as the API reports them
    stop_reason: str | None = None  # "end_turn"/"stop", "max_tokens"/"length", "refusal", ...


@runtime_checkable
class Designer(Protocol):
    name: str
    is_llm: bool  # False for the scripted baseline and replay (no model is called)
    model: str

    def design(self, request: DesignRequest) -> DesignReply: ...


@dataclass
class Attempt:
    index: int
    stage: str
    messages: list[dict]  # exactly what was sent (system prompt separate)
    reply_text: str | None  # None when no reply came (API error, timeout)
    source: str | None  # extracted code, None if none
    kind: str  # "ok" or one of ERROR_KINDS
    error: str | None  # the message fed back (or recorded, for API errors)
    rule: str | None = None  # RewardRejected.rule
    line: int | None = None  # the offending line of the reward file, when known
    model: str | None = None
    usage: dict | None = None
    stop_reason: str | None = None
    elapsed_s: float = 0.0

    @property
    def ok(self) -> bool:
        return self.kind == OK

    @property
    def prompt(self) -> str:
        """The last user message of the request (the prompt of this attempt)."""
        users = [m["content"] for m in self.messages if m.get("role") == "user"]
        return users[-1] if users else ""

    def summary(self) -> dict:
        return {"index": self.index, "stage": self.stage, "kind": self.kind, "error": self.error, "rule": self.rule,
                "line": self.line, "model": self.model, "usage": self.usage, "stop_reason": self.stop_reason,
                "elapsed_s": round(self.elapsed_s, 3)}


_REFUSAL_STOPS = frozenset({"refusal", "content_filter"})
_TRUNCATED_STOPS = frozenset({"max_tokens", "length"})


def _format_exception(err: BaseException, filename: str) -> tuple[str, int | None]:
    """Message + line for an unexpected exception: the frames inside the reward file and the error itself."""
    frames = [f for f in traceback.extract_tb(err.__traceback__) if f.filename == filename]
    line = frames[-1].lineno if frames else None
    tb = "".join(traceback.format_list(frames)) if frames else ""
    head = "Traceback (reward file frames only):\n" if frames else ""
    return f"{head}{tb}{type(err).__name__}: {err}".strip(), line


def _check_reply(reply: DesignReply, compile_fn, filename: str, compile_kwargs: dict):
    """-> (reward_fn | None, kind, error, rule, line, source)."""
    try:
        source = extract_python(reply.text)
    except CodeBlockError as err:
        if reply.stop_reason in _REFUSAL_STOPS:
            snippet = " ".join(reply.text.split())[:300] or "(empty reply)"
            return None, "refusal", (f"the reply declined to write the reward function (stop reason "
                                     f"{reply.stop_reason!r}): \"{snippet}\". The task is a reward function for "
                                     "training simulated robots in a physics simulator."), None, None, reply.source
        if reply.stop_reason in _TRUNCATED_STOPS:
            return None, "truncated", (f"the reply was cut off at the token limit (stop reason "
                                       f"{reply.stop_reason!r}) before the code was complete: write a shorter "
                                       "reward file and less explanation"), None, err.line, reply.source
        return None, err.kind, str(err), None, err.line, None
    try:
        check_python(source, filename)
    except CodeBlockError as err:
        return None, err.kind, str(err), None, err.line, source
    try:
        fn = compile_fn(source, filename, **compile_kwargs)
    except Exception as err:  # RewardRejected or anything the checker did not foresee
        from fcca_mj.design.reward_api import RewardRejected

        if isinstance(err, RewardRejected):
            rule = getattr(err, "rule", None)
            return None, _RULE_KINDS.get(rule, "rejected"), str(err), rule, getattr(err, "line", None), source
        message, line = _format_exception(err, filename)
        return None, "runtime", message, None, line, source
    return fn, OK, None, None, None, source


def design_reward(designer: Designer, request: DesignRequest, max_attempts: int = 3, *,
                  compile_fn: Callable | None = None, filename: str = "reward.py",
                  compile_kwargs: dict | None = None,
                  on_attempt: Callable[[Attempt], None] | None = None):
    """One design step with bounded repair: -> (RewardFunction | None, list[Attempt]).

    On a bad reply (no code, syntax, refused by the checker, NaN, runtime error,
    refusal, cut off) the reply and `prompts/execution_error.md` with the error are
    appended to the messages and the designer is asked again. On an API failure or
    timeout (after the SDK's own retries) there is no reply to correct: the same
    messages are sent again. Only `ReplayExhausted` (a reproduction cannot go
    on without its stored replies) and `AwaitingReply` (the manual designer has
    no reply yet) propagate; everything else is recorded.
    `on_attempt` is called after every attempt (e.g. to store it at once).
    """
    from fcca_mj.design.prompts import execution_error_prompt

    if max_attempts < 1:
        raise ValueError("max_attempts must be >= 1")
    if compile_fn is None:
        from fcca_mj.design.reward_api import compile_reward as compile_fn
    compile_kwargs = dict(compile_kwargs or {})
    messages = [dict(m) for m in request.messages]
    stage, error = request.stage, request.error
    attempts: list[Attempt] = []
    for index in range(max_attempts):
        req = dataclasses.replace(request, messages=[dict(m) for m in messages], stage=stage, error=error,
                                  attempt=index)
        t0 = time.monotonic()
        reply, fn = None, None
        try:
            reply = designer.design(req)
        except (ReplayExhausted, AwaitingReply):
            raise
        except Exception as err:  # API failure after retries, timeout, or a designer bug: never fatal here
            if isinstance(err, DesignerError):
                kind, msg = (err.kind if err.kind in ERROR_KINDS else "api"), str(err)
            else:
                kind, msg = "api", f"{designer.name} designer failed: {type(err).__name__}: {err}"
            attempt = Attempt(index, stage, req.messages, None, None, kind, msg,
                              model=getattr(designer, "model", None), elapsed_s=time.monotonic() - t0)
        else:
            fn, kind, msg, rule, line, source = _check_reply(reply, compile_fn, filename, compile_kwargs)
            attempt = Attempt(index, stage, req.messages, reply.text, source, kind, msg, rule=rule, line=line,
                              model=reply.model, usage=reply.usage, stop_reason=reply.stop_reason,
                              elapsed_s=time.monotonic() - t0)
        attempts.append(attempt)
        if on_attempt is not None:
            on_attempt(attempt)
        if fn is not None:
            return fn, attempts
        if reply is not None:  # a reply to correct: feed it and its error back
            messages.append({"role": "assistant", "content": reply.text.strip() or "(empty reply)"})
            messages.append({"role": "user", "content": execution_error_prompt(msg)})
            stage, error = "execution_error", msg
        # after an API failure there is nothing to correct: the same messages go out again
    return None, attempts


# --- shared by the LLM designers ----------------------------------------------
RETRIED_STATUSES = frozenset({408, 409, 429})

_HINTS = {
    400: "the server rejected the request (check the model name and options)",
    401: "the API key was refused: check the key variable",
    403: "the key has no access to this model or endpoint",
    404: "unknown model or wrong base URL",
    413: "the prompt is too large",
    429: "rate limited: wait, lower the number of parallel candidates, or raise max_retries",
    529: "the API is overloaded: retry later",
}


def checked_messages(name: str, request: DesignRequest) -> list[dict]:
    """The chat history as plain {"role", "content"} dicts; a clear error for an unusable history."""
    msgs = []
    for i, m in enumerate(request.messages):
        role, content = m.get("role"), m.get("content")
        if role not in ("user", "assistant") or not isinstance(content, str):
            raise DesignerError(f"{name}: message {i} must be {{'role': 'user'|'assistant', 'content': str}}, "
                                f"got role={role!r} (the system prompt goes in DesignRequest.system)", kind="config")
        msgs.append({"role": role, "content": content})
    if not msgs or msgs[0]["role"] != "user" or msgs[-1]["role"] != "user":
        raise DesignerError(f"{name}: the chat history must start and end with a user message", kind="config")
    return msgs


def status_error(name: str, url: str, status: int, message: str, max_retries: int) -> DesignerError:
    retried = status in RETRIED_STATUSES or status >= 500
    how = f"after {max_retries} retries" if retried else "not retried"
    hint = _HINTS.get(status) or ("server error" if status >= 500 else "")
    return DesignerError(f"{name}: HTTP {status} from {url} ({how}): {message}" + (f" [{hint}]" if hint else ""),
                         kind="api")


def timeout_error(name: str, url: str, timeout: float, max_retries: int) -> DesignerError:
    return DesignerError(f"{name}: no reply from {url} within the {timeout:g} s timeout ({max_retries} retries); "
                         "raise `timeout` for long replies or check the server", kind="timeout")


def connection_error(name: str, url: str, err: Exception, max_retries: int) -> DesignerError:
    cause = err.__cause__ or err
    return DesignerError(f"{name}: cannot reach {url} after {max_retries} retries: {type(cause).__name__}: {cause}",
                         kind="api")


# --- storing attempts (read back by the replay designer) -----------------------


def render_request(system: str | None, messages: list[dict]) -> str:
    """A request as one readable markdown file: the system prompt, then each message under its role."""
    parts = ["## System prompt", "", system.strip(), ""] if system is not None else []
    for message in messages:
        parts += [f"## {message['role'].capitalize()}", "", str(message["content"]).strip(), ""]
    return "\n".join(parts)


def write_attempts(directory: str | Path, attempts: list[Attempt], system: str | None = None) -> Path:
    """Store one design step under `directory` (e.g. runs/tune/<run>/iter_<k>/cand_<j>/).

    Writes attempt_<a>/{prompt.md (the whole request, `render_request`), messages.json, response.md
    (if a reply came), error.txt (if it failed)}, `prompt.md` (the last user message) / `response.md`
    of the last attempt that got a reply, `system.md`, and `attempts.json` (kind, error, model, usage,
    timing per attempt). The attempt's prompt.md is the file the manual designer hands to a person,
    so it keeps exactly what the LLM was shown.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    if system is not None:
        (directory / "system.md").write_text(system, encoding="utf-8")
    last = None
    for a in attempts:
        sub = directory / f"attempt_{a.index}"
        sub.mkdir(exist_ok=True)
        (sub / "prompt.md").write_text(render_request(system, a.messages), encoding="utf-8")
        (sub / "messages.json").write_text(json.dumps(a.messages, indent=1), encoding="utf-8")
        if a.reply_text is not None:
            (sub / "response.md").write_text(a.reply_text, encoding="utf-8")
            last = a
        if a.error:
            (sub / "error.txt").write_text(a.error + "\n", encoding="utf-8")
    if last is not None:
        (directory / "prompt.md").write_text(last.prompt, encoding="utf-8")
        (directory / "response.md").write_text(last.reply_text, encoding="utf-8")
    (directory / "attempts.json").write_text(json.dumps([a.summary() for a in attempts], indent=1), encoding="utf-8")
    return directory


# --- factory -----------------------------------------------------------------

DESIGNERS = {
    "anthropic": ("fcca_mj.design.designers.anthropic_designer", "AnthropicDesigner"),
    "openai": ("fcca_mj.design.designers.openai_designer", "OpenAIDesigner"),
    "scripted": ("fcca_mj.design.designers.scripted", "ScriptedDesigner"),
    "replay": ("fcca_mj.design.designers.replay", "ReplayDesigner"),
    "manual": ("fcca_mj.design.designers.manual", "ManualDesigner"),
}


def make_designer(name: str, **kwargs) -> Designer:
    """Build a designer by name: "anthropic" | "openai" | "scripted" | "replay" | "manual". Unknown options are an error."""
    import importlib

    if name not in DESIGNERS:
        raise DesignerError(f"unknown designer {name!r}; choose one of {', '.join(DESIGNERS)}", kind="config")
    module, cls_name = DESIGNERS[name]
    cls = getattr(importlib.import_module(module), cls_name)
    params = inspect.signature(cls.__init__).parameters
    unknown = sorted(k for k in kwargs if k not in params or k == "self")
    if unknown:
        allowed = [p for p in params if p != "self"]
        raise DesignerError(f"designer {name!r} has no option(s) {', '.join(unknown)}; options: {', '.join(allowed)}",
                            kind="config")
    return cls(**kwargs)


def finite_or_none(x) -> float | None:
    """A metric as float, None when missing or not finite (shared by the scripted rules)."""
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None
