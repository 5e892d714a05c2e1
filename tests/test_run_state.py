"""Run directories tell the truth and never block: the lock is atomic, status.json is current, and a
failed or killed run can be started again with the flag the message names."""

import json
import multiprocessing
import os
import socket
import zipfile

import pytest

from fcca_mj import REWARDS
from fcca_mj import run_state
from fcca_mj.rl.train import TrainError, make_config, train
from fcca_mj.run_lock import RunLock

# no curriculum: NAN_REWARD misbehaves only far from the goals, where the real start lies
TINY = dict(n_envs=4, n_steps=32, batch_size=128, n_epochs=1, eval_every=10_000, eval_episodes=2,
            final_eval_episodes=2, curriculum="none")
NAN_REWARD = ("def compute_reward(obs):\n    if obs.agent.goal_distance.min() > 11.5:\n"
              "        return np.zeros(3) + np.log(-1.0 * np.ones(3)), {}\n    return np.zeros(3), {}\n")


def _contend(run_dir, barrier, hold, results):
    barrier.wait()  # all four try at the same moment
    try:
        with RunLock(run_dir):
            results.put("held")
            hold.wait()  # keep it until every contender has tried
    except RuntimeError:
        results.put("refused")
        hold.wait()


def test_exactly_one_of_several_racing_processes_gets_the_lock(tmp_path):
    ctx = multiprocessing.get_context("fork")
    for trial in range(10):
        run_dir = tmp_path / f"run{trial}"
        run_dir.mkdir()
        if trial % 2:  # a lock file left by a killed process must not matter
            (run_dir / ".lock").write_text(f"999999999@{socket.gethostname()}\n")
        barrier, hold, results = ctx.Barrier(4), ctx.Barrier(4), ctx.Queue()
        procs = [ctx.Process(target=_contend, args=(run_dir, barrier, hold, results)) for _ in range(4)]
        for p in procs:
            p.start()
        outcomes = sorted(results.get(timeout=30) for _ in procs)
        for p in procs:
            p.join(timeout=30)
        assert outcomes == ["held", "refused", "refused", "refused"], (trial, outcomes)
        assert not (run_dir / ".lock").exists()


def test_the_lock_names_its_holder_and_goes_with_its_process(tmp_path):
    with RunLock(tmp_path, TrainError):
        with pytest.raises(TrainError, match=f"in use by process {os.getpid()}"):
            RunLock(tmp_path, TrainError).__enter__()
    with RunLock(tmp_path, TrainError):  # released: it can be taken again
        pass


def _reward(tmp_path, source=NAN_REWARD):
    path = tmp_path / "reward.py"
    path.write_text(source)
    return str(path)


def test_a_failed_run_starts_again_with_the_flag_its_message_names(tmp_path):
    cfg = make_config(reward=_reward(tmp_path), scenario="open", total_steps=300, **TINY)
    run = tmp_path / "run"
    assert train(cfg, run, progress=False)["state"] == "failed"
    with pytest.raises(TrainError, match=r"failed at .*start it again with --overwrite") as info:
        train(cfg, run, progress=False)
    assert "--resume" not in str(info.value)
    with pytest.raises(TrainError, match="no checkpoint to continue from; start it again with --overwrite"):
        train(cfg, run, resume=True, progress=False)
    (run / "unrelated.txt").write_text("mine")
    good = make_config(reward=str(REWARDS / "goal_only"), scenario="open", total_steps=300, **TINY)
    status = train(good, run, progress=False, overwrite=True)
    assert status["state"] == "finished" and json.loads((run / "config.json").read_text())["reward"] == good.reward
    assert (run / "unrelated.txt").read_text() == "mine"  # only the run's own files are replaced
    with pytest.raises(TrainError, match="finished run .*choose another --out, or replace it with --overwrite"):
        train(good, run, progress=False)


def test_a_killed_run_is_named_so_and_can_be_replaced(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text("{}")
    run_state.write_status(run, "running", env_steps=1234)  # its process was killed: nobody holds the lock
    (run / ".lock").write_text(f"999999999@{socket.gethostname()}\n")
    cfg = make_config(reward=str(REWARDS / "goal_only"), scenario="open", total_steps=300, **TINY)
    with pytest.raises(TrainError, match="killed at 1234 env steps .*start it again with --overwrite"):
        train(cfg, run, progress=False)
    assert train(cfg, run, progress=False, overwrite=True)["state"] == "finished"


def test_status_json_is_rewritten_while_running(tmp_path, monkeypatch):
    writes = []
    real = run_state.write_status

    def spy(run, state, **fields):
        writes.append((state, fields.get("env_steps"), fields.get("wall_time_s")))
        return real(run, state, **fields)

    monkeypatch.setattr(run_state, "write_status", spy)
    cfg = make_config(reward=str(REWARDS / "goal_only"), scenario="open", total_steps=400, **TINY)
    train(cfg, tmp_path / "run", progress=False)
    running = [w for w in writes if w[0] == "running"]
    steps = [w[1] for w in running]
    assert steps[0] == 0 and steps == sorted(steps) and steps[-1] >= 400 and len(set(steps)) >= 4  # every rollout
    assert all(w[2] is not None for w in running)
    assert json.loads((tmp_path / "run" / "status.json").read_text())["state"] == "finished"


@pytest.mark.parametrize("content", [b"", b"PK\x03\x04 truncated", os.urandom(4096)])
def test_a_corrupt_init_from_is_refused_before_anything_is_written(tmp_path, content):
    bad = tmp_path / "policy.zip"
    bad.write_bytes(content)
    cfg = make_config(reward=str(REWARDS / "goal_only"), scenario="open", total_steps=300, init_from=str(bad), **TINY)
    with pytest.raises(TrainError, match="cannot be loaded"):
        train(cfg, tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()


def test_a_truncated_real_policy_is_refused_by_name(tmp_path, tiny_policy):
    data = (tiny_policy / "policy.zip").read_bytes() if tiny_policy.is_dir() else tiny_policy.read_bytes()
    cut = tmp_path / "cut.zip"
    cut.write_bytes(data[: len(data) // 2])
    from fcca_mj.rl.train import load_policy

    with pytest.raises(TrainError, match="cut.zip cannot be loaded"):
        load_policy(cut)
    assert zipfile.is_zipfile(cut) is False
