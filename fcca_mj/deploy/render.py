"""Headless video of an episode: `mujoco.Renderer` on EGL (or OSMesa), H.264 MP4, trajectory plots.

OpenGL backend: `MUJOCO_GL` unset or `egl` -> EGL (Mesa's llvmpipe on a CPU-only machine, the
GPU driver elsewhere), falling back to OSMesa with a one-line notice when EGL cannot make a
context; `MUJOCO_GL=osmesa` -> OSMesa only; `glfw`/`glx` -> MuJoCo's own choice (a display).
The backend is picked when the first `SceneRenderer` is made, not when mujoco is imported,
so it works even when mujoco was imported before this module. When nothing works the error
says what to install.

Scene: the tier's own model, framed by a free camera (`top`: straight down on the episode's extent,
its starts, goals and obstacle paths with a margin, never more than the arena; `follow`: the team's
centroid; `perspective`: the wheeled arena's named camera, or a free one with the same framing), plus
user geoms drawn into `renderer.scene` each frame: the goals (tolerance disc, ring and cross in the
robot's colour) and the desired triangle, each robot's scenario footprint (the 0.3 m radius collisions
are judged on) and its trail, the current formation's edges, and the obstacles' footprints, moving ones
red with their patrol path, static ones grey (the model's obstacle bodies are tinted the same). Text is
burned into each frame with Pillow: time, step and the episode's state (running, success, collision,
timeout) in the top-left corner and a legend of the colours in the bottom-right.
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
        return mujoco.Renderer(model, height=height, width=width, max_geom=model.ngeom + 512)
    except Exception as err:
        raise RenderError(f"could not make a {width} x {height} renderer on {name}: {err}. {INSTALL_HINT}") from err
    finally:
        model.vis.quality.offsamples = samples
        if cls is not None:
            gl_context.GLContext = saved


# ------------------------------------------------------------------------------------------- scene

MOVING_RGB = (0.90, 0.25, 0.15)  # moving obstacles (as in the layout and trajectory plots)
STATIC_RGB = (0.45, 0.45, 0.50)  # static obstacles
DESIRED_RGBA = (1.0, 0.80, 0.05, 0.95)  # the goal triangle
CURRENT_RGBA = (1.0, 1.0, 1.0, 1.0)  # the team's current formation
STATE_RGB = {"running": (255, 255, 255), "success": (90, 220, 90), "timeout": (255, 200, 60)}  # else red
TOP_MARGIN = 1.5  # [m] around the episode's extent in the top view: room for detours and the footprints
TRAIL_SEGMENTS = 60  # per robot: a whole episode's trail at a fixed geom cost


def _rgb(name: str) -> tuple[float, float, float]:
    from matplotlib.colors import to_rgb

    return to_rgb(name)


def _font(size: int):
    """DejaVu Sans (shipped with matplotlib) at `size` px, so the text looks the same on every machine."""
    from matplotlib import font_manager
    from PIL import ImageFont

    return ImageFont.truetype(font_manager.findfont("DejaVu Sans"), size)


class SceneRenderer:
    """Frames of one `FCCATask` env: `frame(env_id)` -> (H, W, 3) uint8. Close it when done.

    quality: "full" (4x multisampling and the floor's reflection), "fast" (neither: about 5x
    faster on a software rasterizer) or "auto" (fast on llvmpipe/OSMesa, full on a GPU).
    decorations=False draws the bare model: no markers, trails, tint or text.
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
        self.view: tuple[np.ndarray, float] | None = None  # top view: (centre [m], half of the image height [m])
        self._framed = None  # the episode the top view was last framed on
        from fcca_mj.plots import ROBOT_COLORS

        self.colors = [_rgb(ROBOT_COLORS[i % len(ROBOT_COLORS)]) for i in range(task.n)]
        self._robot_root = self._root_index("robot")
        self._obstacle_root = self._root_index("obstacle")
        self._trails: dict[int, tuple[object, int, list[np.ndarray]]] = {}  # env -> (episode, step, positions)
        self._legend = self._make_legend() if decorations and height >= 360 else None  # else it hides the scene
        self._text_font = _font(max(9, height // 32)) if decorations else None

    # cameras
    def _camera(self, name: str) -> int | str | mujoco.MjvCamera:
        """The model's `perspective` camera when it has one, else a free camera."""
        if name == "perspective" and mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, name) >= 0:
            return name
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        half = self.task.cfg.arena_half
        if name == "top":  # framed on each episode in `_frame_top`
            cam.azimuth, cam.elevation = 90.0, -89.99  # +x to the right, +y up in the image
        elif name == "perspective":  # from the start corner, as the arena's named camera
            cam.lookat[:] = [0.0, 0.0, 0.0]
            cam.distance, cam.azimuth, cam.elevation = 1.05 * half * 2.0, 45.0, -35.0
        else:  # follow the team's centroid
            cam.distance, cam.azimuth, cam.elevation = 7.0, 60.0, -40.0
        return cam

    def _frame_top(self, env_id: int) -> None:
        """Point the top camera at the episode's starts, goals and obstacle paths, all of them in the image."""
        ep = self.task.episodes[env_id]
        if ep is self._framed:
            return
        self._framed = ep
        reach = self.task.cfg.arena_half + 0.3
        pts = np.concatenate([ep.starts, ep.goals, ep.obstacle_start, ep.obstacle_end])
        lo = np.maximum(pts.min(axis=0) - TOP_MARGIN, -reach)
        hi = np.minimum(pts.max(axis=0) + TOP_MARGIN, reach)
        centre = (lo + hi) / 2
        half = max((hi - lo)[1] / 2, (hi - lo)[0] / 2 * self.height / self.width)  # fovy is the vertical angle
        self.view = (centre, float(half))
        self.camera.lookat[:] = [centre[0], centre[1], 0.0]
        self.camera.distance = half / np.tan(np.radians(float(self.model.vis.global_.fovy)) / 2)

    def _root_index(self, prefix: str) -> np.ndarray:
        """Body id -> index i of its root body named <prefix><i>... (-1 for any other body)."""
        import re

        m = self.model
        out = np.full(m.nbody, -1)
        for b in range(m.nbody):
            hit = re.match(prefix + r"(\d+)", m.body(int(m.body_rootid[b])).name or "")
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
        g.specular = g.reflectance = 0.0  # flat colours, as in the legend, under the wheeled arena's lights
        scn.ngeom += 1
        return g

    def _segment(self, a, b, width, rgba, z) -> None:
        g = self._add(mujoco.mjtGeom.mjGEOM_CAPSULE, [width, 0, 0], [0, 0, 0], rgba)
        if g is not None:
            mujoco.mjv_connector(g, int(mujoco.mjtGeom.mjGEOM_CAPSULE), width,
                                 np.array([a[0], a[1], z], dtype=float), np.array([b[0], b[1], z], dtype=float))

    def _disc(self, center, radius, rgba, z) -> None:
        self._add(mujoco.mjtGeom.mjGEOM_CYLINDER, [radius, 0.003, 0.0], [center[0], center[1], z], rgba)

    def _ring(self, center, radius, width, rgba, z, n=16) -> None:
        ang = np.linspace(0, 2 * np.pi, n + 1)
        pts = np.asarray(center) + radius * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        for a, b in zip(pts[:-1], pts[1:]):
            self._segment(a, b, width, rgba, z)

    def _trail(self, env_id: int, pos: np.ndarray) -> list[np.ndarray]:
        """The robots' positions at every step of the current episode seen so far (a new episode restarts it)."""
        ep, step = self.task.episodes[env_id], int(self.task.step_count[env_id])
        seen = self._trails.get(env_id)
        if seen is None or seen[0] is not ep or step < seen[1]:
            seen = (ep, step, [pos.copy()])
        elif step > seen[1]:
            seen = (ep, step, seen[2] + [pos.copy()])
        self._trails[env_id] = seen
        return seen[2]

    def _tint_obstacles(self, moving: np.ndarray) -> None:
        """Colour the model's obstacle bodies moving-red or static-grey, keeping their shading."""
        scn = self.renderer.scene
        for k in range(scn.ngeom):
            g = scn.geoms[k]
            if g.objtype != int(mujoco.mjtObj.mjOBJ_GEOM) or g.objid < 0:
                continue
            j = self._obstacle_root[self.model.geom_bodyid[g.objid]]
            if j >= 0:
                shade = 0.55 + 0.45 * float(np.mean(g.rgba[:3]))
                g.rgba[:3] = np.asarray(MOVING_RGB if moving[j] else STATIC_RGB) * shade

    def _decorate(self, env_id: int) -> None:
        task, cfg = self.task, self.task.cfg
        ep = task.episodes[env_id]
        goals = task.goals[env_id]
        pos = task.sim.robot_pos()[env_id]
        opos = task.sim.obstacle_pos()[env_id]
        n, cross = task.n, 0.6 * cfg.goal_tolerance
        trail = np.asarray(self._trail(env_id, pos))  # (T, N, 2)
        stride = max(1, int(np.ceil((len(trail) - 1) / TRAIL_SEGMENTS)))
        idx = sorted(set(range(0, len(trail), stride)) | {len(trail) - 1})
        moving = ep.obstacle_moving
        self._tint_obstacles(moving)
        for k in range(len(opos)):  # under everything else: the patrol path of a moving obstacle
            if moving[k]:
                self._segment(ep.obstacle_start[k], ep.obstacle_end[k], 0.03, (*MOVING_RGB, 0.3), 0.006)
            self._disc(opos[k], cfg.obstacle_radius, (*(MOVING_RGB if moving[k] else STATIC_RGB), 1.0), 0.009)
        for i in range(n):
            c = self.colors[i]
            self._disc(goals[i], cfg.goal_tolerance, (*c, 0.30), 0.005)  # goal: disc, ring and cross
            self._ring(goals[i], cfg.goal_tolerance, 0.035, (*c, 1.0), 0.007)
            g = goals[i]
            self._segment(g - [cross, cross], g + [cross, cross], 0.025, (*c, 1.0), 0.007)
            self._segment(g - [cross, -cross], g + [cross, -cross], 0.025, (*c, 1.0), 0.007)
            for a, b in zip(idx[:-1], idx[1:]):
                self._segment(trail[a, i], trail[b, i], 0.04, (*c, 0.8), 0.010)
            self._disc(pos[i], cfg.robot_radius + 0.05, (0.05, 0.05, 0.05, 1.0), 0.011)  # outline
            self._disc(pos[i], cfg.robot_radius, (*c, 1.0), 0.014)  # scenario footprint
        for i in range(n):
            j = (i + 1) % n
            self._segment(goals[i], goals[j], 0.04, DESIRED_RGBA, 0.02)  # desired triangle
            self._segment(pos[i], pos[j], 0.05, (0.0, 0.0, 0.0, 1.0), 0.24)  # current formation, outlined
            self._segment(pos[i], pos[j], 0.03, CURRENT_RGBA, 0.25)  # so that it shows on light and dark floors

    def _update(self, env_id: int, decorate: bool) -> None:
        data = self.task.sim.data(env_id)
        cam = self.camera
        if self.camera_name == "top":
            self._frame_top(env_id)
        elif isinstance(cam, mujoco.MjvCamera) and self.camera_name == "follow":
            cam.lookat[:2] = self.task.sim.robot_pos()[env_id].mean(axis=0)
            cam.lookat[2] = 0.0
        self.renderer.update_scene(data, camera=cam, scene_option=self.option)
        if decorate:
            self._decorate(env_id)

    # text
    def _make_legend(self) -> np.ndarray:
        """The legend as an RGBA image (drawn once, blended into every frame)."""
        from PIL import Image, ImageDraw

        font = _font(max(10, self.height // 40))
        size = font.size
        rows = [(f"robot {i}", "disc", c) for i, c in enumerate(self.colors)]
        rows += [("goal (tolerance)", "ring", (0.8, 0.8, 0.8)), ("desired triangle", "line", DESIRED_RGBA[:3]),
                 ("current formation", "line", CURRENT_RGBA[:3])]
        cfg = self.task.cfg
        rows += [("moving obstacle", "disc", MOVING_RGB)] if cfg.n_moving else []
        rows += [("static obstacle", "disc", STATIC_RGB)] if cfg.n_obstacles > cfg.n_moving else []
        pad, line = size // 2, int(size * 1.35)
        width = pad * 3 + size + max(int(font.getlength(t)) for t, _, _ in rows)
        img = Image.new("RGBA", (width, pad * 2 + line * len(rows)), (0, 0, 0, 150))
        draw = ImageDraw.Draw(img)
        for r, (text, mark, rgb) in enumerate(rows):
            y = pad + r * line
            col = tuple(int(255 * v) for v in rgb) + (255,)
            box = (pad, y + size // 8, pad + size - 1, y + size - 1 - size // 8)
            if mark == "disc":
                draw.ellipse(box, fill=col)
            elif mark == "ring":
                draw.ellipse(box, outline=col, width=max(1, size // 6))
            else:
                draw.line((pad, y + size // 2, pad + size, y + size // 2), fill=col, width=max(2, size // 5))
            draw.text((pad * 2 + size, y), text, font=font, fill=(255, 255, 255, 255))
        return np.asarray(img)

    def _overlay(self, img: np.ndarray, env_id: int) -> np.ndarray:
        """Burn time, step and the episode's state (top left) and the legend (bottom right) into the frame."""
        from PIL import Image, ImageDraw

        task = self.task
        step = int(task.step_count[env_id])
        state = task.outcome(env_id)
        frame = Image.fromarray(img)
        if self._legend is not None:
            legend = Image.fromarray(self._legend)
            # bottom right: the scenarios start the team bottom left and put the goals top right
            frame.paste(legend, (self.width - legend.width - 4, self.height - legend.height - 4), legend)
        draw = ImageDraw.Draw(frame, "RGBA")
        font = self._text_font
        lines = [(f"t {step * task.cfg.dt:5.1f} s   step {step}/{task.cfg.n_steps}", (255, 255, 255)),
                 (state, STATE_RGB.get(state, (255, 80, 70)))]
        line = int(font.size * 1.3)
        width = max(int(font.getlength(t)) for t, _ in lines) + font.size
        draw.rectangle((0, 0, width, line * len(lines) + font.size // 2), fill=(0, 0, 0, 150))
        for r, (text, rgb) in enumerate(lines):
            draw.text((font.size // 2, font.size // 4 + r * line), text, font=font, fill=rgb)
        return np.asarray(frame)

    def frame(self, env_id: int = 0) -> np.ndarray:
        """The current state of env env_id as an RGB image (H, W, 3) uint8."""
        self._update(env_id, self.decorations)
        img = self.renderer.render()
        return self._overlay(img, env_id) if self.decorations else img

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
    from fcca_mj.task.fcca_task import FCCATask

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
    outcome = task.outcome(0)
    if trajectory is not None:
        from fcca_mj.plots import plot_trajectory

        Path(trajectory).parent.mkdir(parents=True, exist_ok=True)
        plot_trajectory(cfg, task.episodes[0], np.asarray(robot_xy), np.asarray(obstacle_xy), trajectory,
                        title=(title or f"{cfg.name} / {tier}, episode seed {episode_seed}")
                        + f": {outcome} after {steps * cfg.dt:.1f} s",
                        every=max(1, int(round(1.0 / cfg.dt))))
    return {"metrics": metrics, "outcome": outcome, "frames": frames, "steps": steps, "ended": term or trunc,
            "backend": gl_backend() if out is not None else None, "quality": quality_used,
            "wall_s": time.perf_counter() - t0,
            "render_fps": frames / render_s if render_s > 0 else None, "video": str(out) if out else None,
            "trajectory": str(trajectory) if trajectory else None}
