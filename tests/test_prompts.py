"""Prompt templates: every one renders with exactly its placeholders; prompt and code cannot drift."""

from __future__ import annotations

import dataclasses

import pytest

from fcca_mj import PROMPTS
from fcca_mj.design import prompts
from fcca_mj.task.observe import OBS_CLASSES

EXPECTED = {"system", "task", "observation", "output_format", "initial", "feedback", "execution_error"}


def test_one_template_per_stage():
    assert EXPECTED <= set(prompts.template_names())


@pytest.mark.parametrize("name", sorted(p.stem for p in PROMPTS.glob("*.md")))
def test_every_template_renders_with_exactly_its_placeholders(name):
    wanted = prompts.placeholders(name)
    values = {k: f"<<{k}>>" for k in wanted}
    text = prompts.render(name, **values)
    for k in wanted:
        assert f"<<{k}>>" in text and f"{{{k}}}" not in text
    if wanted:
        missing = dict(values)
        missing.pop(sorted(wanted)[0])
        with pytest.raises(prompts.PromptError, match="missing"):
            prompts.render(name, **missing)
    with pytest.raises(prompts.PromptError, match="unused"):
        prompts.render(name, **values, not_a_placeholder="x")


def test_render_names_missing_and_unused(tmp_path):
    (tmp_path / "t.md").write_text("a {x} b {y} {{literal}}")
    assert prompts.placeholders("t", directory=tmp_path) == {"x", "y"}
    assert prompts.render("t", directory=tmp_path, x=1, y="2").strip() == "a 1 b 2 {literal}"
    with pytest.raises(prompts.PromptError, match=r"missing value\(s\) for y"):
        prompts.render("t", directory=tmp_path, x=1)
    with pytest.raises(prompts.PromptError, match=r"unused value\(s\) z"):
        prompts.render("t", directory=tmp_path, x=1, y=2, z=3)
    (tmp_path / "bad.md").write_text("a {x:>3} b")
    with pytest.raises(prompts.PromptError, match="plain name"):
        prompts.placeholders("bad", directory=tmp_path)
    (tmp_path / "brace.md").write_text("dict {")
    with pytest.raises(prompts.PromptError, match="literal braces"):
        prompts.placeholders("brace", directory=tmp_path)
    with pytest.raises(prompts.PromptError, match="no prompt template"):
        prompts.load_template("nope", directory=tmp_path)
    with pytest.raises(prompts.PromptError, match="bad template name"):
        prompts.load_template("../x")


def test_observation_prompt_shows_every_field_of_every_observation_class():
    text = prompts.observation_prompt()
    assert "compute_reward(obs)" in text
    for cls in OBS_CLASSES:
        assert f"class {cls.__name__}" in text
        for f in dataclasses.fields(cls):
            assert f.name in text, f"{cls.__name__}.{f.name} missing from the observation prompt"


def test_task_prompt_has_the_priorities_and_the_scenario_numbers():
    text = prompts.task_prompt()
    order = [text.index(s) for s in ("1. Avoid obstacles", "2. Keep the triangle", "3. Reach the destination",
                                     "4. Keep a steady velocity", "5. Take the shortest time")]
    assert order == sorted(order)
    for s in ("3 Mecanum robots", "20 m x 20 m", "10 Hz", "30 s", "edge 2 m", "1.25 m/s"):
        assert s in text, s


def test_target_levels_are_stated_by_requirement_and_marked_in_the_metrics():
    targets = {"formation_error": 0.03, "collision_rate": 0.03, "hazard_steps": 1.0, "success_rate": 0.95,
               "avg_time_s": 11.4}
    text = prompts.task_prompt(targets=targets)
    lines = ["- requirement 1: collision_rate <= 0.03, hazard_steps <= 1", "- requirement 2: formation_error <= 0.03",
             "- requirement 3: success_rate >= 0.95", "- requirement 5: avg_time_s <= 11.4"]
    order = [text.index(line) for line in lines]
    assert order == sorted(order) and text.index("5. Take the shortest time") < order[0]
    assert prompts.task_prompt(targets={}) == prompts.task_prompt()  # none set: the task as before the option
    assert "target level" not in prompts.task_prompt()

    table = prompts.metrics_table({"success_rate": 0.97, "collision_rate": 0.04, "formation_error": 0.03,
                                   "avg_time_s": None, "avg_accel": 0.5}, targets)
    assert "| metric | value | target | meaning |" in table
    assert "| success_rate | 0.97 | >= 0.95: met |" in table and "| collision_rate | 0.04 | <= 0.03: not met |" in table
    assert "| formation_error | 0.03 | <= 0.03: met |" in table  # the level itself counts as met
    assert "| avg_time_s | n/a | <= 11.4: not met |" in table  # no arrival: not met
    assert "| avg_accel | 0.5 |  |" in table  # no target set
    assert "target" not in prompts.metrics_table({"success_rate": 0.97})
    fb = prompts.feedback_prompt(iteration=1, metrics={"success_rate": 0.97}, components=None, history=[],
                                 reward_source="x = 1", targets=targets)
    assert "| success_rate | 0.97 | >= 0.95: met |" in fb and lines[1] in fb


def test_stage_prompts():
    initial = prompts.initial_prompt()
    assert "most convergent objective" in initial and "reaching the destination" in initial
    assert "```python" in initial and "Do not write any `import` statement" in initial
    assert "class RewardObs" in initial and "1. Avoid obstacles" in initial

    history = [{"iteration": 0, "metrics": {"success_rate": 0.1, "collision_rate": 0.5}, "weights": {"goal": 1.0}},
               {"iteration": 1, "candidate": 2, "metrics": {"success_rate": 0.4}, "components": ["goal", "collision"],
                "note": "best | so far"}]
    fb = prompts.feedback_prompt(iteration=2, metrics={"success_rate": 0.55, "collision_rate": 0.2, "avg_time_s": None,
                                                       "episodes": 20},
                                 components={"goal": {"mean": 0.5, "std": 0.1}, "collision": {"mean": -1.25}},
                                 history=history, reward_source="def compute_reward(obs):\n    return 0, {}\n")
    assert "Iteration 2" in fb and "20 evaluation episodes" in fb
    assert "| success_rate | 0.55 |" in fb and "| avg_time_s | n/a |" in fb
    assert "| goal | 0.5 | 0.1 |" in fb and "| collision | -1.25 | n/a |" in fb
    assert "components on the evaluation episodes" in fb  # where tune measures them, not "during training"
    assert "| 0 |" in fb and "goal=1" in fb and "goal, collision" in fb and "best \\| so far" in fb  # all of history
    assert "1. Avoid obstacles" in fb  # the requirements restated
    assert "class RewardObs" in fb and "min_obstacle_distance" in fb  # and what obs holds: a new chat knows nothing else
    assert "def compute_reward(obs):" in fb
    assert "(no earlier iterations)" in prompts.history_table([])

    err = prompts.execution_error_prompt("RewardRejected: line 3: imports are not allowed")
    assert "line 3: imports are not allowed" in err and "corrected version" in err


def test_the_reply_rules_name_what_the_checker_refuses():
    # a model that follows the stated rules must not be refused: a helper named `_finite` was (rule no-private)
    # while the rules spoke only of double underscores
    from fcca_mj.design.reward_api import RewardRejected, compile_reward

    with pytest.raises(RewardRejected) as info:
        compile_reward("def _finite(x):\n    return x\n\ndef compute_reward(obs):\n"
                       "    return _finite(obs.agent.speed), {}\n")
    assert info.value.rule == "no-private"
    assert "start with an underscore" in prompts.output_format_prompt()
