"""Taking a trained policy to robots: the pre-deployment check, videos, ONNX export and the robot runner.

- `sim2sim`: the same episodes in the training setting and under what deployment changes, with a gate;
- `render`: headless MP4 video and trajectory plots of an episode;
- `export`: the deployable actor as ONNX, checked against torch;
- `runner`: the JSON-lines robot runner (`python -m fcca_mj.deploy.runner`), numpy and onnxruntime only.

May import `fcca_mj.sim`, `fcca_mj.task`, `fcca_mj.baselines`, `fcca_mj.rl` and the shared top-level
modules; nothing from `design`. `runner` imports nothing but numpy, onnxruntime and the numpy-only
`fcca_mj.task.formation`, `fcca_mj.task.observe` and `fcca_mj.sim.kinematics`; this file imports
nothing, so the runner runs on a robot.
"""
