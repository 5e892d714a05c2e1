"""The manual designer: requests written out for a chat LLM, replies read back from response.md.

The design step alone (exactly the request an API designer sends, bad replies become repair prompts),
then the whole tuning loop driven through it by replies this test writes, resumed at every stage."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

import fcca_mj.design.tune as tune_mod
from fake_llm_server import FakeLLMServer, reply
from fcca_mj import cli
from fcca_mj.design.designers import AwaitingReply, DesignRequest, StaleReply, design_reward, make_designer
from fcca_mj.design.designers.anthropic_designer import AnthropicDesigner
from fcca_mj.design.designers.manual import render_prompt
from fcca_mj.design.tune import load_run, make_tune_config, resume_config, tune
from fcca_mj.task.scenario import load_scenario

from test_tune import GOOD, TINY  # the tuning tests' reward and tiny PPO settings


def fenced(code: str) -> str:
    return f"My reward:\n\n```python\n{code}```\n"


BAD = {  # a reply a person might paste -> the kind design_reward records, text its repair prompt names
    "no_code_block": ("Reward progress and punish collisions, as plain prose.", "no_code", "no fenced python"),
    "import": (fenced("import os\n" + GOOD), "rejected", "import"),
    "open": (fenced(GOOD.replace("    reward = ", "    open('/etc/passwd')\n    reward = ")), "rejected", "open"),
    "empty_file": ("", "no_code", "no fenced python"),
}


def manual(tmp_path: Path, label: str | None = "chat-ui"):
    return make_designer("manual", step_dir=lambda k, j: tmp_path / f"iter_{k}" / f"cand_{j}", model=label)


def test_writes_exactly_the_request_an_api_designer_sends(tmp_path):
    request = DesignRequest.initial()
    with pytest.raises(AwaitingReply) as waited:
        design_reward(manual(tmp_path), request)
    attempt = tmp_path / "iter_0/cand_0/attempt_0"
    assert waited.value.prompt == attempt / "prompt.md" and waited.value.response == attempt / "response.md"
    assert not (attempt / "response.md").exists()
    with FakeLLMServer() as srv:  # the anthropic designer, over HTTP, with the same request
        srv.push(reply(fenced(GOOD)))
        AnthropicDesigner(model="fake", api_key="k", base_url=srv.anthropic_url, max_retries=0).design(request)
        sent = srv.bodies[0]
    assert json.loads((attempt / "messages.json").read_text()) == sent["messages"]
    assert (tmp_path / "iter_0/cand_0/system.md").read_text() == sent["system"]
    text = (attempt / "prompt.md").read_text()
    assert text == render_prompt(request)
    assert text.startswith("## System prompt\n") and sent["system"].strip() in text
    assert "\n## User\n" in text and sent["messages"][0]["content"].strip() in text


def test_a_saved_reply_becomes_the_reward(tmp_path):
    designer = manual(tmp_path, label=None)
    with pytest.raises(AwaitingReply):
        design_reward(designer, DesignRequest.initial())
    (tmp_path / "iter_0/cand_0/attempt_0/response.md").write_text(fenced(GOOD))
    fn, attempts = design_reward(designer, DesignRequest.initial())
    assert fn is not None and fn.source == GOOD
    assert [a.kind for a in attempts] == ["ok"] and attempts[0].model == "manual"  # the default label
    assert designer.is_llm and designer.name == "manual"


def test_a_reply_to_a_request_that_has_changed_since_is_refused(tmp_path):
    # the templates changed between writing the request and reading the reply back: the record would claim
    # the model saw a prompt it never saw
    request = DesignRequest.initial()
    with pytest.raises(AwaitingReply) as waited:
        design_reward(manual(tmp_path), request)
    waited.value.response.write_text(fenced(GOOD))
    base = DesignRequest.initial()
    changed = dataclasses.replace(base, system=base.system + "\nA rule added later.")
    with pytest.raises(StaleReply, match="differs from the one the loop sends now"):
        design_reward(manual(tmp_path), changed)
    fn, _ = design_reward(manual(tmp_path), request)  # the unchanged request reads it back
    assert fn is not None and fn.source == GOOD


@pytest.mark.parametrize("case", sorted(BAD))
def test_a_bad_reply_gets_the_repair_prompt(tmp_path, case):
    text, kind, named = BAD[case]
    designer = manual(tmp_path)
    cand = tmp_path / "iter_0/cand_0"
    with pytest.raises(AwaitingReply):
        design_reward(designer, DesignRequest.initial())
    (cand / "attempt_0/response.md").write_text(text)
    with pytest.raises(AwaitingReply) as waited:  # no crash: the repair request waits for its reply
        design_reward(designer, DesignRequest.initial())
    assert waited.value.prompt == cand / "attempt_1/prompt.md"
    messages = json.loads((cand / "attempt_1/messages.json").read_text())
    assert [m["role"] for m in messages] == ["user", "assistant", "user"]
    assert messages[1]["content"] == (text.strip() or "(empty reply)")  # the bad reply, as it was pasted
    assert named in messages[2]["content"]  # execution_error.md with the checker's message
    assert "## Assistant" in (cand / "attempt_1/prompt.md").read_text()
    (cand / "attempt_1/response.md").write_text(fenced(GOOD))
    fn, attempts = design_reward(designer, DesignRequest.initial())
    assert fn is not None and [a.kind for a in attempts] == [kind, "ok"]
    assert named in attempts[0].error


def test_every_attempt_bad_ends_the_step_without_a_reward(tmp_path):
    designer = manual(tmp_path)
    for a in range(3):
        with pytest.raises(AwaitingReply):
            design_reward(designer, DesignRequest.initial(), max_attempts=3)
        (tmp_path / f"iter_0/cand_0/attempt_{a}/response.md").write_text("no code, again")
    fn, attempts = design_reward(designer, DesignRequest.initial(), max_attempts=3)
    assert fn is None and [a.kind for a in attempts] == ["no_code"] * 3


def answer(item: dict, text: str) -> None:
    """What the person does: save the chat LLM's reply beside the prompt."""
    assert Path(item["prompt"]).is_file()
    Path(item["response"]).write_text(text, encoding="utf-8")


@pytest.mark.slow
def test_the_whole_loop_through_saved_replies(tmp_path, monkeypatch, capsys):
    """Two iterations x two candidates: each stage stops with exit status 3 and resumes; every bad reply
    (no code, an import, open(), an empty file) gets its repair prompt; nothing finished is redone."""
    root = tmp_path / "rewards"
    trained, evaluated = [], []
    real_train, real_eval = tune_mod.train, tune_mod.evaluate_candidate

    def counting_train(tc, out, resume=False, progress=True):
        trained.append(Path(out).relative_to(tmp_path / "runs").as_posix())
        return real_train(tc, out, resume=resume, progress=progress)

    def counting_eval(job, source, out):
        evaluated.append(f"iter_{job['iteration']}/cand_{job['candidate']}")
        return real_eval(job, source, out)

    monkeypatch.setattr(tune_mod, "train", counting_train)
    monkeypatch.setattr(tune_mod, "evaluate_candidate", counting_eval)
    cfg = make_tune_config(run="chat", designer="manual", model="web chat, model X", iterations=2, candidates=2,
                           total_steps=128, init_iterations=1, eval_episodes=2, workers=1,
                           runs_root=str(tmp_path / "runs"), train_overrides=dict(TINY), warm_start_min_success=0.0)
    run_dir = root / "chat"

    def resume_cli() -> tuple[int, dict]:
        rc = cli.main(["tune", "--resume", str(run_dir)])
        return rc, json.loads((run_dir / "run.json").read_text())

    # 1. the initial requests of both candidates wait; nothing trains
    run = tune(cfg, root=root)
    assert run["state"] == "waiting" and trained == []
    assert run["designer"] == {"name": "manual", "model": "web chat, model X", "is_llm": True}
    first = run["waiting"]
    assert [(w["iteration"], w["candidate"]) for w in first] == [(0, 0), (0, 1)]
    initial = render_prompt(DesignRequest.initial(scenario=load_scenario("simple"), targets=cfg.targets))
    assert "- requirement 2: formation_error <= 0.03" in initial  # the default target levels are stated
    assert [Path(w["prompt"]).read_text() for w in first] == [initial, initial]
    out = capsys.readouterr().out
    assert first[0]["response"] in out and f"fcca-mj tune --resume {run_dir}" in out

    # 2. a resume with no reply saved waits again, asking the same
    rc, run = resume_cli()
    assert rc == cli.EXIT_WAITING == 3 and run["waiting"] == first and trained == []

    # 3. candidate 0 answers in prose, candidate 1 with an import: both get repair prompts
    answer(first[0], BAD["no_code_block"][0])
    answer(first[1], BAD["import"][0])
    rc, run = resume_cli()
    assert rc == 3 and [Path(w["prompt"]).parent.name for w in run["waiting"]] == ["attempt_1", "attempt_1"]
    assert "no fenced python" in Path(run["waiting"][0]["prompt"]).read_text()
    assert "import" in Path(run["waiting"][1]["prompt"]).read_text()
    assert trained == []
    repair_prompts = [Path(w["prompt"]).read_text() for w in run["waiting"]]

    # 4. good repairs: iteration 0 trains and evaluates both, then iteration 1's feedback requests wait
    for w in run["waiting"]:
        answer(w, fenced(GOOD))
    rc, run = resume_cli()
    assert rc == 3 and run["iterations_done"] == 1 and run["state"] == "waiting"
    assert trained == ["chat/iter_0/cand_0", "chat/iter_0/cand_1"]
    assert evaluated == ["iter_0/cand_0", "iter_0/cand_1"]
    assert [a["kind"] for a in json.loads((run_dir / "iter_0/cand_1/attempts.json").read_text())] == ["rejected", "ok"]
    # the stored steps keep every prompt.md exactly as the person was given it
    for j in (0, 1):
        assert (run_dir / f"iter_0/cand_{j}/attempt_0/prompt.md").read_text() == initial
        assert (run_dir / f"iter_0/cand_{j}/attempt_1/prompt.md").read_text() == repair_prompts[j]
    feedback = run["waiting"]
    assert [(w["iteration"], w["candidate"]) for w in feedback] == [(1, 0), (1, 1)]
    assert "History of all earlier iterations" in Path(feedback[0]["prompt"]).read_text()
    assert "| success_rate |" in Path(feedback[0]["prompt"]).read_text() and ": not met |" in Path(
        feedback[0]["prompt"]).read_text()

    # 5. an empty file and a reply that calls open(): repair prompts again; iteration 0 is not redone
    answer(feedback[0], BAD["empty_file"][0])
    answer(feedback[1], BAD["open"][0])
    rc, run = resume_cli()
    assert rc == 3 and len(trained) == 2 and len(evaluated) == 2
    repairs = run["waiting"]
    assert [(w["iteration"], Path(w["prompt"]).parent.name) for w in repairs] == [(1, "attempt_1")] * 2
    assert "open" in Path(repairs[1]["prompt"]).read_text()

    # 6. good repairs: iteration 1 trains (warm-started from iteration 0), the run finishes
    for w in repairs:
        answer(w, fenced(GOOD.replace("10.0 *", "12.0 *")))
    rc, run = resume_cli()
    assert rc == 0 and run["state"] == "finished" and run["waiting"] == []
    assert trained[2:] == ["chat/iter_1/cand_0", "chat/iter_1/cand_1"] and len(evaluated) == 4
    _, records = load_run(run_dir)
    assert [r["chosen"] is not None for r in records] == [True, True]
    for k in (0, 1):
        for j in (0, 1):
            c = run_dir / f"iter_{k}/cand_{j}"
            assert (c / "done").is_file() and (c / "attempt_1/response.md").is_file()
    assert "12.0 *" in (run_dir / "iter_1/cand_0/reward.py").read_text()
    assert resume_config(run_dir).designer == "manual"

    # 7. a finished run resumes to nothing
    rc, _ = resume_cli()
    assert rc == 0 and len(trained) == 4 and len(evaluated) == 4


def test_help_documents_the_waiting_exit_status(capsys):
    with pytest.raises(SystemExit):
        cli.main(["tune", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert f"{cli.EXIT_WAITING} waiting (--designer manual)" in text and "response.md" in text
