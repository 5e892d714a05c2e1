import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture(scope="session")
def tiny_policy(tmp_path_factory):
    """A tiny PPO run on `open` (a few hundred steps: the architecture and the files, not skill)."""
    import fcca_mj.rl.train as T

    out = tmp_path_factory.mktemp("tiny") / "run"
    status = T.train(T.make_config(scenario="open", total_steps=384, n_envs=2, n_steps=64, n_epochs=1,
                                   batch_size=128, eval_every=10**6, eval_episodes=1, final_eval_episodes=1),
                     out, progress=False)
    assert status["state"] == "finished"
    return out
