"""The reward-design loop end to end, offline: CLI run + report, kill and resume, failed candidates,
selection by metrics, an LLM designer (local fake server) that first replies without code."""

from __future__ import annotations

import json
import sys
import types
from pathlib import Path

import pytest

import fcca_mj.design.tune as tune_mod
from fake_llm_server import FakeLLMServer, reply
from fcca_mj import cli
from fcca_mj.config import TrainConfig, usable_cores
from fcca_mj.design.tune import (TuneError, choose, load_run, make_tune_config, resume_config,
                                 selection_key, selection_reason, success_interval, tune)
from fcca_mj.task.metrics import validate_report

# tiny PPO: a few hundred env steps per candidate, no periodic evaluation unless asked
TINY = {"n_envs": 4, "n_steps": 32, "batch_size": 64, "n_epochs": 2, "eval_every": 10**6, "eval_episodes": 2,
        "final_eval_episodes": 2}
TINY_CLI = [f"--train={k}={v}" for k, v in {**TINY, "eval_every": 128}.items()]

GOOD = """\
def compute_reward(obs):
    progress = 10.0 * (obs.previous.goal_distance - obs.agent.goal_distance)
    collision = np.where(obs.events.collision, -10.0, 0.0)
    reward = progress + collision
    return reward, {"progress": progress, "collision": collision}
"""


def tiny_config(tmp_path: Path, **kw) -> dict:
    base = dict(run="t", designer="scripted", iterations=2, candidates=2, total_steps=128, init_iterations=1,
                eval_episodes=2, workers=1, runs_root=str(tmp_path / "runs"), train_overrides=dict(TINY))
    return make_tune_config(**{**base, **kw})


def check_run_dir(run_dir: Path, iterations: int, candidates: int) -> dict:
    """A complete, valid run directory; returns run.json."""
    run = json.loads((run_dir / "run.json").read_text())
    assert run["state"] == "finished"
    assert run["iterations_done"] == iterations == len(run["chosen"])
    assert not list(run_dir.rglob(".*.partial")), "a staging directory was left behind"
    assert not list(run_dir.rglob("tb")) and not list(run_dir.rglob("checkpoints")), "bulky training files in rewards/"
    for k in range(iterations):
        rec = json.loads((run_dir / f"iter_{k}" / "iteration.json").read_text())
        assert len(rec["candidates"]) == candidates
        for j in range(candidates):
            c = run_dir / f"iter_{k}" / f"cand_{j}"
            assert (c / "done").is_file() and (c / "result.json").is_file()
            assert (c / "reward.py").is_file() and (c / "prompt.md").is_file() and (c / "response.md").is_file()
            validate_report(json.loads((c / "eval.json").read_text()))
            assert (c / "policy.zip").exists() == (j == rec["chosen"])
    return run


@pytest.mark.slow
def test_cli_tune_and_report(tmp_path, capsys):
    root, runs = tmp_path / "rewards", tmp_path / "runs"
    argv = ["tune", "--designer", "scripted", "--run", "demo", "--iterations", "2", "--candidates", "2",
            "--total-steps", "128", "--init-iterations", "1", "--eval-episodes", "2", "--workers", "2",
            "--root", str(root), "--runs-root", str(runs), "--warm-start-min-success", "0", *TINY_CLI]
    assert cli.main(argv) == 0
    out = capsys.readouterr().out
    assert "success" in out and "formation" in out and out.count(" init ") + out.count(" online ") >= 2
    run_dir = root / "demo"
    run = check_run_dir(run_dir, iterations=2, candidates=2)
    assert [c["phase"] for c in run["chosen"]] == ["init", "online"]
    assert [c["scenario"] for c in run["chosen"]] == ["simple", "complex"]
    assert run["designer"] == {"name": "scripted", "model": "scripted-rules-v1", "is_llm": False}
    # the two candidates of an iteration differ (scripted: candidate=j perturbs the weights)
    assert (run_dir / "iter_1/cand_0/reward.py").read_text() != (run_dir / "iter_1/cand_1/reward.py").read_text()
    # iteration 1 saw the metrics, the component statistics and the history of iteration 0
    prompt = (run_dir / "iter_1/cand_0/prompt.md").read_text()
    assert "History of all earlier iterations" in prompt and "| progress |" in prompt and "init on simple" in prompt
    # warm start from the chosen policy of iteration 0 (transferred from simple to complex)
    rec1 = json.loads((run_dir / "iter_1/iteration.json").read_text())
    assert rec1["transfer"]["from"].endswith(f"iter_0/cand_{run['chosen'][0]['candidate']}/policy.zip")
    # two candidates trained at once: each had its share of the cores as torch threads
    configs = [json.loads(p.read_text()) for p in runs.glob("demo/**/config.json")]
    assert len(configs) == 4 and {c["torch_threads"] for c in configs} == {max(1, usable_cores() // 2)}
    # candidates train their whole budget, as `fcca-mj train` does: no plateau stop unless --train sets one
    assert {c["patience"] for c in configs} == {None} == {TrainConfig().patience}
    # resuming a finished run trains nothing and keeps the iteration count
    assert cli.main(["tune", "--resume", str(run_dir)]) == 0
    assert "(done before)" in capsys.readouterr().out
    assert check_run_dir(run_dir, 2, 2)["iterations_done"] == 2
    # the stored replies replay: the same reward files (iteration 0 only, to stay quick)
    assert cli.main(["tune", "--designer", "replay", "--replay-from", str(run_dir), "--run", "replayed",
                     "--iterations", "1", "--candidates", "2", "--total-steps", "64", "--eval-episodes", "1",
                     "--workers", "1", "--root", str(root), "--runs-root", str(runs), *TINY_CLI]) == 0
    for j in (0, 1):
        assert (root / f"replayed/iter_0/cand_{j}/reward.py").read_text() == \
            (run_dir / f"iter_0/cand_{j}/reward.py").read_text()
    # report: Table I + figures, against a "baseline" training run
    baseline = runs / "demo" / "iter_1" / "cand_0"
    assert cli.main(["report", str(run_dir), "--baseline", str(baseline)]) == 0
    md = (run_dir / "report" / "report.md").read_text()  # the default --out: under the run
    assert "| iteration | phase | scenario | chosen | success |" in md and "baseline `cand_0`" in md
    assert "| iteration | reward | reply | `goal` | `collision` |" in md  # the scripted WEIGHTS side by side
    assert "[reward.py](../iter_1/cand_1/reward.py)" in md and "[response.md](../iter_1/cand_1/response.md)" in md
    for name in ("metrics.png", "reward_curves.png"):
        assert (run_dir / "report" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_kill_mid_iteration_then_resume(tmp_path, monkeypatch):
    cfg = tiny_config(tmp_path, run="killed")
    real_train, calls = tune_mod.train, []

    def dying_train(tc, out, resume=False, progress=True):
        calls.append(str(out))
        if len(calls) == 4:  # iteration 1, candidate 1: the process "dies" mid-iteration
            raise KeyboardInterrupt
        return real_train(tc, out, resume=resume, progress=progress)

    monkeypatch.setattr(tune_mod, "train", dying_train)
    with pytest.raises(KeyboardInterrupt):
        tune(cfg, root=tmp_path / "rewards")
    run_dir = tmp_path / "rewards" / "killed"
    # no half-written version: iteration 0 complete, iteration 1 has only its finished candidate 0
    assert (run_dir / "iter_0/iteration.json").exists() and not (run_dir / "iter_1/iteration.json").exists()
    assert (run_dir / "iter_1/cand_0/done").exists() and not (run_dir / "iter_1/cand_1").exists()
    staged = run_dir / "iter_1/.cand_1.partial"
    assert (staged / "design.json").exists() and not (staged / "done").exists()
    design_before = (staged / "reward.py").read_text()
    done0 = (run_dir / "iter_1/cand_0/done").stat().st_mtime_ns

    calls.clear()
    run = tune(resume_config(run_dir), root=tmp_path / "rewards", resume=True)
    assert calls == [str(tmp_path / "runs/killed/iter_1/cand_1")], "only the unfinished candidate is redone"
    assert run["iterations_done"] == 2 and run["state"] == "finished"
    assert (run_dir / "iter_1/cand_0/done").stat().st_mtime_ns == done0
    assert (run_dir / "iter_1/cand_1/reward.py").read_text() == design_before  # the stored design was reused
    check_run_dir(run_dir, iterations=2, candidates=2)
    rec = json.loads((run_dir / "iter_1/iteration.json").read_text())
    for c in rec["candidates"]:
        assert c["episodes"] == 2 and c["success"] == c["metrics"]["success_rate"]
        assert 0 <= c["wilson_lower"] <= c["success"] <= c["wilson_upper"] <= 1
    assert rec["selection_reason"] == selection_reason([json.loads((run_dir / f"iter_1/cand_{j}/result.json")
                                                                   .read_text()) for j in (0, 1)])
    assert rec["selection_reason"].startswith("intervals overlap")  # 2 episodes tell nothing apart
    # every candidate is selected on the same episodes (the run's evaluation seed, one count)
    evals = [json.loads((run_dir / f"iter_1/cand_{j}/eval.json").read_text()) for j in (0, 1)]
    assert evals[0]["seeds"] == evals[1]["seeds"] == [0] and evals[0]["episodes"] == evals[1]["episodes"] == 2


def test_failed_training_is_recorded_and_best_kept(tmp_path, monkeypatch):
    cfg = tiny_config(tmp_path, run="fails", candidates=1)
    real_train = tune_mod.train

    def flaky(tc, out, resume=False, progress=True):
        if "iter_1" in str(out):
            return {"state": "failed", "error": "reward function raised ZeroDivisionError", "env_steps": 12}
        return real_train(tc, out, resume=resume, progress=progress)

    monkeypatch.setattr(tune_mod, "train", flaky)
    run = tune(cfg, root=tmp_path / "rewards")
    run_dir = tmp_path / "rewards" / "fails"
    # the last iteration produced no valid candidate: the run's outcome says so (and the CLI's exit code)
    assert run["state"] == "failed" and run["iterations_done"] == 2
    assert "iter_1" in run["error"] and "no valid candidate" in run["error"] and "ZeroDivisionError" in run["error"]
    assert run["chosen"][1]["candidate"] is None and run["best"] == {"iteration": 0, "candidate": 0}
    result = json.loads((run_dir / "iter_1/cand_0/result.json").read_text())
    assert result["state"] == "failed" and "ZeroDivisionError" in result["error"]
    assert (run_dir / "iter_0/cand_0/policy.zip").exists()


def test_selection_prefers_success_over_reward():
    def res(j, success, collision=0.0, formation=0.1, time_s=20.0, reward=0.0, state="finished"):
        return {"candidate": j, "state": state, "reward_mean": reward,
                "metrics": {"success_rate": success, "collision_rate": collision, "formation_error": formation,
                            "avg_time_s": time_s, "hazard_incidents": 0.0}}

    assert choose([res(0, 0.5, reward=1e6), res(1, 0.6, reward=-1e6)]) == 1
    assert choose([res(0, 0.6, collision=0.2), res(1, 0.6, collision=0.1)]) == 1
    assert choose([res(0, 0.6, formation=0.3), res(1, 0.6, formation=0.2)]) == 1
    assert choose([res(0, 0.6, time_s=None), res(1, 0.6, time_s=30.0)]) == 1
    assert choose([res(0, 0.6), res(1, 0.6)]) == 0  # a full tie: the lower index
    assert choose([res(0, 0.9, state="failed"), res(1, 0.0)]) == 1
    assert choose([res(0, 0.9, state="failed")]) is None
    assert selection_key(res(0, 1.0)) < selection_key(res(1, 0.0))


def result(j, successes, episodes, collision=0.0, state="finished"):
    return {"candidate": j, "state": state,
            "metrics": {"success_rate": successes / episodes, "episodes": episodes, "collision_rate": collision,
                        "formation_error": 0.1, "avg_time_s": 20.0, "hazard_incidents": 0.0}}


def test_selection_ranks_by_the_wilson_lower_bound():
    # on the same episodes the bound ranks as the rate does ...
    assert choose([result(0, 16, 20), result(1, 17, 20)]) == 1
    # ... but a rate on few episodes is not trusted like one on many: 2/2 has lower bound 0.34, 85/100 0.77
    assert choose([result(0, 2, 2), result(1, 85, 100)]) == 1
    assert success_interval(result(0, 17, 20)["metrics"]) == pytest.approx(
        {"success": 0.85, "episodes": 20, "wilson_lower": 0.6396, "wilson_upper": 0.9476}, abs=1e-4)
    assert success_interval({"success_rate": 0.5}) == {"success": 0.5, "episodes": None, "wilson_lower": 0.5,
                                                       "wilson_upper": 0.5}  # no count: the rate alone


def test_selection_reason_says_whether_the_win_is_beyond_chance():
    assert selection_reason([result(0, 95, 100), result(1, 70, 100)]) == (
        "cand_0: Wilson lower bound 0.89 > upper bound 0.78 of cand_1: better beyond chance (95 %)")
    overlap = selection_reason([result(0, 16, 20), result(1, 17, 20)])
    assert overlap.startswith("intervals overlap (cand_1 [0.64, 0.95], cand_0 [0.58, 0.92] on 20 episodes)")
    assert overlap.endswith("chosen by the higher Wilson lower bound 0.64 > 0.58; the difference may be chance")
    assert selection_reason([result(0, 17, 20, collision=0.2), result(1, 17, 20, collision=0.1)]).endswith(
        "equal success, chosen by collision_rate 0.1 < 0.2 of cand_0")
    assert selection_reason([result(0, 17, 20), result(1, 17, 20)]).endswith(
        "a full tie with cand_1, chosen by the lower candidate index")
    close = [result(0, 17, 20), result(1, 17, 20)]
    close[0]["metrics"]["formation_error"], close[1]["metrics"]["formation_error"] = 0.35218, 0.35213
    assert selection_reason(close).endswith("chosen by formation_error 0.3521 < 0.3522 of cand_0")  # digits enough
    assert selection_reason([result(0, 17, 20), result(1, 1, 1, state="failed")]) == \
        "cand_0: the only trained candidate of 2"
    assert selection_reason([result(0, 1, 1, state="failed")]) == "every candidate failed"


def test_a_worse_current_version_is_sent_with_the_best_earlier_code():
    # a model asked to "keep what made an earlier version better" needs that version's code, not its weights
    from fcca_mj.design.tune import design_request
    from fcca_mj.task.scenario import load_scenario

    def record(k, successes, source):
        return {"iteration": k, "phase": "online", "scenario": "complex", "chosen": 0, "components": None,
                "candidates": [{"candidate": 0, "state": "finished"}], "reward_source": source,
                "metrics": result(0, successes, 100)["metrics"]}

    code = [GOOD.replace("10.0 *", f"{w}.0 *") for w in (3, 7, 5)]
    records = [record(0, 40, code[0]), record(1, 90, code[1]), record(2, 60, code[2])]
    cfg, scenario = tiny_config(Path("unused")), load_scenario("complex")

    def prompt(records):
        return design_request(cfg, len(records), 0, scenario, records[-1], records).messages[-1]["content"]

    text = prompt(records)
    current = text.split("## Evaluation metrics")[0]
    best = text.split("## The best version so far: iteration 1")[1].split("## The original requirements")[0]
    assert code[2].strip() in current and code[1].strip() in best and code[0].strip() not in text
    assert "The best version so far" not in prompt(records[:2])  # the current one is the best


@pytest.mark.slow
def test_llm_designer_broken_reply_then_version(tmp_path):
    with FakeLLMServer() as srv:
        srv.push(reply("Here is my reward, described in words only: reward progress, punish collisions."),
                 reply(f"Fixed:\n\n```python\n{GOOD}```\n"))
        cfg = tiny_config(tmp_path, run="llm", designer="openai", base_url=srv.openai_url, model="fake-qwen",
                          iterations=1, candidates=1)
        run = tune(cfg, root=tmp_path / "rewards")
        bodies = srv.bodies
    c = tmp_path / "rewards/llm/iter_0/cand_0"
    assert run["designer"] == {"name": "openai", "model": "fake-qwen", "is_llm": True}
    assert [a["kind"] for a in json.loads((c / "attempts.json").read_text())] == ["no_code", "ok"]
    assert "python" in (c / "attempt_0/error.txt").read_text()
    assert len(bodies) == 2 and bodies[1]["messages"][-2]["role"] == "assistant"  # the error was fed back
    assert "obs.events.collision" in (c / "reward.py").read_text()
    assert run["chosen"][0]["candidate"] == 0 and (c / "policy.zip").exists()
    validate_report(json.loads((c / "eval.json").read_text()))


def _llm_tune_args(tmp_path, srv, run="llm"):
    return ["tune", "--designer", "openai", "--base-url", srv.openai_url, "--model", "fake-qwen", "--run", run,
            "--iterations", "1", "--candidates", "1", "--total-steps", "128", "--eval-episodes", "2",
            "--workers", "1", "--timeout", "30", "--root", str(tmp_path / "rewards"),
            "--runs-root", str(tmp_path / "runs"), *TINY_CLI]


def test_a_run_whose_design_failed_on_every_attempt_exits_nonzero(tmp_path, capsys):
    with FakeLLMServer() as srv:
        srv.push(*[reply("No code, only words.")] * 3)
        rc = cli.main(_llm_tune_args(tmp_path, srv))
    err = capsys.readouterr().err
    run = json.loads((tmp_path / "rewards/llm/run.json").read_text())
    assert rc == 1 and run["state"] == "failed" and "no valid candidate" in run["error"]
    assert "no valid candidate" in err and "Traceback" not in err
    assert run["config"]["timeout"] == 30.0


@pytest.mark.slow
def test_an_api_outage_stops_the_run_and_resume_retries_the_design_step(tmp_path, capsys):
    with FakeLLMServer() as srv:  # nothing queued: every request is an HTTP 500
        rc = cli.main(_llm_tune_args(tmp_path, srv))
        err = capsys.readouterr().err
        run_dir = tmp_path / "rewards/llm"
        run = json.loads((run_dir / "run.json").read_text())
        assert rc == 1 and "HTTP 500" in err and "nothing was consumed" in err and "Traceback" not in err
        assert run["state"] == "failed" and run["iterations_done"] == 0
        assert not (run_dir / "iter_0/iteration.json").exists() and not (run_dir / "iter_0/cand_0").exists()
        srv.push(reply(f"```python\n{GOOD}```\n"))  # the API is back
        rc = cli.main(["tune", "--resume", str(run_dir)])
    assert rc == 0, capsys.readouterr().err
    run = json.loads((run_dir / "run.json").read_text())
    assert run["state"] == "finished" and run["chosen"][0]["candidate"] == 0
    assert [a["kind"] for a in json.loads((run_dir / "iter_0/cand_0/attempts.json").read_text())] == ["ok"]


def test_anthropic_without_key_fails_before_training(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("ANTHROPIC_API_KEY", raising=False)
    rc = cli.main(["tune", "--designer", "anthropic", "--run", "nokey", "--root", str(tmp_path / "rewards"),
                   "--runs-root", str(tmp_path / "runs")])
    assert rc == 2
    assert "ANTHROPIC_API_KEY" in capsys.readouterr().err
    assert not (tmp_path / "rewards").exists() and not (tmp_path / "runs").exists()


def test_config_errors(tmp_path):
    with pytest.raises(TuneError, match="unknown key 'candidate'"):
        make_tune_config(run="x", candidate=2)
    with pytest.raises(TuneError, match="n_env"):
        make_tune_config(run="x", train_overrides={"n_env": 4})
    with pytest.raises(TuneError, match="may not set seed"):
        make_tune_config(run="x", train_overrides={"seed": 1})
    with pytest.raises(TuneError, match="run name"):
        make_tune_config(run="../escape")
    with pytest.raises(TuneError, match="run.json"):
        tune(make_tune_config(run="absent"), root=tmp_path, resume=True)
    with pytest.raises(TuneError, match="replay-from"):
        tune(make_tune_config(run="r", designer="replay"), root=tmp_path)
    with pytest.raises(TuneError, match="start_policy: policy not found"):
        tune(make_tune_config(run="p", start_policy=str(tmp_path / "nowhere")), root=tmp_path)


@pytest.mark.slow
def test_start_policy_warm_starts_the_first_iteration(tmp_path, tiny_policy):
    cfg = tiny_config(tmp_path, iterations=1, candidates=1, init_iterations=0, scenario="open",
                      start_policy=str(tiny_policy))
    tune(cfg, root=tmp_path / "rewards")
    run = check_run_dir(tmp_path / "rewards" / "t", iterations=1, candidates=1)
    assert Path(run["config"]["start_policy"]) == tiny_policy.resolve()
    warm = json.loads((tmp_path / "runs" / "t" / "iter_0" / "cand_0" / "warm_start.json").read_text())
    assert warm["from"] == str(tiny_policy.resolve() / "policy.zip") and warm["fresh"] == []


@pytest.mark.slow
def test_a_version_that_never_succeeds_is_not_warm_started_from(tmp_path, monkeypatch):
    """warm_start_min_success: below it the next iteration trains from scratch (the default 0.05: a
    version without a success is not warm-started from); 0 always warm-starts, as Algorithm 2 is written."""
    real_train, init_from = tune_mod.train, {}

    def spy(tc, out, resume=False, progress=True):
        init_from[(Path(out).parent.parent.name, Path(out).parent.name)] = tc.init_from
        return real_train(tc, out, resume=resume, progress=progress)

    monkeypatch.setattr(tune_mod, "train", spy)
    logs: list[str] = []
    tune(tiny_config(tmp_path, run="strict", candidates=1, warm_start_min_success=1.0), root=tmp_path / "rewards",
         log=logs.append)
    first = json.loads((tmp_path / "rewards/strict/iter_0/iteration.json").read_text())
    assert first["metrics"]["success_rate"] < 1.0  # a 128-step policy
    assert init_from[("strict", "iter_1")] is None
    assert any("< warm_start_min_success 1.0: training from scratch" in line for line in logs)
    assert make_tune_config(run="d").warm_start_min_success == 0.05
    from fcca_mj import REWARDS

    assert resume_config(REWARDS / "scripted_demo").warm_start_min_success == 0.0  # older runs: as they ran
    assert resume_config(REWARDS / "scripted_demo").targets == {}  # and with the prompt they were asked with
    tune(tiny_config(tmp_path, run="always", candidates=1, warm_start_min_success=0.0), root=tmp_path / "rewards",
         log=logs.append)
    assert init_from[("always", "iter_1")] == str(tmp_path / "rewards/always/iter_0/cand_0/policy.zip")
    with pytest.raises(TuneError, match="warm_start_min_success"):
        tiny_config(tmp_path, warm_start_min_success=1.5)


def test_train_scenario_trains_there_and_evaluates_on_the_task(tmp_path, monkeypatch, capsys):
    """train_scenario: Algorithm 2 trains on it; Algorithm 1 keeps init_scenario; every evaluation (the
    metrics that select and are fed back) runs on `scenario`."""
    real_train, trained_on = tune_mod.train, {}

    def spy(tc, out, resume=False, progress=True):
        trained_on[Path(out).parent.name] = tc.scenario
        return real_train(tc, out, resume=resume, progress=progress)

    monkeypatch.setattr(tune_mod, "train", spy)
    crowded = tmp_path / "crowded.toml"
    crowded.write_text('base = "complex"\nn_obstacles = 9\n')
    cfg = tiny_config(tmp_path, run="crowd", candidates=1, scenario="open", train_scenario=str(crowded))
    run = tune(cfg, root=tmp_path / "rewards", log=lambda *_: None)
    assert run["config"]["train_scenario"] == str(crowded.resolve())  # stored absolute for --resume
    assert trained_on == {"iter_0": "simple", "iter_1": str(crowded.resolve())}
    rec = json.loads((tmp_path / "rewards/crowd/iter_1/iteration.json").read_text())
    assert (rec["phase"], rec["scenario"], rec["train_scenario"]) == ("online", "open", str(crowded.resolve()))
    evaluated = json.loads((tmp_path / "rewards/crowd/iter_1/cand_0/eval.json").read_text())
    assert evaluated["scenario"] == "open"
    from fcca_mj.design.report import markdown

    assert "then Algorithm 2 on `open` (trained on `crowded.toml`)" in markdown(tmp_path / "rewards/crowd",
                                                                               *load_run(tmp_path / "rewards/crowd"))
    from fcca_mj.task.scenario import ScenarioError

    with pytest.raises(ScenarioError, match="unknown scenario 'moon'"):
        tune(tiny_config(tmp_path, run="bad", train_scenario="moon"), root=tmp_path / "rewards")
    assert not (tmp_path / "rewards/bad").exists()  # refused before anything was written
    assert cli.main(["tune", "--run", "bad", "--train-scenario", "moon", "--root", str(tmp_path / "rewards")]) == 2
    assert "unknown scenario 'moon'" in capsys.readouterr().err  # the flag reaches TuneConfig


def test_warm_train_overrides_apply_only_to_the_iterations_that_warm_start(tmp_path, monkeypatch, capsys):
    real_train, seen = tune_mod.train, {}

    def spy(tc, out, resume=False, progress=True):
        seen[Path(out).parent.name] = (tc.learning_rate, tc.init_from, tc.curriculum)
        return real_train(tc, out, resume=resume, progress=progress)

    monkeypatch.setattr(tune_mod, "train", spy)
    cfg = tiny_config(tmp_path, run="warm", candidates=1, iterations=2, warm_start_min_success=0.0,
                      warm_train_overrides={"learning_rate": 1e-4})
    tune(cfg, root=tmp_path / "rewards", log=lambda *_: None)
    from fcca_mj.rl.train import TrainConfig

    defaults = TrainConfig.model_fields
    assert seen["iter_0"] == (defaults["learning_rate"].default, None, defaults["curriculum"].default)  # plain
    assert seen["iter_1"][0] == 1e-4 and seen["iter_1"][1].endswith("iter_0/cand_0/policy.zip")
    assert seen["iter_1"][2] == "none"  # a warm-started candidate already drives: no curriculum
    stored = json.loads((tmp_path / "rewards/warm/run.json").read_text())["config"]
    assert stored["warm_train_overrides"] == {"learning_rate": 1e-4}  # kept for --resume
    with pytest.raises(TuneError, match="warm_train_overrides may not set seed"):
        make_tune_config(run="x", warm_train_overrides={"seed": 3})
    assert cli.main(["tune", "--run", "bad", "--warm-train", "lr=1", "--root", str(tmp_path / "rewards")]) == 2
    assert "unknown key 'lr'" in capsys.readouterr().err  # the flag reaches TuneConfig


def test_ray_backend(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # not installed: a clear error
    with pytest.raises(TuneError, match=r"fcca-mj\[ray\]"):
        tune_mod.execute([{"candidate": 0}], make_tune_config(run="x", backend="ray"))
    seen = {}
    fake = types.SimpleNamespace(
        is_initialized=lambda: False, init=lambda address=None: seen.update(address=address),
        remote=lambda num_cpus: (lambda fn: types.SimpleNamespace(remote=lambda job: fn(job))),
        get=lambda refs: refs)
    monkeypatch.setitem(sys.modules, "ray", fake)
    monkeypatch.setenv("RAY_ADDRESS", "10.0.0.1:6379")
    monkeypatch.setattr(tune_mod, "run_candidate", lambda job: {"candidate": job["candidate"], "ran": True})
    out = tune_mod.execute([{"candidate": 0}, {"candidate": 1}], make_tune_config(run="x", backend="ray"))
    assert out == [{"candidate": 0, "ran": True}, {"candidate": 1, "ran": True}]
    assert seen["address"] == "10.0.0.1:6379"


def test_run_lock(tmp_path):
    from fcca_mj.run_lock import RunLock

    with RunLock(tmp_path, TuneError):
        assert (tmp_path / ".lock").exists()
        with pytest.raises(TuneError, match="in use"):
            RunLock(tmp_path, TuneError).__enter__()
    assert not (tmp_path / ".lock").exists()
    import socket

    (tmp_path / ".lock").write_text(f"999999999@{socket.gethostname()}\n")  # left by a killed process
    with RunLock(tmp_path, TuneError):
        pass
    assert not (tmp_path / ".lock").exists()


def test_tune_quality_benchmark_rechecks_every_version_on_the_protocol_seeds(tmp_path):
    """benchmarks/tune_quality.py --tiny --protocol-episodes 2: every chosen version and the human run
    are evaluated again on seeds 0-2 x 2 and reported in a second table."""
    import subprocess

    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "tq"
    run = subprocess.run([sys.executable, str(root / "benchmarks" / "tune_quality.py"), "--tiny",
                          "--protocol-episodes", "2", "--out", str(out)], capture_output=True, text=True, cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-2000:]
    result = json.loads((out / "tune_quality.json").read_text())
    assert len(result["per_iteration"]) == 2 and all("protocol" in r for r in result["per_iteration"])
    assert "protocol" in result["human"] and result["human"]["stop_reason"]
    for name, label in (("protocol_iter_1.json", "ppo:scripted_goal_only_complex_s0/iter_1/cand_0"),
                        ("protocol_human.json", "ppo:human")):
        report = json.loads((out / name).read_text())
        assert report["controller"] == label and report["seeds"] == [0, 1, 2]
        assert report["metrics"]["episodes"] == 6
    assert "seeds 0, 1, 2 x 2 episodes" in (out / "tune_quality.md").read_text()


def test_tune_quality_reuses_only_a_human_run_the_budget_never_bound(tmp_path, monkeypatch):
    """--human-run: a finished run with the benchmark's config but for the budget counts only if the
    plateau rule stopped it before this budget (the budget then never acted on it)."""
    import importlib

    from fcca_mj import REWARDS
    from fcca_mj.rl.train import make_config

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "benchmarks"))
    same_human_run = importlib.import_module("tune_quality").same_human_run

    def config(**kw):
        return make_config(**{"reward": str(REWARDS / "human"), "scenario": "complex", "seed": 0, **TINY, **kw})

    run = tmp_path / "human"
    run.mkdir()
    (run / "config.json").write_text(json.dumps(config(total_steps=1000).model_dump()))
    (run / "status.json").write_text(json.dumps({"state": "finished", "env_steps": 600, "stop_reason": "plateau"}))
    assert same_human_run(run, config(total_steps=2000))["env_steps"] == 600
    with pytest.raises(SystemExit, match="not stopped by the plateau rule before this run's 500 steps"):
        same_human_run(run, config(total_steps=500))
    with pytest.raises(SystemExit, match="config differs in seed"):
        same_human_run(run, config(total_steps=2000, seed=1))
    (run / "status.json").write_text(json.dumps({"state": "finished", "env_steps": 1000, "stop_reason": "budget"}))
    assert same_human_run(run, config(total_steps=1000))["env_steps"] == 1000  # the same budget: the same run
    with pytest.raises(SystemExit, match="not stopped by the plateau rule"):
        same_human_run(run, config(total_steps=2000))
    (run / "status.json").write_text(json.dumps({"state": "interrupted", "env_steps": 300}))
    with pytest.raises(SystemExit, match="not a finished training run"):
        same_human_run(run, config(total_steps=1000))
