"""Every bad input is one clear line on stderr and exit code 2, never a traceback."""

import os

import pytest

from fcca_mj import REWARDS
from fcca_mj.cli import main


def _run(capsys, *argv):
    code = main(list(argv))
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return code, err


def _scenario_file(tmp_path, name, content):
    path = tmp_path / name
    if content is None:
        path.mkdir()
    else:
        path.write_bytes(content)
    return str(path)


@pytest.mark.parametrize("name, content, message", [
    ("broken.toml", b"n_obstacles = [1,\n", "invalid TOML"),
    ("broken.yaml", b"n_obstacles: [1, 2\ndt: 0.1\n", "invalid YAML at line"),
    ("binary.toml", bytes(range(256)) * 4, "not UTF-8 text"),
    ("folder.toml", None, "not a file"),
    ("overflow.toml", b"time_limit = 1e308\ndt = 1e-300\n", "time_limit / dt must give 1 to 100000 decisions"),
    ("inf.yaml", b"arena_half: .inf\n", "arena_half must be finite"),
])
def test_bad_scenario_files_are_one_line(tmp_path, capsys, name, content, message):
    path = _scenario_file(tmp_path, name, content)
    code, err = _run(capsys, "rollout", "--scenario", path, "--episodes", "1", "--quiet")
    assert code == 2 and message in err and path in err and len(err.strip().splitlines()) == 1, err
    code, err = _run(capsys, "train", "--scenario", path, "--out", str(tmp_path / "run"), "--quiet")
    assert code == 2 and message in err and not (tmp_path / "run").exists()


@pytest.mark.parametrize("content", [b"", b"PK\x03\x04\x14\x00 cut short", os.urandom(2048)])
def test_a_bad_policy_zip_is_one_line(tmp_path, capsys, content):
    bad = tmp_path / "policy.zip"
    bad.write_bytes(content)
    code, err = _run(capsys, "eval", "--policy", str(bad), "--scenario", "open", "--episodes", "1", "--quiet")
    assert code == 2 and f"policy {bad} cannot be loaded" in err
    code, err = _run(capsys, "train", "--reward", str(REWARDS / "goal_only"), "--scenario", "open", "--init-from",
                     str(bad), "--out", str(tmp_path / "run"), "--quiet")
    assert code == 2 and f"policy {bad} cannot be loaded" in err and not (tmp_path / "run").exists()


def test_out_under_a_regular_file_is_one_line(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    code, err = _run(capsys, "train", "--reward", str(REWARDS / "goal_only"), "--scenario", "open", "--out",
                     str(tmp_path / "file" / "run"), "--quiet")
    assert code == 2 and "cannot create the run directory" in err


@pytest.mark.parametrize("command", [["eval", "--controller", "scripted"], ["rollout"]])
@pytest.mark.parametrize("n_envs", ["0", "-2"])
def test_zero_or_negative_env_counts_are_refused(capsys, command, n_envs):
    code, err = _run(capsys, *command, "--scenario", "open", "--episodes", "1", "--n-envs", n_envs, "--quiet")
    assert code == 2 and "--n-envs must be a positive integer" in err


def test_a_binary_reward_file_is_one_line(tmp_path, capsys):
    (tmp_path / "reward.py").write_bytes(b"\xff\xfe\x00binary")
    code, err = _run(capsys, "train", "--reward", str(tmp_path), "--scenario", "open", "--out",
                     str(tmp_path / "run"), "--quiet")
    assert code == 2 and "not UTF-8 text" in err and not (tmp_path / "run").exists()


@pytest.mark.parametrize("argv, message", [
    (["train", "--n-epochs", "0"], "train config: field 'n_epochs': Input should be greater than 0"),
    (["train", "--set", "epochs=3"], "train config: unknown key 'epochs'"),
    (["train", "--n-envs", "4", "--set", "n_envs=8"], "--n-envs and --set n_envs=... both set n_envs"),
    (["tune", "--run", "x", "--eta", "2"], "tune config: field 'eta': Input should be less than or equal to 1"),
])
def test_bad_config_options_are_one_line(tmp_path, capsys, argv, message):
    out = ["--out", str(tmp_path / "run")] if argv[0] == "train" else ["--root", str(tmp_path / "tune")]
    code, err = _run(capsys, *argv, *out)
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1, err
    assert list(tmp_path.iterdir()) == []
