"""Headless rendering through Mesa EGL: clips, frames, robot pixels, trajectory plots, the backend fallback."""

import ctypes.util
import os
import subprocess
import sys
import textwrap

import imageio_ffmpeg
import numpy as np
import pytest

from fcca_mj.baselines import make_controller
from fcca_mj.cli import main
from fcca_mj.deploy.render import RenderError, SceneRenderer, gl_backend, render_episode
from fcca_mj.rl.evaluate import controller_actor
from fcca_mj.task.fcca_task import FCCATask
from fcca_mj.task.scenario import episode_seed, load_scenario

W, H = 160, 120


def read_video(path):
    gen = imageio_ffmpeg.read_frames(str(path))
    meta = next(gen)
    w, h = meta["size"]
    frames = [np.frombuffer(f, dtype=np.uint8).reshape(h, w, 3) for f in gen]
    return meta, frames


def test_backend_is_egl():
    if os.environ.get("MUJOCO_GL", "egl") != "egl":
        pytest.skip("MUJOCO_GL selects another backend")
    assert gl_backend() == "egl"


@pytest.mark.parametrize("tier", ["planar", "wheeled"])
def test_clip_frame_count_size_and_content(tier, tmp_path):
    cfg = load_scenario("complex")
    out = tmp_path / f"{tier}.mp4"
    steps = 12 if tier == "planar" else 6
    res = render_episode(cfg, tier, controller_actor(make_controller("scripted")), episode_seed(3, 0), out,
                         width=W, height=H, fps=10, max_steps=steps, progress=False)
    assert res["frames"] == steps + 1 and res["steps"] == steps  # the initial state + one per decision
    meta, frames = read_video(out)
    assert meta["codec"] == "h264" and tuple(meta["size"]) == (W, H) and meta["fps"] == 10
    assert len(frames) == steps + 1
    for f in frames:  # not blank: real structure in every frame
        assert f.std() > 5 and len(np.unique(f.reshape(-1, 3), axis=0)) > 20
    assert np.abs(frames[-1].astype(int) - frames[0].astype(int)).mean() > 0.05  # the scene changes


@pytest.mark.parametrize("tier", ["planar", "wheeled"])
def test_robot_pixels_move_with_the_robots(tier):
    """Segmentation finds every robot in the top view, and its pixels move as the robot moves in the world."""
    cfg = load_scenario("open")
    task = FCCATask(cfg, tier, n_envs=1)
    task.reset([0], [episode_seed(0, 0)])
    with SceneRenderer(task, 320, 240, "top") as r:
        before = [p.mean(axis=0) for p in r.robot_pixels(0)]
        p0 = task.sim.robot_pos()[0].copy()
        for _ in range(12):
            task.step(np.tile([0.8, 0.6], (1, 3, 1)))
        after_px = r.robot_pixels(0)
        moved = task.sim.robot_pos()[0] - p0
    assert all(len(p) > 0 for p in after_px)
    after = [p.mean(axis=0) for p in after_px]
    scale = 240 / (2 * r.view[1])  # px per m of the top camera, framed on the episode
    for i in range(task.n):
        d_rc = after[i] - before[i]
        d_img = np.array([d_rc[1], -d_rc[0]])  # (col, -row): +x right, +y up
        cos = d_img @ moved[i] / (np.linalg.norm(d_img) * np.linalg.norm(moved[i]))
        assert cos > 0.95, (i, d_img, moved[i])
        assert np.linalg.norm(d_img) == pytest.approx(scale * np.linalg.norm(moved[i]), rel=0.25)


def test_frame_shows_robots_markers_and_the_episode_state():
    """Robots' footprints in their colour cover a fair area, the text box says time, step and state, and the
    state follows the episode (a collision is shown as one)."""
    from fcca_mj.deploy.render import _rgb
    from fcca_mj.plots import ROBOT_COLORS

    cfg = load_scenario("simple")
    task = FCCATask(cfg, "planar", n_envs=1)
    task.reset([0], [episode_seed(0, 0)])
    with SceneRenderer(task, 480, 360, "top") as r, SceneRenderer(task, 480, 360, "top", decorations=False) as bare:
        img, plain = r.frame(0).astype(int), bare.frame(0).astype(int)
        for i in range(task.n):  # the footprint's flat colour, not the model's own small body
            colour = 255 * np.asarray(_rgb(ROBOT_COLORS[i]))
            assert (np.abs(img - colour).max(axis=-1) < 40).sum() > 150, i
        box = np.abs(img - plain)[:30, :170].max(axis=-1)
        assert (box > 60).sum() > 300  # the text box: time, step, state
        text = (img[:30, :170] > 200).all(axis=-1)  # white text on a dark box
        assert text.sum() > 80
        legend = np.abs(img - plain)[-150:, -130:].max(axis=-1)  # the legend in the bottom-right corner
        assert (legend > 60).sum() > 1000
        assert task.outcome(0) == "running"
        task._obs_coll[0] = True
        assert task.outcome(0) == "collision (obstacle)"
        red = r.frame(0)[:30, :170].astype(int)
        assert ((red[..., 0] > 200) & (red[..., 1] < 120)).sum() > 10  # the state is written in red


def test_cameras_and_bad_options():
    cfg = load_scenario("simple")
    task = FCCATask(cfg, "planar", n_envs=1)
    task.reset([0], [1])
    for cam in ("top", "perspective", "follow"):
        with SceneRenderer(task, W, H, cam) as r:
            img = r.frame(0)
            assert img.shape == (H, W, 3) and img.dtype == np.uint8 and img.std() > 5
    with pytest.raises(RenderError, match="camera"):
        SceneRenderer(task, W, H, "side")
    with pytest.raises(RenderError, match="even"):
        SceneRenderer(task, 161, 120)


def test_trajectory_png_written(tmp_path):
    cfg = load_scenario("complex")
    png = tmp_path / "traj.png"
    res = render_episode(cfg, "planar", controller_actor(make_controller("scripted")), episode_seed(0, 1),
                         trajectory=png, max_steps=25, progress=False)
    assert res["video"] is None and res["frames"] == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_cli_render_video_and_trajectory(tmp_path, capsys):
    out, png = tmp_path / "ep.mp4", tmp_path / "ep.png"
    rc = main(["render", "--controller", "scripted", "--scenario", "complex", "--seed", "3", "--tier", "planar",
               "--out", str(out), "--trajectory", str(png), "--width", str(W), "--height", str(H),
               "--camera", "perspective", "--max-steps", "5", "--quiet"])
    assert rc == 0
    assert len(read_video(out)[1]) == 6 and png.exists()
    assert "H.264" in capsys.readouterr().out
    assert main(["render", "--controller", "scripted", "--scenario", "open", "--max-steps", "1"]) == 2  # no output


def test_gymnasium_env_renders_rgb_array():
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    env = gym.make("fcca_mj/FCCA-v0", scenario="simple", render_mode="rgb_array")
    check_env(env.unwrapped)
    env.reset(seed=0)
    img = env.render()
    assert img.shape == (480, 640, 3) and img.dtype == np.uint8
    env.close()


def _run(code: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "MUJOCO_GL": "egl"}
    env.pop("PYOPENGL_PLATFORM", None)
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, env=env,
                          timeout=120)


@pytest.mark.skipif(ctypes.util.find_library("OSMesa") is None, reason="libOSMesa not installed")
def test_falls_back_to_osmesa_when_egl_fails():
    """EGL imports but cannot make a context -> one-line notice, OSMesa renders the frame."""
    res = _run("""
        import mujoco.egl
        def broken(self, *a, **k):
            raise RuntimeError("no EGL display (simulated)")
        mujoco.egl.GLContext.__init__ = broken
        from fcca_mj.deploy.render import SceneRenderer, gl_backend
        from fcca_mj.task.fcca_task import FCCATask
        from fcca_mj.task.scenario import load_scenario
        task = FCCATask(load_scenario("simple"), "planar", n_envs=1)
        task.reset([0], [1])
        r = SceneRenderer(task, 64, 48)
        img = r.frame(0)
        r.close()
        print(gl_backend(), img.shape, int(img.std() > 5))
    """)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["osmesa", "(48,", "64,", "3)", "1"]
    notices = [line for line in res.stderr.splitlines() if "falling back to OSMesa" in line]
    assert len(notices) == 1


def test_says_what_to_install_when_nothing_works():
    res = _run("""
        import sys
        import fcca_mj.deploy.render as render
        def missing(name):  # what a machine without Mesa's libraries raises
            raise OSError(f"lib{'EGL' if name == 'egl' else 'OSMesa'}.so: cannot open shared object file")
        render._load_context_class = missing
        from fcca_mj.cli import main
        sys.exit(main(["render", "--controller", "scripted", "--tier", "planar", "--out", "/tmp/never.mp4",
                       "--max-steps", "1", "--quiet"]))
    """)
    assert res.returncode == 2, res.stderr
    err = res.stderr.strip().splitlines()[-1]
    assert "no headless OpenGL" in err and "libEGL.so" in err and "libOSMesa.so" in err
    assert "apt-get install -y libegl1" in err and "apt-get install -y libosmesa6" in err
