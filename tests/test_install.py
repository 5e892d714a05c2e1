"""fcca-mj as a library: a wheel of this checkout, installed into a fresh venv, works from any directory.

Offline: the wheel is built without build isolation and installed with --no-deps; the venv sees the
dependencies (torch, mujoco, ...) of the interpreter running the tests through a .pth file, but not its
fcca_mj (an editable install is a finder that only a site directory's own .pth files start).
"""

from __future__ import annotations

import json
import os
import shutil
import site
import subprocess
import sys
import tomllib
import venv
from pathlib import Path

import pytest

CHECKOUT = Path(__file__).resolve().parents[1]
TINY = {"n_envs": 2, "n_steps": 64, "batch_size": 128, "n_epochs": 1, "eval_every": 10**6, "eval_episodes": 1,
        "final_eval_episodes": 1}


def copy_sources(dest: Path) -> None:
    """The checkout's files that git does not ignore (so no local run products), else the tree minus them."""
    try:
        listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                                cwd=CHECKOUT, capture_output=True, check=True).stdout.decode().split("\0")
    except (OSError, subprocess.CalledProcessError):  # not a git checkout
        shutil.copytree(CHECKOUT, dest, symlinks=True, ignore=shutil.ignore_patterns(
            ".git", ".venv", "runs", "build", "dist", "*.egg-info", "__pycache__", ".pytest_cache"))
        return
    for name in filter(None, listed):
        src, dst = CHECKOUT / name, dest / name
        dst.parent.mkdir(parents=True, exist_ok=True)
        if src.is_symlink():
            os.symlink(os.readlink(src), dst)
        elif src.is_file():  # a tracked file deleted in the working tree is not there
            shutil.copy2(src, dst)


def run(cmd: list, cwd: Path, env: dict) -> str:
    proc = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True)
    assert proc.returncode == 0, f"{cmd}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc.stdout


def package_files(site_packages: Path) -> set[Path]:
    return {p for p in (site_packages / "fcca_mj").rglob("*") if "__pycache__" not in p.parts}


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(venv python, its site-packages, a working directory outside the checkout, the environment)."""
    tmp = tmp_path_factory.mktemp("install")
    src, wheels, env_dir, work = tmp / "src", tmp / "wheels", tmp / "venv", tmp / "work"
    work.mkdir()
    copy_sources(src)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-q", "-w", wheels,
         src], tmp, env)
    (wheel,) = wheels.glob("fcca_mj-*.whl")
    venv.EnvBuilder(with_pip=False).create(env_dir)
    python = env_dir / "bin" / "python"
    purelib = Path(run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], work, env).strip())
    (purelib / "deps.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    # --ignore-installed: the test interpreter's own fcca-mj is visible too and must not be uninstalled
    run([python, "-m", "pip", "install", "--no-deps", "--no-index", "--ignore-installed", "-q", wheel], work, env)
    env["PATH"] = f"{env_dir / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    return python, purelib, work, env


@pytest.mark.slow
def test_the_wheel_imports_registers_and_ships_its_data(installed):
    python, purelib, work, env = installed
    out = run([python, "-c", """
import sys, warnings
import fcca_mj, gymnasium
from gymnasium.utils.env_checker import check_env
print(fcca_mj.__file__)
assert "mujoco" not in sys.modules and "torch" not in sys.modules, "import fcca_mj loaded the simulator"
env = gymnasium.make("fcca_mj/FCCA-v0", scenario="open")
with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    check_env(env.unwrapped)
"""], work, env)
    assert Path(out.splitlines()[0]).is_relative_to(purelib), f"imported {out.splitlines()[0]}, not the wheel"
    version = tomllib.loads((CHECKOUT / "pyproject.toml").read_text())["project"]["version"]
    assert run(["fcca-mj", "--version"], work, env).strip() == f"fcca-mj {version}"
    data = purelib / "fcca_mj" / "data"
    for name in ("models/arena/scene.xml", "prompts/initial.md", "rewards/human/reward.py",
                 "rewards/template/reward.py", "rewards/human/policy.zip", "rewards/progress_safe/policy.zip"):
        assert (data / name).is_file() and not (data / name).is_symlink(), name
    # every module of every area folder (sim/, task/, rl/, design/designers/, ...) is in the wheel
    modules = {p.relative_to(CHECKOUT) for p in (CHECKOUT / "fcca_mj").rglob("*.py")
               if p.relative_to(CHECKOUT).parts[1] != "data" and "__pycache__" not in p.parts}
    assert {m for m in modules if not (purelib / m).is_file()} == set()
    assert "robot runner" in run([python, "-m", "fcca_mj.deploy.runner", "--help"], work, env)


@pytest.mark.slow
def test_the_commands_run_outside_the_checkout_and_write_under_runs(installed):
    python, purelib, work, env = installed
    before = package_files(purelib)
    tiny = [f"--set={k}={v}" for k, v in TINY.items()]
    run(["fcca-mj", "rollout", "--tier", "wheeled", "--scenario", "open", "--episodes", "1", "--n-envs", "1",
         "--quiet", "--json", "rollout.json"], work, env)
    assert json.loads((work / "rollout.json").read_text())["tier"] == "wheeled"

    run(["fcca-mj", "train", "--scenario", "open", "--total-steps", "256", "--quiet", *tiny], work, env)
    config = json.loads((work / "runs" / "human_open_s0" / "config.json").read_text())
    assert Path(config["reward"]).is_relative_to(purelib)  # the default reward is the packaged one

    run(["fcca-mj", "eval", "--policy", "rewards/human/policy.zip", "--scenario", "complex", "--episodes",
         "2", "--seeds", "0", "--n-envs", "2", "--quiet", "--json", "eval.json"], work, env)
    assert json.loads((work / "eval.json").read_text())["controller"] == "ppo:human"

    run(["fcca-mj", "tune", "--designer", "scripted", "--run", "t", "--iterations", "1", "--total-steps", "128",
         "--eval-episodes", "1", "--workers", "1", *[f"--train={k}={v}" for k, v in TINY.items()]], work, env)
    assert json.loads((work / "runs" / "tune" / "t" / "run.json").read_text())["state"] == "finished"
    assert (work / "runs" / "train" / "t" / "iter_0" / "cand_0").is_dir()
    run(["fcca-mj", "report", "runs/tune/t"], work, env)
    assert (work / "runs" / "tune" / "t" / "report" / "report.md").is_file()
    run(["fcca-mj", "compare", "eval.json"], work, env)
    assert (work / "runs" / "comparison.md").is_file()

    assert package_files(purelib) == before, "a command wrote into the installed package"
    written = sorted(p.name for p in work.iterdir() if p.name != "MUJOCO_LOG.TXT")  # MuJoCo's own warning log
    assert written == ["eval.json", "rollout.json", "runs"]
