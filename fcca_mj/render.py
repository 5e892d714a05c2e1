"""Headless video of an episode: `mujoco.Renderer` on EGL (or OSMesa), H.264 MP4, trajectory plots.

OpenGL backend: `MUJOCO_GL` unset or `egl` -> EGL (Mesa's llvmpipe on a CPU-only machine, the
GPU driver elsewhere), falling back to OSMesa with a one-line notice when EGL cannot make a
context; `MUJOCO_GL=osmesa` -> OSMesa only; `glfw`/`glx` -> MuJoCo's own choice (a display).
The backend is picked when the first `SceneRenderer` is made, not when mujoco is imported,
so it works even when mujoco was imported before this module. When nothing works the error
says what to install.

Scene: the tier's own model (the wheeled tier's arena has `top` and `perspective` cameras; the
planar model has none, so free cameras with the same framing are made with `mujoco.MjvCamera`),
plus user geoms drawn into `renderer.scene` each frame: the goal discs (goal tolerance) and the
desired triangle, each robot's scenario footprint (the 0.3 m radius collisions are judged on),
the current formation's edges, and obstacle footprints.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Callable

if not os.environ.get("MUJOCO_GL") and "mujoco" not in sys.modules:
    import ctypes.util

    # EGL for mujoco's own import-time choice too, but only where libEGL exists: with MUJOCO_GL=egl and no
    # libEGL, PyOpenGL can raise a non-ImportError inside `import mujoco`. Without it the choice is lazy anyway.
    if ctypes.util.find_library("EGL"):
        os.environ["MUJOCO_GL"] = "egl"

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

CAMERAS = ("top", "perspective", "follow")
INSTALL_HINT = ("install Mesa's headless OpenGL: `apt-get install -y libegl1 libgl1-mesa-dri libegl-mesa0` (EGL) "
                "or `apt-get install -y libosmesa6` (OSMesa), then set MUJOCO_GL=egl or MUJOCO_GL=osmesa; "
                "with a display, MUJOCO_GL=glfw also works")
QUALITIES = ("auto", "full", "fast")
_BACKEND: tuple[str, type | None] | None = None  # (name, GLContext class), chosen once per process
_GL_RENDERER = ""  # the OpenGL renderer string seen by the probe (e.g. "llvmpipe (LLVM 15.0.6, 256 bits)")


class RenderError(RuntimeError):
    """No OpenGL context could be made, or bad render options; the message says what to do."""


# ------------------------------------------------------------------------------------------- backend


def _purge_opengl() -> None:
    """Forget PyOpenGL's platform so that another one can be loaded (PyOpenGL fixes it at first import)."""
    for name in list(sys.modules):
        if name == "OpenGL" or name.startswith("OpenGL.") or name in ("mujoco.egl", "mujoco.egl.egl_ext",
                                                                       "mujoco.osmesa"):
            del sys.modules[name]


def _load_context_class(name: str):
    if name == "egl":
        if os.environ.get("PYOPENGL_PLATFORM", "egl").lower() != "egl":
            _purge_opengl()
        os.environ["PYOPENGL_PLATFORM"] = "egl"
        from mujoco.egl import GLContext
    else:
        if os.environ.get("PYOPENGL_PLATFORM", "osmesa").lower() != "osmesa":
            _purge_opengl()
        os.environ["PYOPENGL_PLATFORM"] = "osmesa"
        from mujoco.osmesa import GLContext
    global _GL_RENDERER
    ctx = GLContext(16, 16)  # probe: a context must really come up, not just import
    try:
        ctx.make_current()
        try:
            from OpenGL import GL

            _GL_RENDERER = (GL.glGetString(GL.GL_RENDERER) or b"").decode(errors="replace")
        except Exception:  # the name is informative only
            _GL_RENDERER = ""
    finally:
        ctx.free()
    return GLContext


def software_rasterizer() -> bool:
    """True when the chosen backend draws on the CPU (Mesa llvmpipe/softpipe, OSMesa)."""
    name = gl_backend()
    return name == "osmesa" or any(s in _GL_RENDERER.lower() for s in ("llvmpipe", "softpipe", "swrast"))


def gl_renderer() -> str:
    gl_backend()
    return _GL_RENDERER


def gl_backend() -> str:
    """Choose (once) and return the OpenGL backend: 'egl', 'osmesa' or MuJoCo's default ('glfw', ...)."""
    global _BACKEND
    if _BACKEND is not None:
        return _BACKEND[0]
    want = os.environ.get("MUJOCO_GL", "egl").lower().strip() or "egl"
    if want not in ("egl", "osmesa"):
        _BACKEND = (want, None)
        return want
    order = ["egl", "osmesa"] if want == "egl" else ["osmesa"]
    errors = []
    for name in order:
        try:
            cls = _load_context_class(name)
        except Exception as err:  # ImportError, OSError, AttributeError from a missing lib, EGL errors
            errors.append(f"{name}: {type(err).__name__}: {err}".splitlines()[0])
            continue
        if name != order[0]:
            print(f"fcca-mj render: EGL unavailable ({errors[0]}); falling back to OSMesa (slower)",
                  file=sys.stderr)
        os.environ["MUJOCO_GL"] = name
        _BACKEND = (name, cls)
        return name
    raise RenderError("no headless OpenGL context could be made (" + "; ".join(errors) + "). " + INSTALL_HINT)


def make_renderer(model: mujoco.MjModel, width: int, height: int, msaa: bool = True) -> mujoco.Renderer:
    """A `mujoco.Renderer` on the chosen backend; grows the model's offscreen buffer if needed.

    msaa=False renders without multisampling (the model's `offsamples`, 4 by default), which on a
    software rasterizer (llvmpipe) is markedly faster at the cost of jagged edges.
    """
    if width % 2 or height % 2 or width < 16 or height < 16:
        raise RenderError(f"width and height must be even and >= 16 (H.264, yuv420p), got {width} x {height}")
    name = gl_backend()
    vis = model.vis.global_
    vis.offwidth, vis.offheight = max(vis.offwidth, width), max(vis.offheight, height)  # visual only
    from mujoco.rendering.classic import gl_context

    cls = _BACKEND[1] if _BACKEND else None
    saved = getattr(gl_context, "GLContext", None)
    samples = model.vis.quality.offsamples
    if cls is not None:
        gl_context.GLContext = cls  # Renderer reads this module attribute when it makes its context
    if not msaa:
        model.vis.quality.offsamples = 0  # read once, when the render context is made
    try:
        return mujoco.Renderer(model, height=height, width=width, max_geom=model.ngeom + 256)
    except Exception as err:
        raise RenderError(f"could not make a {width} x {height} renderer on {name}: {err}. {INSTALL_HINT}") from err
    finally:
        model.vis.quality.offsamples = samples
        if cls is not None:
            gl_context.GLContext = saved


# ------------------------------------------------------------------------------------------- scene


def _rgb(name: str) -> tuple[float, float, float]:
    from matplotlib.colors import to_rgb

    return to_rgb(name)


class SceneRenderer:
    """Frames of one `FCCATask` env: `frame(env_id)` -> (H, W, 3) uint8. Close it when done.

    quality: "full" (4x multisampling and the floor's reflection), "fast" (neither: about 5x
    faster on a software rasterizer) or "auto" (fast on llvmpipe/OSMesa, full on a GPU).
    """

    def __init__(self, task, width: int = 640, height: int = 480, camera: str = "top", decorations: bool = True,
                 quality: str = "auto"):
        if camera not in CAMERAS:
            raise RenderError(f"camera must be one of {', '.join(CAMERAS)}, got {camera!r}")
        if quality not in QUALITIES:
            raise RenderError(f"quality must be one of {', '.join(QUALITIES)}, got {quality!r}")
        self.quality = ("fast" if software_rasterizer() else "full") if quality == "auto" else quality
        self.task, self.width, self.height = task, width, height
        self.model = task.sim.model
        if self.model.nlight == 0:  # the planar model has no lights of its own: a brighter headlight
            self.model.vis.headlight.ambient[:] = 0.35
            self.model.vis.headlight.diffuse[:] = 0.65
        self.camera_name = camera
        self.decorations = decorations
        self.renderer = make_renderer(self.model, width, height, msaa=self.quality == "full")
        if self.quality == "fast":
            self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        self.option = mujoco.MjvOption()
        self.camera = self._camera(camera)
        from fcca_mj.plots import ROBOT_COLORS

        self.colors = [_rgb(ROBOT_COLORS[i % len(ROBOT_COLORS)]) for i in range(task.n)]
        self._robot_root = self._robot_bodies()

    # cameras
    def _camera(self, name: str) -> int | mujoco.MjvCamera:
        """A named model camera when the model has it, else a free camera with the same framing."""
        if name != "follow" and mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, name) >= 0:
            return name
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        half = self.task.cfg.arena_half
        fovy = float(self.model.vis.global_.fovy)
        if name == "top":
            cam.lookat[:] = [0.0, 0.0, 0.0]
            cam.distance = (half + 0.6) / np.tan(np.radians(fovy) / 2)
            cam.azimuth, cam.elevation = 90.0, -89.99  # +x to the right, +y up in the image
        elif name == "perspective":  # from the start corner, as the arena's named camera
            cam.lookat[:] = [0.0, 0.0, 0.0]
            cam.distance, cam.azimuth, cam.elevation = 1.05 * half * 2.0, 45.0, -35.0
        else:  # follow the team's centroid
            cam.distance, cam.azimuth, cam.elevation = 7.0, 60.0, -40.0
        return cam

    def _robot_bodies(self) -> np.ndarray:
        """Root body id -> robot index (-1 for anything else), from the body names robot<i>..."""
        import re

        m = self.model
        out = np.full(m.nbody, -1)
        for b in range(m.nbody):
            hit = re.match(r"robot(\d+)", m.body(int(m.body_rootid[b])).name or "")
            if hit:
                out[b] = int(hit.group(1))
        return out

    # drawing
    def _add(self, gtype, size, pos, rgba, mat=None) -> mujoco.MjvGeom | None:
        scn = self.renderer.scene
        if scn.ngeom >= scn.maxgeom:
            return None
        g = scn.geoms[scn.ngeom]
        mujoco.mjv_initGeom(g, int(gtype), np.asarray(size, dtype=float), np.asarray(pos, dtype=float),
                            np.eye(3).ravel() if mat is None else mat, np.asarray(rgba, dtype=np.float32))
        g.category = int(mujoco.mjtCatBit.mjCAT_DECOR)
        scn.ngeom += 1
        return g

    def _segment(self, a, b, width, rgba, z) -> None:
        g = self._add(mujoco.mjtGeom.mjGEOM_CAPSULE, [width, 0, 0], [0, 0, 0], rgba)
        if g is not None:
            mujoco.mjv_connector(g, int(mujoco.mjtGeom.mjGEOM_CAPSULE), width,
                                 np.array([a[0], a[1], z], dtype=float), np.array([b[0], b[1], z], dtype=float))

    def _disc(self, center, radius, rgba, z) -> None:
        self._add(mujoco.mjtGeom.mjGEOM_CYLINDER, [radius, 0.003, 0.0], [center[0], center[1], z], rgba)

    def _decorate(self, env_id: int) -> None:
        task, cfg = self.task, self.task.cfg
        goals = task.goals[env_id]
        pos = task.sim.robot_pos()[env_id]
        opos = task.sim.obstacle_pos()[env_id]
        n = task.n
        for i in range(n):
            c = self.colors[i]
            self._disc(goals[i], cfg.goal_tolerance, (*c, 0.45), 0.006)  # goal marker
            self._disc(pos[i], cfg.robot_radius, (*c, 0.30), 0.012)  # scenario footprint
        for i in range(n):
            j = (i + 1) % n
            self._segment(goals[i], goals[j], 0.03, (1.0, 0.85, 0.1, 0.9), 0.02)  # desired triangle
            self._segment(pos[i], pos[j], 0.015, (1.0, 1.0, 1.0, 0.6), 0.25)  # current formation
        for k in range(len(opos)):
            self._disc(opos[k], cfg.obstacle_radius, (0.85, 0.2, 0.15, 0.25), 0.009)

    def _update(self, env_id: int, decorate: bool) -> None:
        data = self.task.sim.data(env_id)
        cam = self.camera
        if isinstance(cam, mujoco.MjvCamera) and self.camera_name == "follow":
            cam.lookat[:2] = self.task.sim.robot_pos()[env_id].mean(axis=0)
            cam.lookat[2] = 0.0
        self.renderer.update_scene(data, camera=cam, scene_option=self.option)
        if decorate:
            self._decorate(env_id)

    def frame(self, env_id: int = 0) -> np.ndarray:
        """The current state of env env_id as an RGB image (H, W, 3) uint8."""
        self._update(env_id, self.decorations)
        return self.renderer.render()

    def robot_pixels(self, env_id: int = 0) -> list[np.ndarray]:
        """Per robot, the (row, col) image coordinates of its pixels (a segmentation render, no decorations)."""
        self._update(env_id, decorate=False)
        self.renderer.enable_segmentation_rendering()
        try:
            seg = self.renderer.render()
        finally:
            self.renderer.disable_segmentation_rendering()
        ids, types = seg[..., 0], seg[..., 1]
        geom = (types == int(mujoco.mjtObj.mjOBJ_GEOM)) & (ids >= 0)
        robot = np.full(ids.shape, -1)
        robot[geom] = self._robot_root[self.model.geom_bodyid[ids[geom]]]
        return [np.argwhere(robot == i) for i in range(self.task.n)]

    def close(self) -> None:
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


# ------------------------------------------------------------------------------------------- episodes


def video_writer(path: str | Path, fps: float):
    """An H.264 (libx264, yuv420p) MP4 writer through imageio-ffmpeg."""
    import imageio.v2 as imageio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return imageio.get_writer(str(path), format="FFMPEG", mode="I", fps=fps, codec="libx264",
                              pixelformat="yuv420p", quality=7, macro_block_size=2, ffmpeg_log_level="error")


def render_episode(cfg, tier: str, actor: Callable, episode_seed: int, out: str | Path | None = None, *,
                   trajectory: str | Path | None = None, width: int = 640, height: int = 480, fps: float = 10.0,
                   camera: str = "top", max_steps: int | None = None, progress: bool = True,
                   title: str = "", task_hook: Callable | None = None, quality: str = "auto") -> dict:
    """Run one episode (env 0 of a fresh task) with `actor` (an `evaluate.Actor`), writing video and/or plot.

    One frame per decision plus the initial state: a full 30 s episode is 301 frames, real time at
    fps=10 (another fps plays it faster or slower). task_hook(task) runs once on the fresh task
    (e.g. `sim2sim.apply_physics`). Returns {"metrics", "frames", "steps", ...}.
    """
    from fcca_mj.progress import progress_bar
    from fcca_mj.task import FCCATask

    if out is None and trajectory is None:
        raise RenderError("nothing to write: give a video path (--out) and/or a trajectory plot (--trajectory)")
    if out is not None and Path(out).suffix.lower() != ".mp4":
        raise RenderError(f"--out {out}: videos are written as H.264 MP4; give a .mp4 path "
                          f"(for a GIF, convert it: ffmpeg -i episode.mp4 episode.gif)")
    task = FCCATask(cfg, tier, n_envs=1)
    if task_hook is not None:
        task_hook(task)
    task.reset([0], [episode_seed])
    limit = cfg.n_steps if max_steps is None else min(max_steps, cfg.n_steps)
    robot_xy, obstacle_xy = [task.sim.robot_pos()[0].copy()], [task.sim.obstacle_pos()[0].copy()]
    renderer = writer = None
    quality_used = None
    frames, render_s = 0, 0.0
    t0 = time.perf_counter()
    term = trunc = False
    steps = 0
    try:
        if out is not None:
            renderer = SceneRenderer(task, width, height, camera, quality=quality)
            quality_used = renderer.quality
            writer = video_writer(out, fps)
            t1 = time.perf_counter()
            writer.append_data(renderer.frame(0))
            render_s += time.perf_counter() - t1
            frames += 1
        bar = progress_bar(total=limit, desc=f"render {cfg.name}/{tier}", unit="step", disable=not progress,
                           leave=False)
        while steps < limit:
            _, _, te, tr, _ = task.step(actor(task))
            steps += 1
            robot_xy.append(task.sim.robot_pos()[0].copy())
            obstacle_xy.append(task.sim.obstacle_pos()[0].copy())
            if renderer is not None:
                t1 = time.perf_counter()
                writer.append_data(renderer.frame(0))
                render_s += time.perf_counter() - t1
                frames += 1
            bar.update(1)
            term, trunc = bool(te[0]), bool(tr[0])
            if term or trunc:
                break
        bar.close()
    finally:
        if writer is not None:
            writer.close()
        if renderer is not None:
            renderer.close()
    metrics = task.episode_metrics(0, term, trunc)
    if trajectory is not None:
        from fcca_mj.plots import plot_trajectory

        Path(trajectory).parent.mkdir(parents=True, exist_ok=True)
        plot_trajectory(cfg, task.episodes[0], np.asarray(robot_xy), np.asarray(obstacle_xy), trajectory,
                        title=title or f"{cfg.name} / {tier}, episode seed {episode_seed}",
                        every=max(1, int(round(1.0 / cfg.dt))))
    return {"metrics": metrics, "frames": frames, "steps": steps, "ended": term or trunc,
            "backend": gl_backend() if out is not None else None, "quality": quality_used,
            "wall_s": time.perf_counter() - t0,
            "render_fps": frames / render_s if render_s > 0 else None, "video": str(out) if out else None,
            "trajectory": str(trajectory) if trajectory else None}
