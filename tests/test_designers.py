"""Designers against a local fake LLM server (real SDKs, 127.0.0.1 only), the scripted baseline, replay."""

from __future__ import annotations

import pytest

from fake_llm_server import FakeLLMServer, refusal, reply, slow, status
from fcca_mj.design import prompts
from fcca_mj.design.designers import (
    DesignerError,
    DesignRequest,
    ReplayExhausted,
    design_reward,
    make_designer,
    write_attempts,
)
from fcca_mj.design.designers.anthropic_designer import AnthropicDesigner
from fcca_mj.design.designers.codeblock import CodeBlockError, check_python, extract_python, fenced_blocks
from fcca_mj.design.designers.openai_designer import OpenAIDesigner
from fcca_mj.design.designers.replay import ReplayDesigner
from fcca_mj.design.designers.scripted import ScriptedDesigner, read_weights

GOOD = """\
def compute_reward(obs):
    progress = obs.previous.goal_distance - obs.agent.goal_distance
    collision = np.where(obs.events.collision, -10.0, 0.0)
    arrived = np.where(obs.events.reached, 1.0, 0.0)
    reward = progress + collision + arrived
    return reward, {"progress": progress, "collision": collision, "arrived": arrived}
"""


def fenced(code: str, before: str = "The reward favours progress toward the goal.") -> str:
    return f"{before}\n\n```python\n{code}```\n"


BAD = {  # name -> (reply behaviour, expected Attempt.kind, text the error message must contain)
    "no_code_block": (reply("Reward progress toward the goal and penalize collisions."), "no_code", "no fenced python"),
    "untagged_block": (reply("```\n" + GOOD + "```"), "no_code", "untagged"),
    "syntax_error": (reply(fenced("def compute_reward(obs:\n    return 0\n")), "syntax", "line 1"),
    "forbidden_import": (reply(fenced("import os\n" + GOOD)), "rejected", "import"),
    "nan_reward": (reply(fenced("def compute_reward(obs):\n    r = obs.agent.speed * np.nan\n"
                                "    return r, {\"r\": r}\n")), "non_finite", ""),
    "refusal": (refusal("I can't help with that."), "refusal", "I can't help with that"),
    "runtime_error": (reply(fenced("def compute_reward(obs):\n    x = 1 / 0\n    return x, {}\n")), "runtime",
                      "ZeroDivisionError"),
}

API = ["anthropic", "openai"]


@pytest.fixture(scope="module")
def server():
    with FakeLLMServer() as srv:
        yield srv


@pytest.fixture(autouse=True)
def _clean(request):
    if "server" in request.fixturenames:
        request.getfixturevalue("server").reset()


def designer(api: str, srv: FakeLLMServer, **kw):
    opts = {"max_retries": 1, "timeout": 5.0, **kw}
    if api == "anthropic":
        return AnthropicDesigner(model="fake-claude", api_key="test-key", base_url=srv.anthropic_url, **opts)
    return OpenAIDesigner(model="fake-qwen", base_url=srv.openai_url, api_key="EMPTY", **opts)


def first_request() -> DesignRequest:
    return DesignRequest(stage="initial", iteration=0, system=prompts.system_prompt(),
                         messages=[{"role": "user", "content": prompts.initial_prompt()}], metrics=None, history=[],
                         previous_source=None, error=None)


def test_request_builders():
    assert DesignRequest.initial() == first_request()
    hist = [{"iteration": 0, "metrics": {"success_rate": 0.3}, "weights": {"goal": 10.0}}]
    req = DesignRequest.feedback(iteration=1, metrics={"success_rate": 0.3, "episodes": 20}, history=hist,
                                 previous_source=GOOD, components={"progress": {"mean": 0.1}}, candidate=2)
    assert req.stage == "feedback" and req.candidate == 2 and req.previous_source == GOOD
    (msg,) = req.messages
    assert msg["role"] == "user" and "Iteration 1" in msg["content"] and GOOD.strip() in msg["content"]
    with pytest.raises(ValueError, match="stage"):
        DesignRequest(stage="final", iteration=0, messages=[], system="")


def sent_messages(api: str, body: dict) -> list[dict]:
    msgs = body["messages"]
    return msgs[1:] if api == "openai" else msgs  # openai carries the system prompt as message 0


# --- LLM designers against the fake server -------------------------------------


@pytest.mark.parametrize("api", API)
def test_good_reply_becomes_a_compiled_reward(api, server):
    server.push(reply(fenced(GOOD)))
    d = designer(api, server)
    fn, attempts = design_reward(d, first_request())
    assert fn is not None
    assert [a.kind for a in attempts] == ["ok"]
    a = attempts[0]
    assert a.source == GOOD and a.error is None and a.usage and a.model
    assert a.prompt.startswith("Write the first reward function")
    (path, body), = server.requests
    assert path == ("/v1/messages" if api == "anthropic" else "/v1/chat/completions")
    assert body["model"] == ("fake-claude" if api == "anthropic" else "fake-qwen")
    system = body["system"] if api == "anthropic" else body["messages"][0]["content"]
    assert system == prompts.system_prompt()
    assert sent_messages(api, body) == [{"role": "user", "content": prompts.initial_prompt()}]


@pytest.mark.parametrize("case", sorted(BAD))
@pytest.mark.parametrize("api", API)
def test_bad_reply_is_recorded_and_fed_back(api, case, server):
    behaviour, kind, needle = BAD[case]
    server.push(behaviour, reply(fenced(GOOD)))
    fn, attempts = design_reward(designer(api, server), first_request(), max_attempts=3)
    assert fn is not None, attempts[-1].error
    assert [a.kind for a in attempts] == [kind, "ok"], attempts[0].error
    bad = attempts[0]
    assert bad.error and needle in bad.error
    assert bad.reply_text is not None
    # the second request carries the bad reply and the execution-error prompt with the message
    assert len(server.requests) == 2
    second = sent_messages(api, server.bodies[1])
    assert second[:1] == sent_messages(api, server.bodies[0])
    assert second[1]["role"] == "assistant" and second[1]["content"] == bad.reply_text.strip()
    assert second[2] == {"role": "user", "content": prompts.execution_error_prompt(bad.error)}
    assert bad.error in second[2]["content"] and "could not be used as a reward function" in second[2]["content"]
    assert attempts[1].stage == "execution_error" and attempts[1].prompt == second[2]["content"]


@pytest.mark.parametrize("api", API)
def test_429_is_retried_by_the_sdk(api, server):
    server.push(status(429), reply(fenced(GOOD)))
    fn, attempts = design_reward(designer(api, server), first_request())
    assert fn is not None and [a.kind for a in attempts] == ["ok"]
    assert len(server.requests) == 2  # one 429, one retry


@pytest.mark.parametrize("api", API)
def test_500_after_retries_is_an_attempt_error_and_the_same_prompt_is_sent_again(api, server):
    server.push(status(500), status(500), reply(fenced(GOOD)))
    fn, attempts = design_reward(designer(api, server, max_retries=1), first_request())
    assert fn is not None
    assert [a.kind for a in attempts] == ["api", "ok"]
    assert "HTTP 500" in attempts[0].error and "after 1 retries" in attempts[0].error
    assert attempts[0].reply_text is None
    assert len(server.requests) == 3
    assert server.bodies[2]["messages"] == server.bodies[0]["messages"]  # nothing to correct after an API error


@pytest.mark.parametrize("api", API)
def test_reply_slower_than_the_timeout(api, server):
    server.push(slow(3.0), reply(fenced(GOOD)))
    fn, attempts = design_reward(designer(api, server, max_retries=0, timeout=0.3), first_request())
    assert fn is not None
    assert [a.kind for a in attempts] == ["timeout", "ok"]
    assert "0.3 s timeout" in attempts[0].error
    assert attempts[0].elapsed_s < 2.5


@pytest.mark.parametrize("api", API)
def test_returns_none_without_raising_when_every_attempt_fails(api, server):
    server.push(reply("no code"), refusal(), reply(fenced("def compute_reward(obs:\n")))
    seen = []
    fn, attempts = design_reward(designer(api, server), first_request(), max_attempts=3, on_attempt=seen.append)
    assert fn is None and [a.kind for a in attempts] == ["no_code", "refusal", "syntax"] and seen == attempts
    # a dead server (queue empty: 500, not retried) is recorded too
    fn, attempts = design_reward(designer(api, server), first_request(), max_attempts=2)
    assert fn is None and [a.kind for a in attempts] == ["api", "api"]


@pytest.mark.parametrize("api", API)
def test_truncated_reply(api, server):
    stop = "max_tokens" if api == "anthropic" else "length"
    server.push(reply("Analysis...\n```python\ndef compute_reward(obs):\n    r = ", stop_reason=stop),
                reply(fenced(GOOD)))
    fn, attempts = design_reward(designer(api, server), first_request())
    assert fn is not None and attempts[0].kind == "truncated" and "token limit" in attempts[0].error


def test_anthropic_without_key_fails_before_any_request(server, monkeypatch):
    monkeypatch.delenv("ANTHROPIC_API_KEY", raising=False)
    with pytest.raises(DesignerError, match="ANTHROPIC_API_KEY") as info:
        AnthropicDesigner(base_url=server.anthropic_url)
    assert info.value.kind == "config"
    with pytest.raises(DesignerError, match="ANTHROPIC_API_KEY"):
        make_designer("anthropic", base_url=server.anthropic_url)
    assert server.requests == []


def test_anthropic_configuration_from_the_environment(server, monkeypatch):
    monkeypatch.setenv("ANTHROPIC_API_KEY", "env-key")
    monkeypatch.setenv("ANTHROPIC_BASE_URL", server.anthropic_url)
    monkeypatch.setenv("FCCA_MODEL", "claude-from-env")
    d = make_designer("anthropic", max_retries=0, timeout=5.0)
    assert d.is_llm and d.model == "claude-from-env"
    server.push(reply(fenced(GOOD)))
    fn, _ = design_reward(d, first_request())
    assert fn is not None
    assert server.bodies[0]["model"] == "claude-from-env"
    h = server.headers[0]
    assert h.get("x-api-key") == "env-key" or h.get("authorization") == "Bearer env-key"  # SDK versions differ


def test_openai_configuration_from_the_environment(server, monkeypatch):
    monkeypatch.delenv("OPENAI_BASE_URL", raising=False)
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    with pytest.raises(DesignerError, match="OPENAI_BASE_URL"):
        OpenAIDesigner()
    monkeypatch.setenv("OPENAI_BASE_URL", server.openai_url)
    monkeypatch.setenv("FCCA_MODEL", "Qwen/Qwen2.5-72B-Instruct")
    d = make_designer("openai", max_retries=0, timeout=5.0)
    server.push(reply(fenced(GOOD)))
    fn, _ = design_reward(d, first_request())
    assert fn is not None
    assert server.bodies[0]["model"] == "Qwen/Qwen2.5-72B-Instruct"
    assert server.headers[0]["authorization"] == "Bearer EMPTY"  # a local vLLM needs no key


def test_make_designer_rejects_unknown_names_and_options():
    with pytest.raises(DesignerError, match="unknown designer 'gpt'"):
        make_designer("gpt")
    with pytest.raises(DesignerError, match="no option.*temprature"):
        make_designer("scripted", temprature=0.5)


def test_bad_history_is_a_clear_error(server):
    req = first_request()
    req.messages = [{"role": "system", "content": "x"}]
    fn, attempts = design_reward(designer("anthropic", server), req, max_attempts=1)
    assert fn is None and "must be" in attempts[0].error and server.requests == []


# --- code extraction -------------------------------------------------------------


def test_codeblock_extraction():
    assert extract_python(fenced(GOOD)) == GOOD
    assert extract_python("x\n~~~py\na = 1\n~~~\n") == "a = 1\n"
    assert extract_python("  ```python\n  a = 1\n    b = 2\n  ```") == "a = 1\n  b = 2\n"
    assert extract_python("````python\n```\ninner\n```\n````") == "```\ninner\n```\n"
    helper = "```python\nx = obs.agent.speed\n```\nFull file:\n" + fenced(GOOD)
    assert extract_python(helper) == GOOD  # only one block defines compute_reward
    with pytest.raises(CodeBlockError, match="exactly one") as info:
        extract_python(fenced(GOOD) + fenced(GOOD))
    assert info.value.kind == "ambiguous"
    with pytest.raises(CodeBlockError, match="never closed") as info:
        extract_python("```python\ndef compute_reward(obs):\n")
    assert info.value.kind == "unclosed" and info.value.line == 1
    with pytest.raises(CodeBlockError, match="no fenced python"):
        extract_python("def compute_reward(obs):\n    return 0\n")  # no regex fallback on unfenced code
    with pytest.raises(CodeBlockError, match="found fenced blocks: text"):
        extract_python("```text\nhello\n```")
    assert [b.lang for b in fenced_blocks("```js\n1\n```\n```Python title\n2\n```")] == ["js", "python"]
    with pytest.raises(CodeBlockError, match="line 2") as info:
        check_python("x = 1\ndef compute_reward(obs)\n    pass\n")
    assert info.value.kind == "syntax" and info.value.line == 2
    with pytest.raises(CodeBlockError, match="defines no top-level function") as info:
        check_python("def reward(obs):\n    pass\n")
    assert info.value.kind == "no_function"


# --- scripted (non-LLM) designer ---------------------------------------------------

BAD_METRICS = {"success_rate": 0.2, "collision_rate": 0.0, "hazard_incidents": 0.0, "formation_error": 0.01,
               "timeout_rate": 0.0, "avg_accel": 0.2}


def scripted_request(metrics=None, *, stage="feedback", iteration=1, candidate=0, previous_source=None):
    return DesignRequest(stage=stage, iteration=iteration, messages=[{"role": "user", "content": "x"}], system="",
                         metrics=metrics, history=[], previous_source=previous_source, error=None, candidate=candidate)


def test_scripted_designer_is_a_deterministic_non_llm_baseline():
    a, b = ScriptedDesigner(), ScriptedDesigner()
    assert a.is_llm is False and a.name == "scripted"
    req = scripted_request({**BAD_METRICS, "collision_rate": 0.4})
    ra, rb = a.design(req), b.design(req)
    assert ra.text == rb.text and ra.source == rb.source
    assert "non-LLM baseline" in ra.text and "no language model" in ra.text
    fn, attempts = design_reward(a, req)
    assert fn is not None and attempts[0].kind == "ok"


def test_scripted_start_is_goal_and_progress_only():
    d = ScriptedDesigner()
    w = read_weights(d.design(scripted_request(stage="initial", iteration=0)).source)
    assert w.keys() == d.defaults.keys()
    assert {k for k, v in w.items() if v != 0} == {"goal", "progress"} & d.defaults.keys()
    assert w["goal"] == d.defaults["goal"]


def test_scripted_candidates_differ_deterministically():
    d = ScriptedDesigner()
    for stage, it in (("initial", 0), ("feedback", 3)):
        sources = [d.design(scripted_request(BAD_METRICS, stage=stage, iteration=it, candidate=j)).source
                   for j in range(4)]
        assert len(set(sources)) == 4
        again = [d.design(scripted_request(BAD_METRICS, stage=stage, iteration=it, candidate=j)).source
                 for j in range(4)]
        assert sources == again


@pytest.mark.parametrize("metrics, raised", [
    ({"collision_rate": 0.3}, {"collision", "proximity"}),
    ({"hazard_incidents": 2.0}, {"collision", "proximity"}),
    ({"formation_error": 0.5}, {"formation"}),
    ({"timeout_rate": 0.6}, {"progress", "time"}),
    ({"success_rate": 0.9, "avg_accel": 2.0}, {"velocity_stability"}),
    ({}, set()),
])
def test_scripted_rules_move_the_right_weights(metrics, raised):
    d = ScriptedDesigner()
    before = dict(d.defaults)
    prev = d.design(scripted_request(stage="feedback", iteration=1, metrics=BAD_METRICS)).source  # no rule fires
    assert read_weights(prev) == pytest.approx(before)
    after = read_weights(d.design(scripted_request({**BAD_METRICS, **metrics}, iteration=2,
                                                   previous_source=prev)).source)
    raised &= before.keys()
    for k in before:
        if k in raised:
            assert abs(after[k]) > abs(before[k]) or (before[k] == 0 and after[k] == 0), k
        else:
            assert after[k] == pytest.approx(before[k]), k


def test_scripted_rules_compound_from_the_previous_source():
    d = ScriptedDesigner()
    m = {**BAD_METRICS, "collision_rate": 0.5}
    s1 = d.design(scripted_request(m, iteration=1)).source
    s2 = d.design(scripted_request(m, iteration=2, previous_source=s1)).source
    w0, w1, w2 = d.defaults, read_weights(s1), read_weights(s2)
    if w0.get("collision"):
        assert abs(w2["collision"]) > abs(w1["collision"]) > abs(w0["collision"])


# --- replay ------------------------------------------------------------------------


def test_replay_reproduces_stored_replies(server, tmp_path):
    run = tmp_path / "run_a"
    server.push(reply("no code here"), reply(fenced(GOOD)))
    fn, original = design_reward(designer("anthropic", server), first_request())
    assert fn is not None
    write_attempts(run / "iter_0" / "cand_0", original, system=prompts.system_prompt())
    (run / "iter_1" / "cand_0").mkdir(parents=True)
    (run / "iter_1" / "cand_0" / "response.md").write_text(fenced(GOOD, "second iteration"))

    replay = ReplayDesigner(run)
    assert replay.is_llm is False and len(replay) == 3
    fn, replayed = design_reward(replay, first_request())
    assert fn is not None
    assert [a.reply_text for a in replayed] == [a.reply_text for a in original]
    assert [a.kind for a in replayed] == ["no_code", "ok"]
    assert [a.messages for a in replayed] == [a.messages for a in original]  # the same conversation
    req1 = DesignRequest(stage="feedback", iteration=1, messages=[{"role": "user", "content": "x"}], system="")
    fn, att = design_reward(replay, req1)
    assert fn is not None and "second iteration" in att[0].reply_text
    with pytest.raises(ReplayExhausted, match="no stored reply left for iteration 1, candidate 0"):
        design_reward(replay, req1)
    with pytest.raises(ReplayExhausted, match="iteration 2"):
        replay.design(DesignRequest(stage="feedback", iteration=2, messages=req1.messages, system=""))
    with pytest.raises(DesignerError, match="not found"):
        make_designer("replay", run=tmp_path / "missing")
