"""Package data and where products go: shipped names resolve to the package's copy from any directory,
a local path wins, run products default to runs/ in the current directory; version and registration."""

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from fcca_mj import MODELS, PROMPTS, REWARDS, cli, shipped
from fcca_mj.design.tune import make_tune_config, rewards_root, runs_root
from fcca_mj.rl.train import make_config, resolve_policy


def test_the_data_folders_are_package_data():
    assert (MODELS / "arena" / "scene.xml").is_file() and (PROMPTS / "initial.md").is_file()
    assert (REWARDS / "human" / "reward.py").is_file()


def test_a_shipped_name_resolves_to_the_package_copy_where_no_such_path_exists(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert shipped("rewards/human") == shipped("human") == REWARDS / "human"
    assert make_config(reward="rewards/goal_only").reward == str(REWARDS / "goal_only")
    assert resolve_policy("rewards/human/policy.zip") == REWARDS / "human" / "policy.zip"
    assert resolve_policy("rewards/progress_safe/policy.zip") == REWARDS / "progress_safe" / "policy.zip"
    assert shipped("rewards/no_such_reward") == Path("rewards/no_such_reward")  # the error names what was given


def test_a_path_in_the_current_directory_wins_over_the_shipped_one(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "rewards" / "human").mkdir(parents=True)
    (tmp_path / "rewards" / "human" / "reward.py").write_text("def compute_reward(obs):\n    return 0.0, {}\n")
    assert shipped("rewards/human") == Path("rewards/human")
    assert make_config(reward="rewards/human").reward == "rewards/human"


def test_run_products_default_to_runs_in_the_current_directory(monkeypatch):
    monkeypatch.delenv("FCCA_REWARDS_DIR", raising=False)
    monkeypatch.delenv("FCCA_RUNS_DIR", raising=False)
    assert rewards_root() == Path("runs/tune")
    assert runs_root(make_tune_config(run="x")) == Path("runs/train")
    assert cli.build_parser().parse_args(["compare", "a.json"]).out == str(Path("runs/comparison"))


def test_version_is_the_installed_one(capsys):
    with pytest.raises(SystemExit) as stop:
        cli.main(["--version"])
    assert stop.value.code == 0
    version = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())["project"]["version"]
    assert capsys.readouterr().out.strip() == f"fcca-mj {version}"


def test_import_registers_the_env_without_loading_the_simulator():
    code = ("import sys, fcca_mj, gymnasium; assert 'fcca_mj/FCCA-v0' in gymnasium.registry; "
            "print(sorted(m for m in ('mujoco', 'torch', 'fcca_mj.task.env') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
