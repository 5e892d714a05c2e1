"""One meaning per flag: --seed/--episode pick the same episode everywhere; light commands import light modules."""

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from fcca_mj.cli import build_parser, main
from fcca_mj.scenario import ScenarioConfig, ScenarioError, episode_seed, load_scenario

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
        for argv in (["--help"], ["render", "--help"], ["train", "--help"]):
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
