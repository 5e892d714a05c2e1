"""The trained policy shipped beside its reward reproduces the success rate in its eval.json (issue #3)."""

import base64
import hashlib
import json
import subprocess
import sys
import zipfile

import pytest

from fcca_mj import REWARDS

SHIPPED = sorted(p.parent for p in REWARDS.glob("*/policy.zip"))


def test_a_trained_policy_is_shipped_with_its_eval():
    assert SHIPPED, "no rewards/<name>/policy.zip"
    for reward in SHIPPED:
        report = json.loads((reward / "eval.json").read_text())
        assert report["scenario"] == "complex" and report["tier"] == "planar"
        assert report["seeds"] == [0, 1, 2] and report["episodes"] == 300  # the paper's protocol


def test_the_shipped_policy_is_the_one_its_sha256_names():
    for reward in SHIPPED:
        digest, name = (reward / "policy.zip.sha256").read_text().split()
        assert name == "policy.zip"
        assert hashlib.sha256((reward / "policy.zip").read_bytes()).hexdigest() == digest, \
            f"{reward}/policy.zip changed: retrain/re-evaluate it and update eval.json and policy.zip.sha256"


def test_a_policy_saved_before_the_package_moved_into_folders_loads():
    """SB3 pickles the policy class by its module path; the BC-based zip names the old `fcca_mj.policy`.

    `load_policy` (and the resume path of `train`) hand SB3 the class instead (`custom_objects`), so the
    zip's own path is never imported.
    """
    from fcca_mj.rl.policy import CTDEPolicy
    from fcca_mj.rl.train import load_policy

    old = REWARDS / "progress_safe" / "policy.zip"
    data = json.loads(zipfile.ZipFile(old).read("data"))
    assert data["policy_class"]["__module__"] == "fcca_mj.policy", "the zip no longer tests the old path"
    for reward in SHIPPED:
        assert type(load_policy(reward / "policy.zip").policy) is CTDEPolicy


def test_what_a_run_saves_names_no_fcca_mj_module_but_the_policy_class(tiny_policy):
    """Anything else pickled by module path would stop loading when a module moves: only the policy class,
    which every load replaces, may name one."""
    data = json.loads(zipfile.ZipFile(tiny_policy / "policy.zip").read("data"))
    assert data["policy_class"]["__module__"] == "fcca_mj.rl.policy"
    for key, value in data.items():
        serialized = isinstance(value, dict) and ":serialized:" in value
        pickled = base64.b64decode(value[":serialized:"]) if serialized else b""
        assert key == "policy_class" or (b"fcca_mj" not in pickled and "fcca_mj." not in json.dumps(value)), key
    assert b"fcca_mj" not in (tiny_policy / "vecnormalize.pkl").read_bytes()


@pytest.mark.slow
@pytest.mark.parametrize("reward", SHIPPED, ids=lambda p: p.name)
def test_fcca_mj_eval_reproduces_the_shipped_success_rate(reward, tmp_path):
    shipped = json.loads((reward / "eval.json").read_text())
    out = tmp_path / "eval.json"
    run = subprocess.run([sys.executable, "-m", "fcca_mj.cli", "eval", "--policy", str(reward / "policy.zip"),
                          "--scenario", "complex", "--tier", "planar", "--episodes", "300", "--seeds", "0",
                          "--json", str(out), "--quiet"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    report = json.loads(out.read_text())
    assert report["controller"] == f"ppo:{reward.name}"  # named after the directory the policy lives in
    again = report["per_seed"]["0"]["success_rate"]
    assert abs(again - shipped["per_seed"]["0"]["success_rate"]) <= 0.03, (again, shipped["per_seed"]["0"])
