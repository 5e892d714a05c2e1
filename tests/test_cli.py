"""One meaning per flag: --seed/--episode pick the same episode everywhere; light commands import light modules."""

import json
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from fcca_mj import REWARDS
from fcca_mj.cli import build_parser, main
from fcca_mj.config import DEFAULT_TARGETS, TrainConfig, TuneConfig
from fcca_mj.task.scenario import ScenarioConfig, ScenarioError, episode_seed, load_scenario

ROOT = Path(__file__).resolve().parent.parent
# gymnasium is not in the list: `import fcca_mj` registers fcca_mj/FCCA-v0 with it (about 0.5 s of import),
# so that gymnasium.make works after importing the package; the env itself loads MuJoCo only when made
HEAVY = ("torch", "mujoco", "stable_baselines3", "matplotlib")


def _loaded_after(code: str) -> list[str]:
    """The HEAVY modules a fresh interpreter holds after running `code` (from the checkout under test)."""
    script = textwrap.dedent(code) + f"\nimport json, sys\nprint(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))"
    res = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_importing_the_cli_and_help_load_no_heavy_module():
    assert _loaded_after("import fcca_mj.cli") == []
    loaded = _loaded_after("""
        import contextlib, io
        from fcca_mj.cli import main
        for argv in (["--help"], ["render", "--help"], ["train", "--help"], ["tune", "--help"]):
            with contextlib.redirect_stdout(io.StringIO()):
                try:
                    main(argv)
                except SystemExit:
                    pass
        with contextlib.redirect_stdout(io.StringIO()):
            assert main(["scenario", "show", "complex", "--seed", "1", "--episode", "2"]) == 0
        """)
    assert loaded == []


def test_one_default_tier_everywhere():
    parser = build_parser()
    for argv in (["eval", "--controller", "scripted"], ["rollout"], ["render", "--controller", "scripted"]):
        assert parser.parse_args(argv).tier == "planar", argv


@pytest.fixture
def sampled(monkeypatch):
    """Every episode any command samples, in order."""
    seen = []
    original = ScenarioConfig.sample

    def sample(self, seed):
        ep = original(self, seed)
        seen.append(ep)
        return ep

    monkeypatch.setattr(ScenarioConfig, "sample", sample)
    return seen


def _same(a, b) -> bool:
    return all(np.array_equal(getattr(a, f), getattr(b, f))
               for f in ("starts", "goals", "obstacle_start", "obstacle_end", "obstacle_speed"))


def test_show_render_and_eval_select_the_same_episode(tmp_path, sampled, capsys):
    short = tmp_path / "short.toml"  # 10 decisions per episode: eval runs whole episodes
    short.write_text('base = "complex"\ntime_limit = 1.0\n')
    seed, k = 1, 2

    assert main(["scenario", "show", str(short), "--seed", str(seed), "--episode", str(k),
                 "--out", str(tmp_path / "layout.png")]) == 0
    assert (tmp_path / "layout.png").stat().st_size > 0 and f"episode seed {episode_seed(seed, k)}" in capsys.readouterr().out
    shown = sampled[-1]
    sampled.clear()
    assert main(["render", "--controller", "scripted", "--scenario", str(short), "--seed", str(seed), "--episode",
                 str(k), "--trajectory", str(tmp_path / "traj.png"), "--max-steps", "1", "--quiet"]) == 0
    rendered = sampled[0]
    sampled.clear()
    assert main(["eval", "--controller", "scripted", "--scenario", str(short), "--seeds", str(seed), "--episodes",
                 str(k + 1), "--n-envs", str(k + 1), "--quiet"]) == 0
    evaluated = sampled[k]  # the first reset draws episodes 0..k in order

    assert shown.seed == rendered.seed == evaluated.seed == episode_seed(seed, k)
    assert _same(shown, rendered) and _same(shown, evaluated)
    cfg = load_scenario(short)
    assert _same(shown, cfg.eval_episode(seed, k)) and not _same(shown, cfg.eval_episode(seed, k + 1))
    assert not _same(shown, cfg.sample(seed))  # a raw seed is not an evaluation episode


@pytest.mark.parametrize("argv, message", [
    (["render", "--controller", "scripted", "--out", "{tmp}/clip.gif"], "give a .mp4 path"),
    (["render", "--controller", "scripted", "--out", "{tmp}/clip"], "give a .mp4 path"),
    (["render", "--controller", "scripted", "--trajectory", "{tmp}/traj.txt"], "--trajectory"),
    (["render", "--controller", "scripted", "--episode", "-1", "--out", "{tmp}/clip.mp4"], "--episode must be 0"),
    (["scenario", "show", "complex", "--out", "{tmp}/layout.docx"], "end it in .png"),
    (["scenario", "show", "complex", "--episode", "-3"], "--episode must be 0"),
])
def test_bad_outputs_and_episodes_are_one_line(tmp_path, capsys, argv, message):
    code = main([a.format(tmp=tmp_path) for a in argv])
    err = capsys.readouterr().err
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert list(tmp_path.iterdir()) == []


def test_episode_seed_refuses_indices_that_alias_other_seeds():
    assert episode_seed(0, 1_000_002) != episode_seed(1, 0)
    with pytest.raises(ScenarioError, match="episode index"):
        episode_seed(0, 1_000_003)
    with pytest.raises(ScenarioError, match="episode index"):
        episode_seed(1, -1)


# the config fields each command has an option for: train all of TrainConfig, tune all of TuneConfig but the two
# override dicts (--train and --warm-train KEY=VALUE fill those)
EXPOSED = {"train": (TrainConfig, set(TrainConfig.model_fields)),
           "tune": (TuneConfig, set(TuneConfig.model_fields) - {"train_overrides", "warm_train_overrides", "targets"})}


def _help(capsys, command: str) -> str:
    """`fcca-mj <command> --help` with all whitespace removed, so that line wrapping does not matter."""
    with pytest.raises(SystemExit):
        main([command, "--help"])
    return "".join(capsys.readouterr().out.split())


def _default_text(name: str, field) -> str | None:
    if field.is_required() or field.default is None:
        return None
    if name == "reward":  # the shipped copy, by the name that finds it from any directory
        assert field.default == str(REWARDS / "human")
        return "rewards/human"
    if isinstance(field.default, bool):
        return str(field.default).lower()
    return f"{field.default:g}" if isinstance(field.default, float) else str(field.default)  # 1/3: 0.333333


@pytest.mark.parametrize("command", sorted(EXPOSED))
def test_help_shows_every_config_option_with_its_default_once(capsys, command):
    model, exposed = EXPOSED[command]
    text = _help(capsys, command)
    for name in sorted(exposed):
        field = model.model_fields[name]
        assert field.description, f"{model.__name__}.{name} has no description for its --help"
        shown = _default_text(name, field)
        said = field.description.count("default:")
        if shown is None:  # None or required: the description says what leaving it out means
            assert said == (0 if field.is_required() else 1), (name, field.description)
            entry = "".join(field.description.split())
        else:
            assert said == 0, f"{name}: the default is shown once, by the option, not in its description"
            entry = "".join(f"{field.description} (default: {shown})".split())
        flag = "--" + name.replace("_", "-")
        assert re.search(re.escape(flag) + ".{0,60}?" + re.escape(entry), text), (command, name, entry)


def test_train_options_and_set_reach_the_config(tmp_path, monkeypatch):
    seen = []
    monkeypatch.setattr("fcca_mj.rl.train.train", lambda cfg, out, **kw: seen.append(cfg) or {"state": "finished"})
    argv = ["train", "--reward", str(REWARDS / "goal_only"), "--scenario", "open", "--total-steps", "4096",
            "--seed", "3", "--n-epochs", "3", "--learning-rate", "1e-4", "--target-kl", "0.02", "--no-end-on-collision",
            "--bounded-mean", "--critic-input", "global", "--set", "hidden=64", "--set", "curriculum=none",
            "--out", str(tmp_path / "run"), "--quiet"]
    assert main(argv) == 0
    given = {"reward": str(REWARDS / "goal_only"), "scenario": "open", "total_steps": 4096, "seed": 3, "n_epochs": 3,
             "learning_rate": 1e-4, "target_kl": 0.02, "end_on_collision": False, "bounded_mean": True,
             "critic_input": "global", "hidden": 64, "curriculum": "none"}
    assert seen[0].model_dump() == {**TrainConfig().model_dump(), **given}  # the rest keep the config's defaults


def test_tune_options_reach_the_config(tmp_path, monkeypatch):
    seen = []
    monkeypatch.setattr("fcca_mj.design.tune.tune", lambda cfg, **kw: seen.append(cfg) or {"state": "finished"})
    argv = ["tune", "--run", "demo", "--designer", "manual", "--model", "my chat", "--candidates", "2", "--eta", "0.5",
            "--train-scenario", "dense", "--workers", "2", "--warm-start-min-success", "0", "--train", "n_envs=4",
            "--warm-train", "learning_rate=1e-4", "--root", str(tmp_path)]
    assert main(argv) == 0
    given = {"run": "demo", "designer": "manual", "model": "my chat", "candidates": 2, "eta": 0.5,
             "train_scenario": "dense", "workers": 2, "warm_start_min_success": 0.0,
             "train_overrides": {"n_envs": 4}, "warm_train_overrides": {"learning_rate": 1e-4}}
    assert seen[0].model_dump() == {**TuneConfig(run="demo").model_dump(), **given}
    # --target changes one default level; --no-targets states none; the two together are refused
    assert main(["tune", "--run", "t", "--target", "formation_error=0.05", "--root", str(tmp_path)]) == 0
    assert seen[1].targets == {**DEFAULT_TARGETS, "formation_error": 0.05}
    assert main(["tune", "--run", "t", "--no-targets", "--root", str(tmp_path)]) == 0
    assert seen[2].targets == {}
    assert main(["tune", "--run", "t", "--no-targets", "--target", "success_rate=0.9"]) == 2
    assert main(["tune", "--run", "t", "--target", "episodes=10"]) == 2  # no requirement is measured by it
