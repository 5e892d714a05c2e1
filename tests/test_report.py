"""`fcca-mj report` on a run directory built by hand (no training): the weights side by side, read
with `ast` and never run; relative links that resolve; the success intervals; the figure."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from urllib.parse import unquote

from fcca_mj import REWARDS
from fcca_mj.design.report import terms_of, write_report

TEMPLATE_LIKE = """\
raise SystemExit("a reward file is parsed by the report, never run")
WEIGHTS = {{"goal": {goal}, "collision": {collision}, "progress": 10.0}}


def compute_reward(obs):
    return 0.0 * obs.agent.speed, {{}}
"""
NO_WEIGHTS = """\
def compute_reward(obs):
    progress = obs.previous.goal_distance - obs.agent.goal_distance
    return progress, {"progress": progress}
"""


def metrics(success: float, episodes: int = 20, collision: float = 0.1, time_s: float | None = 20.0) -> dict:
    return {"success_rate": success, "collision_rate": collision, "hazard_incidents": 0.2, "formation_error": 0.1,
            "formation_error_sum": 10.0, "avg_time_s": time_s, "avg_accel": 0.3, "episodes": episodes}


def make_run(root: Path) -> Path:
    run_dir = root / "rewards" / "hand"
    versions = [  # iteration -> (chosen source, its components, candidates' success rates)
        (TEMPLATE_LIKE.format(goal=10.0, collision=0.0), None, [0.3]),
        (TEMPLATE_LIKE.format(goal=10.0, collision=75.0), None, [0.7, 0.55]),
        (NO_WEIGHTS, {"progress": {}, "(total)": {}}, [0.85, 0.8]),
    ]
    for k, (source, components, rates) in enumerate(versions):
        for j, rate in enumerate(rates):
            c = run_dir / f"iter_{k}" / f"cand_{j}"
            c.mkdir(parents=True)
            (c / "reward.py").write_text(source if j == 0 else source.replace("10.0", "11.0"))
            (c / "response.md").write_text(f"reply {k}/{j}\n\n```python\n{source}```\n")
        cands = [{"candidate": j, "state": "finished", "error": None, "metrics": metrics(rate)}
                 for j, rate in enumerate(rates)]
        rec = {"iteration": k, "phase": "init" if k == 0 else "online", "scenario": "simple" if k == 0 else "complex",
               "chosen": 0, "candidates": cands, "metrics": metrics(rates[0]), "components": components,
               "reward_source": source, "env_steps": 1000, "train_dir": None,
               "selection_reason": f"reason of iteration {k}"}
        (run_dir / f"iter_{k}" / "iteration.json").write_text(json.dumps(rec))
    cfg = {"iterations": 3, "candidates": 2, "total_steps": 1000, "init_scenario": "simple", "init_iterations": 1,
           "eta": 0.8, "scenario": "complex", "train_scenario": None, "eval_episodes": 20, "seed": 0, "tier": "planar"}
    (run_dir / "run.json").write_text(json.dumps({"run": "hand", "state": "finished", "config": cfg,
                                                  "designer": {"name": "manual", "model": "web", "is_llm": True}}))
    return run_dir


def make_baseline(root: Path) -> Path:
    human = root / "runs" / "human"
    human.mkdir(parents=True)
    (human / "train_log.csv").write_text("env_steps,train_return,eval_success\n500,1.0,0.2\n1000,2.0,0.6\n")
    (human / "eval.json").write_text(json.dumps({"scenario": "complex", "episodes": 100, "seeds": [0],
                                                 "env_steps": 1000, "metrics": metrics(0.8, episodes=100)}))
    (root / "human_reward.py").write_text('WEIGHTS = {"goal": 100.0, "avoidance": 100.0}\n\n'
                                          "def compute_reward(obs):\n    return 0.0, {}\n")
    (human / "config.json").write_text(json.dumps({"reward": str(root / "human_reward.py")}))
    return human


def links(md: str) -> list[str]:
    return re.findall(r"\]\(([^)]+)\)", md)


def test_report_weights_links_and_figure(tmp_path):
    run_dir, human = make_run(tmp_path), make_baseline(tmp_path)
    out = tmp_path / "report_out"  # elsewhere than the run: the links must still resolve
    paths = write_report(run_dir, baseline=human, out=out)
    md = paths["report"].read_text()
    # Table I with the success interval: 17/20 -> [0.640, 0.948]; the baseline's 80/100 -> [0.711, 0.867]
    assert "| 2 | online | complex | 0 (2/2 ok) | 0.850 [0.640, 0.948] |" in md
    assert "| baseline `human` | - | complex | 100 ep x seeds [0] | 0.800 [0.711, 0.867] |" in md
    # the weights side by side: one row per chosen version, one column per term
    table = md.split("## Reward terms and weights per version")[1].split("## Every candidate")[0]
    header = next(line for line in table.splitlines() if line.startswith("| iteration"))
    assert header == ("| iteration | reward | reply | `goal` | `collision` | `progress` | `avoidance` |")
    rows = [line for line in table.splitlines() if line.startswith("| ") and line != header]
    assert rows[0].endswith("| 10 | 0 | 10 | - |") and rows[1].endswith("| 10 | 75 | 10 | - |")
    assert rows[2].endswith("| - | - | x | - |")  # no WEIGHTS: the terms it returns
    assert rows[3].startswith("| baseline `human` |") and rows[3].endswith("| 100 | - | - | 100 |")
    # every link is relative and points at the file it names
    targets = links(md)
    assert len(targets) == 3 * 2 + 1 + 5 * 2  # chosen versions (reward + reply), the human reward, every candidate
    for target in targets:
        assert not os.path.isabs(unquote(target)), target
        assert (out / unquote(target)).resolve().is_file(), target
    assert "(../rewards/hand/iter_1/cand_0/reward.py)" in md and "(../rewards/hand/iter_1/cand_1/response.md)" in md
    assert "- iteration 1: reason of iteration 1" in md
    for name in ("metrics", "reward_curves"):
        assert paths[name].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # under the run (the default), the links are short
    paths_here = write_report(run_dir)
    assert paths_here["report"].parent == run_dir / "report"
    md_here = paths_here["report"].read_text()
    assert "[reward.py](../iter_0/cand_0/reward.py)" in md_here
    assert "[response.md](../iter_2/cand_1/response.md)" in md_here


def test_report_of_a_shipped_run_goes_under_runs_not_into_the_package(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no rewards/ here: the name is the shipped run's
    shipped_files = {p: p.stat().st_mtime_ns for p in (REWARDS / "scripted_demo").rglob("*")}
    paths = write_report("rewards/scripted_demo")
    assert paths["report"] == Path("runs") / "report" / "scripted_demo" / "report.md"
    assert "[reward.py](" in paths["report"].read_text()
    assert {p: p.stat().st_mtime_ns for p in (REWARDS / "scripted_demo").rglob("*")} == shipped_files


def test_terms_are_read_without_running_the_file():
    # the file raises SystemExit at the top: only ast reads it
    assert terms_of(TEMPLATE_LIKE.format(goal=1, collision=2), None) == {"goal": 1.0, "collision": 2.0,
                                                                         "progress": 10.0}
    assert terms_of(NO_WEIGHTS, {"progress": {}, "(total)": {}}) == {"progress": None}
    assert terms_of("WEIGHTS = {'goal': some_call()}\n", None) is None  # not a literal: not guessed
    assert terms_of("def broken(:\n", {}) is None


def test_reward_curves_name_what_is_missing(tmp_path):
    """A chosen version's curve comes from its cand_<j>/train_log.csv; the others are named, on stdout and in the
    figure, never left as an empty plot."""
    import matplotlib.pyplot as plt

    run_dir = make_run(tmp_path)
    (run_dir / "iter_1" / "cand_0" / "train_log.csv").write_text("env_steps,train_return,eval_success\n500,1,0.1\n")
    (run_dir / "iter_2" / "cand_0" / "train_log.csv").write_text("env_steps,train_return,eval_success\n")
    said, texts = [], []
    real_savefig = plt.Figure.savefig

    def savefig(fig, *a, **k):  # every text the figure shows
        texts.extend(t.get_text() for t in fig.findobj(plt.Text))
        return real_savefig(fig, *a, **k)

    plt.Figure.savefig, saved = savefig, plt.Figure.savefig
    try:
        write_report(run_dir, out=tmp_path / "out", log=said.append)
    finally:
        plt.Figure.savefig = saved
    assert len(said) == 2 and all(s.startswith("reward_curves.png: ") for s in said)
    assert "iter 0 (cand 0, simple)" in said[0] and "iter_0/cand_0/train_log.csv (not found)" in said[0]
    assert "iter 2 (cand 0, complex)" in said[1] and "(no rows)" in said[1]
    shown = "\n".join(texts)
    assert "iter 1 (cand 0, complex)" in shown  # the curve drawn, in the legend
    assert "(not found)" in shown and "(no rows)" in shown
    for k in (1, 2):  # nothing at all to draw: the figure says so
        (run_dir / f"iter_{k}" / "cand_0" / "train_log.csv").unlink()
    said.clear()
    write_report(run_dir, out=tmp_path / "out", log=said.append)
    assert len(said) == 3
