"""Behaviour cloning (DAgger) of a classic controller: the warm start `train --init-from` accepts."""

import json

import pytest
import torch

from fcca_mj.rl.imitate import imitate
from fcca_mj.rl.train import load_policy, make_config, train

TINY = dict(n_envs=8, n_steps=64, batch_size=512, n_epochs=2, eval_episodes=8, final_eval_episodes=10)


@pytest.mark.slow
def test_dagger_copies_the_scripted_controller_and_warm_starts_ppo(tmp_path):
    # critic_input pinned to the value this test was sized with: the critic takes no part in the fit, but its
    # size changes the random initialization of the actor, and at 3 rounds x 150 steps the fit's outcome
    # still depends on it (measured: round-2 loss 0.03-0.34 across seeds and critic sizes)
    cfg = make_config(scenario="open", encoder="deepset", n_envs=8, log_std_init=-1.5, critic_input="global")
    summary = imitate(cfg, tmp_path / "bc", controller="scripted", rounds=3, steps_per_round=150, epochs=8,
                      eval_episodes=10, progress=False)
    rounds = summary["rounds"]
    assert [r["round"] for r in rounds] == [0, 1, 2]
    assert rounds[-1]["samples"] == 3 * 150 * 8 * 3  # rounds x steps x envs x robots
    assert rounds[-1]["loss"] < 0.05
    # the scripted controller solves `open`; an untrained actor does not (<= 10 %, tests/test_train.py)
    assert summary["success_rate"] >= 0.6, summary
    saved = json.loads((tmp_path / "bc" / "eval.json").read_text())
    assert saved["controller"].startswith("bc:scripted")
    with pytest.raises(FileExistsError):
        imitate(cfg, tmp_path / "bc", controller="scripted", rounds=1, steps_per_round=10, progress=False)

    # PPO warm-started from it with the actor frozen for the whole (short) run: nothing fresh, only the
    # critic moves
    run = tmp_path / "ft"
    status = train(make_config(scenario="open", encoder="deepset", critic_input="global", total_steps=1024,
                               eval_every=1024, init_from=str(tmp_path / "bc"), freeze_actor_steps=10_000, **TINY), run,
                   progress=False)
    assert status["state"] == "finished"
    assert json.loads((run / "warm_start.json").read_text())["fresh"] == []
    before, after = load_policy(tmp_path / "bc").policy.state_dict(), load_policy(run).policy.state_dict()
    actor = [k for k in before if k.startswith(("features_extractor.actor", "action_net")) or k == "log_std"]
    critic = [k for k in before if k.startswith(("features_extractor.critic", "value_net"))]
    assert actor and critic
    assert all(torch.equal(before[k], after[k]) for k in actor)
    assert not all(torch.equal(before[k], after[k]) for k in critic)


def test_imitate_cli_refuses_bad_input(tmp_path):
    import subprocess
    import sys

    run = subprocess.run([sys.executable, "-m", "fcca_mj.cli", "imitate", "--rounds", "0", "--out", str(tmp_path)],
                         capture_output=True, text=True)
    assert run.returncode != 0 and "--rounds must be a positive integer" in run.stderr
    run = subprocess.run([sys.executable, "-m", "fcca_mj.cli", "imitate", "--scenario", "nowhere"],
                         capture_output=True, text=True)
    assert run.returncode != 0 and "nowhere" in run.stderr
