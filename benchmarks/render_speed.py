"""Render speed: frames/s of `SceneRenderer.frame` (scene update + decorations + render + readback).

    python benchmarks/render_speed.py [--frames 20] [--width 640 --height 480] [--json out.json]

Per tier (planar, wheeled) and camera (top, perspective), at the given size, on the backend
`fcca_mj.deploy.render.gl_backend()` picks (EGL here: Mesa llvmpipe on the CPU). The state advances one
decision between frames, as in a real episode; the median frame time is reported (the
machine is shared), with the mean and the H.264 encode rate of the same frames, for the
`full` (4x MSAA + floor reflection) and `fast` (neither) render qualities. Prints JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from fcca_mj.deploy.render import SceneRenderer, gl_backend, gl_renderer, video_writer  # noqa: E402
from fcca_mj.task.fcca_task import FCCATask  # noqa: E402
from fcca_mj.task.scenario import load_scenario  # noqa: E402


def bench(tier: str, camera: str, width: int, height: int, frames: int, quality: str) -> dict:
    cfg = load_scenario("complex")
    task = FCCATask(cfg, tier, n_envs=1, seed=0)
    task.reset([0], [1])
    rng = np.random.default_rng(0)
    with SceneRenderer(task, width, height, camera, quality=quality) as r:
        r.frame(0)  # first frame: context and shader set-up
        ts, imgs = [], []
        for _ in range(frames):
            task.step(rng.uniform(-1, 1, (1, task.n, 2)))
            t0 = time.perf_counter()
            imgs.append(r.frame(0))
            ts.append(time.perf_counter() - t0)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        w = video_writer(Path(tmp) / "b.mp4", 10)
        for im in imgs:
            w.append_data(im)
        w.close()
        enc = len(imgs) / (time.perf_counter() - t0)
    ts = np.asarray(ts)
    return {"tier": tier, "camera": camera, "quality": quality, "width": width, "height": height, "frames": frames,
            "fps_median": float(1.0 / np.median(ts)), "fps_mean": float(1.0 / ts.mean()),
            "ms_median": float(1e3 * np.median(ts)), "encode_fps": float(enc)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--tiers", nargs="+", default=["planar", "wheeled"])
    ap.add_argument("--cameras", nargs="+", default=["top", "perspective"])
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    rows = []
    for tier in args.tiers:
        for cam in args.cameras:
            for quality in ("full", "fast"):
                rows.append(bench(tier, cam, args.width, args.height, args.frames, quality))
    out = {"benchmark": "render_speed", "backend": gl_backend(), "gl_renderer": gl_renderer(),
           "cpu_count": os.cpu_count(), "machine": platform.machine(), "load_avg": os.getloadavg(),
           "results": rows}
    text = json.dumps(out, indent=2)
    print(text)
    if args.json:
        Path(args.json).write_text(text + "\n")


if __name__ == "__main__":
    main()
