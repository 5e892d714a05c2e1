"""`fcca-mj deploy`: JSON lines of positions in, velocity commands out, goals assigned as in training."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fcca_mj import REWARDS
from fcca_mj.cli import main
from fcca_mj.deploy.runner import DeployInputError, FormationRunner, parse_measurement
from fcca_mj.task.formation import assign_goals
from fcca_mj.task.scenario import load_scenario

SHIPPED = REWARDS / "human" / "policy.zip"  # the default shipped policy, trained from scratch
STARTS = np.array([[-5.0, -5.0], [-5.0, -4.0], [-5.0, -3.0]])  # the scenarios' start line
ANCHOR = np.array([4.0, 6.0])


@pytest.fixture(scope="module")
def shipped_onnx(tmp_path_factory):
    from fcca_mj.deploy.export import export_onnx

    out = tmp_path_factory.mktemp("deploy") / "actor.onnx"
    export_onnx(SHIPPED, out, n_random=8, n_rollout=0, latency_runs=3)
    return out


def test_the_runner_assigns_goals_as_the_episodes_do(shipped_onnx):
    cfg = load_scenario("complex")
    vertices = ANCHOR + cfg.desired_offsets()  # the file's offset order: robot 0 -> the top vertex
    runner = FormationRunner(shipped_onnx, vertices)
    runner.step(STARTS)
    np.testing.assert_array_equal(runner.goals, assign_goals(STARTS, vertices))
    assert np.argmax(runner.goals[:, 1]) == np.argmax(STARTS[:, 1])  # the highest robot takes the top vertex
    fixed = FormationRunner(shipped_onnx, vertices, assign="index")
    fixed.step(STARTS)
    np.testing.assert_array_equal(fixed.goals, vertices)
    with pytest.raises(ValueError, match="assign"):
        FormationRunner(shipped_onnx, vertices, assign="nearest")


def test_cli_drives_a_kinematic_team_to_its_goals(shipped_onnx):
    """The subprocess reads positions integrated from its own commands until the team arrives.

    The goals are given in the exported offset order (robot 0 -> the top vertex, paths crossing): the
    runner reassigns them as training did.
    """
    cmd = [sys.executable, "-m", "fcca_mj.deploy.runner", "--actor", str(shipped_onnx), "--anchor", *map(str, ANCHOR),
           "--speed-limit", "1.0"]
    proc = subprocess.Popen(cmd, cwd=Path(__file__).resolve().parents[1], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, bufsize=1)
    pos = STARTS.copy()
    static = np.array([[0.0, 0.0], [8.0, -6.0]])  # off the way
    moving, velocity = np.array([[-7.0, 8.0]]), np.array([[0.5, 0.0]])
    arrived, decisions = False, 0
    try:
        for k in range(400):
            line = {"t": round(0.1 * k, 3), "robots": pos.tolist(), "yaw": [0.0, 0.0, 0.0],
                    "obstacles": np.concatenate([static, moving + 0.1 * k * velocity]).tolist(),
                    "obstacle_velocities": [[0.0, 0.0], [0.0, 0.0], *velocity.tolist()]}
            proc.stdin.write(json.dumps(line) + "\n")
            proc.stdin.flush()
            out = json.loads(proc.stdout.readline())
            assert out["status"] == "ok" and len(out["twist"]) == 3
            if max(out["goal_distance"]) < 0.3:  # the scenarios' goal tolerance
                arrived, decisions = True, k
                break
            step = np.asarray(out["cmd"])
            assert np.linalg.norm(step, axis=1).max() <= 1.0 + 1e-6  # the speed limit holds
            pos = pos + 0.1 * step
    finally:
        proc.stdin.close()
        rc = proc.wait(timeout=60)
        err = proc.stderr.read()
    assert arrived, f"not arrived after 400 decisions: {out['goal_distance']}"
    assert decisions > 100  # about 14 m at <= 1 m/s
    assert rc == 0 and "goals assigned" in err


def test_bad_lines_are_answered_with_a_stop_and_named(shipped_onnx, tmp_path, capsys):
    good = json.dumps({"t": 0.0, "robots": STARTS.tolist()})
    lines = [good, '{"robots": [[0, 0], [1, 1]]}', '{"robots": [[0, 0], [1, 1], [2, 2]], "speed": 3}', "not json",
             json.dumps({"t": 0.1, "robots": [[-4.9, -5.0], None, [-4.9, -3.0]]}), ""]
    src = tmp_path / "in.jsonl"
    src.write_text("\n".join(lines) + "\n")
    rc = main(["deploy", "--actor", str(shipped_onnx), "--goals", "4", "6", "6", "6", "5", "7.732",
               "--input", str(src)])
    cap = capsys.readouterr()
    out = [json.loads(x) for x in cap.out.splitlines()]
    assert rc == 2 and [o["status"] for o in out] == ["ok", "bad_input", "bad_input", "bad_input", "lost"]
    assert all(np.all(np.asarray(o["cmd"]) == 0) for o in out[1:])
    assert "line 2: field 'robots' must hold 3 [x, y] pairs" in cap.err
    assert "line 3: unknown field 'speed'" in cap.err and "line 4: not a JSON object" in cap.err
    assert main(["deploy", "--actor", str(shipped_onnx), "--goals", "1", "2", "--input", str(src)]) == 2
    assert "--goals needs 6 numbers" in capsys.readouterr().err


def test_parse_measurement_fields():
    m = parse_measurement(json.dumps({"t": 1.5, "robots": STARTS.tolist(), "obstacles": [[1, 2], None],
                                      "obstacle_velocities": [[0, 0], [0.1, 0]]}), 3)
    assert m["t"] == 1.5 and m["robots"].shape == (3, 2) and np.isnan(m["obstacles"][1]).all()
    assert parse_measurement(json.dumps({"robots": STARTS.tolist(), "obstacles": []}), 3)["obstacles"].shape == (0, 2)
    with pytest.raises(DeployInputError, match="'robots' is missing"):
        parse_measurement("{}", 3)
    with pytest.raises(DeployInputError, match="obstacle_velocities"):
        parse_measurement(json.dumps({"robots": STARTS.tolist(), "obstacles": [[1, 2]],
                                      "obstacle_velocities": [[0, 0], [1, 1]]}), 3)
    with pytest.raises(DeployInputError, match="'t' must be a time stamp"):
        parse_measurement(json.dumps({"t": "now", "robots": STARTS.tolist()}), 3)
