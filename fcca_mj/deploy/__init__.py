"""Taking a trained policy to robots: the pre-deployment check, videos, ONNX export and the robot runner.

- `sim2sim`: the same episodes in the training setting and under what deployment changes, with a gate;
- `render`: headless MP4 video and trajectory plots of an episode;
- `export`: the deployable actor as ONNX, checked against torch;
- `runner`: the JSON-lines robot runner (`python -m fcca_mj.deploy.runner`), numpy and onnxruntime only.

Imports `fcca_mj.task`, `fcca_mj.rl`, `fcca_mj.sim` and the shared top-level modules, and from `design`
only `confidence` (the sim-to-sim gate's intervals). `runner` imports nothing but numpy, onnxruntime and
`fcca_mj.task`'s numpy-only `formation` and `observe`; this file imports nothing, so it runs on a robot.
"""
