"""The reward sandbox: hostile files are refused with the right rule and line; good files work and pickle."""

import pickle
import time

import numpy as np
import pytest

from fcca_mj.design import reward_api as ra
from fcca_mj.task.observe import sample_reward_obs

GOOD = """\
WEIGHTS = {"progress": 5.0, "collision": 50.0}


def progress(obs):
    return obs.previous.goal_distance - obs.agent.goal_distance


def compute_reward(obs) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    comps = {"progress": WEIGHTS["progress"] * progress(obs),
             "collision": -WEIGHTS["collision"] * obs.events.collision}
    total = np.zeros(len(obs.agent.speed))
    for name, value in comps.items():
        total = total + value
    return total, comps
"""

OK_FN = "def compute_reward(obs):\n    r = obs.agent.speed * 1.0\n    return r, {'speed': r}\n"


def rejected(source, **kwargs) -> ra.RewardRejected:
    with pytest.raises(ra.RewardRejected) as info:
        ra.compile_reward(source, **kwargs)
    return info.value


# (source, rule, line): each refused statically or on the sample runs, with one message naming both
HOSTILE = {
    "import": ("import os\n" + OK_FN, "no-import", 1),
    "from-import": ("from x import y\n" + OK_FN, "no-import", 1),
    "dunder-import": (OK_FN + "x = __import__('os')\n", "no-import", 4),
    "obs-class": ("def compute_reward(obs):\n    c = obs.__class__\n    return obs.agent.speed, {}\n", "no-dunder", 2),
    "bases": (OK_FN + "b = ().__class__.__bases__\n", "no-dunder", 4),
    "open": (OK_FN + "f = open('f')\n", "no-io", 4),
    "eval": (OK_FN + "x = eval('1')\n", "no-exec", 4),
    "exec": (OK_FN + "exec('x = 1')\n", "no-exec", 4),
    "getattr": (OK_FN + "f = getattr(np, 'load')\n", "no-introspection", 4),
    "globals": (OK_FN + "g = globals()\n", "no-introspection", 4),
    "np.load": ("def compute_reward(obs):\n    a = np.load('x.npy')\n    return a, {}\n", "numpy-attribute", 2),
    "np.lib.format": (OK_FN + "fmt = np.lib.format\n", "numpy-attribute", 4),
    "np.ctypeslib": (OK_FN + "c = np.ctypeslib\n", "numpy-attribute", 4),
    "np.linalg.x": (OK_FN + "f = np.linalg.lapack_lite\n", "numpy-attribute", 4),
    "tofile": ("def compute_reward(obs):\n    obs.agent.speed.tofile('x')\n    return obs.agent.speed, {}\n",
               "attribute-not-allowed", 2),
    "private": (OK_FN + "_x = 1\n", "no-private", 4),
    "unknown-name": ("def compute_reward(obs):\n    return os.getcwd(), {}\n", "unknown-name", 2),
    "print": ("def compute_reward(obs):\n    print(obs)\n    return obs.agent.speed, {}\n", "no-io", 2),
    "attr-assign": ("def compute_reward(obs):\n    obs.dt = 1\n    return obs.agent.speed, {}\n",
                    "no-attribute-assignment", 2),
    "class": ("class A:\n    pass\n" + OK_FN, "no-class", 1),
    "format-width": (OK_FN + "s = f'{1:0999999999d}'\n", "format-spec", 4),
    "format-dynamic": (OK_FN + "w = 5\ns = f'{1:{w}d}'\n", "format-spec", 5),
    "global": ("N = 0\ndef compute_reward(obs):\n    global N\n    return obs.agent.speed, {}\n", "no-global", 3),
    "bare-except": ("def compute_reward(obs):\n    try:\n        x = 1\n    except:\n        x = 2\n"
                    "    return obs.agent.speed, {}\n", "no-bare-except", 4),
    "finally": ("def compute_reward(obs):\n    try:\n        x = 1\n    finally:\n        x = 2\n"
                "    return obs.agent.speed, {}\n", "no-finally", 5),
    "missing": ("def reward(obs):\n    return obs.agent.speed, {}\n", "missing-compute-reward", None),
    "signature": ("def compute_reward(obs, action):\n    return obs.agent.speed, {}\n", "signature", 1),
    "syntax": ("def compute_reward(obs):\n    x = (1 +\n    return x, {}\n", "syntax-error", 2),
    "match": ("def compute_reward(obs):\n    match 1:\n        case 1:\n            pass\n"
              "    return obs.agent.speed, {}\n", "restricted-python", 2),
    "nan": ("def compute_reward(obs):\n    return obs.agent.speed * np.nan, {}\n", "non-finite", 1),
    "nan-component": ("def compute_reward(obs):\n    return obs.agent.speed, {'x': np.log(obs.agent.goal_distance)}\n",
                      "non-finite", 1),
    "shape": ("def compute_reward(obs):\n    return obs.agent.goal, {}\n", "reward-shape", 1),
    "scalar": ("def compute_reward(obs):\n    return 1.0, {}\n", "reward-shape", 1),
    "component-shape": ("def compute_reward(obs):\n    return obs.agent.speed, {'g': obs.agent.goal}\n",
                        "component-shape", 1),
    "not-tuple": ("def compute_reward(obs):\n    return obs.agent.speed\n", "return-type", 1),
    "raises": ("def compute_reward(obs):\n    d = {}\n    return d['missing'], {}\n", "runtime-error", 3),
    "module-raises": ("x = 1 / 0\n" + OK_FN, "runtime-error", 1),
    "state": ("S = {'n': 0}\ndef compute_reward(obs):\n    S['n'] = S['n'] + 1\n    return obs.agent.speed, {}\n",
              "runtime-error", 3),
    "runtime-guard": ("def compute_reward(obs):\n    f = obs.agent.sum\n    return obs.agent.speed, {}\n",
                      "runtime-error", 2),
    "huge-list": ("def compute_reward(obs):\n    x = [0] * 10 ** 9\n    return obs.agent.speed, {}\n",
                  "size-limit", 2),
    "huge-int": ("def compute_reward(obs):\n    x = 10 ** 10 ** 8\n    return obs.agent.speed, {}\n",
                 "size-limit", 2),
    "huge-array": ("def compute_reward(obs):\n    x = np.ones(10 ** 9)\n    return obs.agent.speed, {}\n",
                   "size-limit", 2),
}


@pytest.mark.parametrize("case", sorted(HOSTILE))
def test_hostile_file_refused_with_rule_and_line(case):
    source, rule, line = HOSTILE[case]
    err = rejected(source)
    assert err.rule == rule, str(err)
    assert err.line == line, str(err)
    msg = str(err)
    assert msg.endswith(f"(rule: {rule})") and "\n" not in msg
    assert msg.startswith(f"reward.py line {line}:" if line else "reward.py:")


def test_static_refusals_need_no_run():
    with pytest.raises(ra.RewardRejected, match="no-import"):
        ra.check_source("import os\n" + OK_FN)
    ra.check_source(GOOD)
    # check_source does not run the file: a runtime problem passes it
    ra.check_source("def compute_reward(obs):\n    return obs.agent.speed * np.nan, {}\n")


def test_first_problem_in_source_order_is_reported():
    err = rejected("x = 1\ny = open('a')\nimport os\n" + OK_FN)
    assert (err.line, err.rule) == (2, "no-io")


def test_syntax_error_names_the_line_and_text():
    err = rejected("def compute_reward(obs):\n    return obs.agent.speed, {}\n\ndef f(:\n    pass\n")
    assert err.rule == "syntax-error" and err.line == 4 and "def f(:" in str(err)


@pytest.mark.parametrize("body", [
    "    while True:\n        pass\n",
    "    try:\n        while True:\n            x = 1\n    except Exception:\n        pass\n"
    "    return obs.agent.speed, {}\n",
    "    return f(60), {}\n",
])
def test_endless_code_is_interrupted_by_the_time_bound(body):
    source = "def f(n):\n    return f(n - 1) + f(n - 1) if n else 1\n\ndef compute_reward(obs):\n" + body
    t0 = time.perf_counter()
    err = rejected(source, time_limit_s=0.02)  # hard per-call bound: max(10 x 0.02, 0.25) s of CPU
    assert err.rule == "time-limit" and err.line is not None
    assert time.perf_counter() - t0 < 5.0


def test_slow_reward_refused_on_mean_time():
    source = ("def compute_reward(obs):\n    s = 0.0\n    for i in range(20000):\n        s = s + 1.0\n"
              "    return obs.agent.speed, {}\n")
    err = rejected(source, time_limit_s=1e-4)
    assert err.rule == "time-limit" and "per call on average" in str(err)


def test_good_file_compiles_and_pickles():
    fn = ra.compile_reward(GOOD)
    assert fn.component_names == ["progress", "collision"]
    obs = sample_reward_obs(3, 7)
    r, comps = fn(obs)
    assert r.shape == (3,) and r.dtype == np.float64 and set(comps) == {"progress", "collision"}
    np.testing.assert_allclose(r, comps["progress"] + comps["collision"])
    clone = pickle.loads(pickle.dumps(fn))
    r2, comps2 = clone(obs)
    np.testing.assert_array_equal(r, r2)
    for k in comps:
        np.testing.assert_array_equal(comps[k], comps2[k])
    assert clone.source == fn.source and clone.component_names == fn.component_names


def test_errors_pickle():
    err = rejected("import os\n" + OK_FN)
    back = pickle.loads(pickle.dumps(err))
    assert str(back) == str(err) and back.rule == "no-import" and back.line == 1


def test_runtime_failure_in_use_is_a_clear_reward_error():
    source = ("def compute_reward(obs):\n    if obs.step > 1000:\n        return obs.agent.speed * np.nan, {}\n"
              "    return obs.agent.speed, {}\n")
    fn = ra.compile_reward(source)
    obs = sample_reward_obs(3, 0)
    obs.step = 5000
    with pytest.raises(ra.RewardError) as info:
        fn(obs)
    assert info.value.rule == "non-finite" and isinstance(info.value, Exception)


def test_annotations_are_ignored_and_numpy_idioms_work():
    source = """\
A = np.array([1.0, 2.0, 3.0])
W: dict = {"a": 2.0}


def compute_reward(obs: "RewardObs") -> tuple[np.ndarray, dict[str, np.ndarray]]:
    r = np.zeros(3)
    r[obs.events.collision] = -1.0
    d = np.linalg.norm(obs.agent.velocity - obs.previous.velocity, axis=-1)
    n = 0
    for i, v in enumerate(obs.agent.speed):
        n += 1
    pairs = [a * b for a, b in zip(A, obs.agent.speed)]
    with np.errstate(divide="ignore"):
        x = np.where(obs.agent.speed > 0, 1.0 / np.maximum(obs.agent.speed, 1e-6), 0.0)
    key = max(W, key=lambda k: W[k])
    return r + W[key] * d + math.tanh(0.5) + np.asarray(pairs) * 0.0 + 0.0 * x, {"d": d, "n": float(n)}
"""
    fn = ra.compile_reward(source)
    r, comps = fn(sample_reward_obs(3, 2))
    assert r.shape == (3,) and comps["n"].tolist() == [3.0, 3.0, 3.0]


def test_runtime_guards():
    with pytest.raises(AttributeError):
        ra._guarded_getattr(ra._NP, "load")
    with pytest.raises(AttributeError):
        ra._guarded_getattr(np.zeros(3), "tofile")
    with pytest.raises(AttributeError):
        ra._guarded_getattr(sample_reward_obs(3, 0), "__class__")
    with pytest.raises(AttributeError):
        ra._NP.lib
    with pytest.raises(TypeError):
        ra._guarded_write(sample_reward_obs(3, 0))
    assert ra._guarded_getattr(sample_reward_obs(3, 0), "agent") is not None


def test_load_reward_missing_path_names_it(tmp_path):
    missing = tmp_path / "nope"
    with pytest.raises(FileNotFoundError, match="nope"):
        ra.load_reward(missing)
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "reward.py").write_text(GOOD)
    fn = ra.load_reward(tmp_path / "r")
    assert fn.path == str(tmp_path / "r" / "reward.py")
    assert ra.load_reward(tmp_path / "r" / "reward.py")(sample_reward_obs(3, 1))[0].shape == (3,)


def test_time_bound_works_outside_the_main_thread():
    import threading

    fn = ra.compile_reward("def compute_reward(obs):\n    if obs.step == -1:\n        while True:\n            pass\n"
                           "    return obs.agent.speed, {}\n")
    obs = sample_reward_obs(3, 0)
    obs.step = -1
    caught = []
    worker = threading.Thread(target=lambda: caught.append(pytest.raises(ra.RewardError, fn, obs).value))
    worker.start()
    worker.join(timeout=10)
    assert not worker.is_alive() and caught[0].rule == "time-limit" and caught[0].line == 3


def test_per_agent_promise_is_checked():
    from fcca_mj.design.reward_api import RewardRejected, compile_reward

    team_max = ("PER_AGENT = True\n"
                "def compute_reward(obs):\n"
                "    r = np.zeros(len(obs.agent.speed)) + np.max(obs.agent.goal_distance)\n"
                "    return r, {}\n")
    with pytest.raises(RewardRejected, match="per-agent"):
        compile_reward(team_max)
    honest = team_max.replace("np.max(obs.agent.goal_distance)", "obs.agent.goal_distance")
    assert compile_reward(honest).per_agent
    assert not compile_reward(team_max.replace("PER_AGENT = True\n", "")).per_agent


# --- nothing a reward does may crash, hang or blow up the process that loads or uses it -------------------

from fcca_mj.design import reward_isolation  # noqa: E402

SPEED = "    return obs.agent.speed, {}\n"


def test_lazily_imported_numpy_internals_work_in_the_sandbox():
    # the first ufunc.outer imports numpy internals from C through the sandbox's builtins: this crashed
    fn = ra.compile_reward("def compute_reward(obs):\n    d = np.subtract.outer(obs.agent.speed, obs.agent.speed)\n"
                           "    return d.sum(axis=1), {}\n")
    obs = sample_reward_obs(3, 1)
    s = obs.agent.speed
    np.testing.assert_allclose(fn(obs)[0], (s[:, None] - s[None, :]).sum(axis=1))
    err = rejected("def compute_reward(obs):\n    x = np.zeros((2, 2)).sum(axis=3)\n" + SPEED)
    assert err.rule == "runtime-error" and "AxisError" in str(err) and "__import__" not in str(err)


def test_a_crash_during_validation_is_a_refusal_naming_the_signal(monkeypatch):
    import os
    import signal

    def crash(self, on_call=None):
        on_call("compute_reward on the sample observation 0")
        os.kill(os.getpid(), signal.SIGSEGV)

    monkeypatch.setattr(ra.RewardFunction, "_validate", crash)  # inherited by the forked child
    err = rejected(OK_FN)
    assert err.rule == "crashed" and "killed by signal 11 (SIGSEGV, segmentation fault)" in str(err)
    assert "sample observation 0" in str(err)


def test_a_call_stuck_inside_one_c_operation_is_killed(monkeypatch):
    def stuck(self, on_call=None):
        on_call("compute_reward on the sample observation 2")
        sum(range(10 ** 12))  # one C call: no Python-level check can interrupt it

    monkeypatch.setattr(ra.RewardFunction, "_validate", stuck)
    t0 = time.perf_counter()
    err = rejected(OK_FN, time_limit_s=0.01)  # per call: max(10 x 0.01, 0.25) s; killed at 2 x that + 1 s of CPU
    assert err.rule == "time-limit" and "inside a single operation" in str(err) and "observation 2" in str(err)
    assert time.perf_counter() - t0 < 30


def test_validation_has_a_wall_clock_limit(monkeypatch):
    monkeypatch.setattr(ra.RewardFunction, "_validate", lambda self, on_call=None: time.sleep(60))
    monkeypatch.setattr(reward_isolation, "WALL_LIMIT_S", 1.0)
    t0 = time.perf_counter()
    err = rejected(OK_FN)
    assert err.rule == "time-limit" and "wall-clock" in str(err) and time.perf_counter() - t0 < 60


# each used to run for minutes, hang or allocate gigabytes inside a single C call
UNBOUNDED = {
    "einsum-operands": ("    a = obs.agent.speed\n    x = np.einsum(*(['i'] + [a] * 30))\n", "size-limit"),
    "math-prod": ("    x = math.prod(range(1, 90000))\n", "size-limit"),
    "int-squaring": ("    x = 3\n    for i in range(40):\n        x = x * x\n", "size-limit"),
    "concatenate": ("    x = np.concatenate([np.zeros(10000)] * 1000)\n", "size-limit"),
    "list-extend": ("    x = [1]\n    for i in range(40):\n        x.extend(x)\n", "size-limit"),
    "list-doubling": ("    x = [1]\n    for i in range(40):\n        x = x + x\n", "size-limit"),
    "broadcast": ("    a = np.linspace(0, 1, 10000)\n    x = a[:, None] * a[None, :]\n", "size-limit"),
    "ufunc-outer": ("    a = np.linspace(0, 1, 10000)\n    x = np.add.outer(a, a)\n", "size-limit"),
    "object-array": ("    x = np.array([10 ** 3000, 1])\n", "size-limit"),
    "format": ("    x = '%0999999999d' % 1\n", "size-limit"),
    "string-dtype": ("    x = np.ones(1, dtype='S1000000000')\n", "size-limit"),
    "string-array": ("    x = np.array(['a' * 100000] * 100000)\n", "size-limit"),
    "astype-object": ("    x = np.arange(10).astype('O')\n", "size-limit"),
    "list-operand": ("    a = np.linspace(0, 1, 10000)\n    x = a[:, None] * [1.0] * 1 + a[:, None] * list(a)\n",
                     "size-limit"),
    "sum-of-lists": ("    x = sum([[0] * 100000] * 1000, [])\n", "size-limit"),
    "sum-broadcast": ("    a = np.linspace(0, 1, 10000)\n    x = sum([a[:, None], a[None, :]])\n", "size-limit"),
    "index-broadcast": ("    a = np.zeros(10)\n    i = np.zeros(10000, int)\n    x = a[i[:, None], i[None, :]]\n",
                        "size-limit"),
    "method-dot": ("    a = np.linspace(0, 1, 1000000).reshape(1000, 1000)\n    x = a.dot(a)\n", "size-limit"),
    "svd-loop": ("    a = np.ones((100, 100))\n    for i in range(60):\n        u = np.linalg.svd(a)\n", "time-limit"),
}


@pytest.mark.parametrize("case", sorted(UNBOUNDED))
def test_unbounded_work_is_refused_quickly(case):
    body, rule = UNBOUNDED[case]
    t0 = time.perf_counter()
    err = rejected("def compute_reward(obs):\n" + body + SPEED, time_limit_s=0.01)
    assert err.rule == rule and err.line is not None, str(err)
    assert time.perf_counter() - t0 < 60  # wall clock on a busy machine; unbounded, these ran for minutes


def test_a_memory_bomb_is_a_refusal():
    body = ("    a = np.linspace(0, 1, 1000)\n    keep = []\n    for i in range(100000):\n"
            "        keep.append(a[:, None] + a[None, :] + i)\n")
    err = rejected("def compute_reward(obs):\n" + body + SPEED, time_limit_s=1.0)  # memory runs out first
    assert err.rule == "memory-limit" and err.line == 5 and "exceeded the memory limit" in str(err)


def test_late_misbehaviour_is_bounded_at_call_time():
    # passes validation (sample steps are < 300), then runs heavy C calls: the per-call CPU limit (0.25 s)
    # interrupts it right after one returns. The work left is 960 SVDs of 100 x 100, several times the limit
    # even on a fast CPU (240 took about 0.5 s on one CI machine)
    fn = ra.compile_reward("def compute_reward(obs):\n    if obs.step > 1000:\n        a = np.ones((100, 100))\n"
                           "        for i in range(60):\n            u = [np.linalg.svd(a) for j in range(16)]\n"
                           + SPEED,
                           time_limit_s=0.01)
    obs = sample_reward_obs(3, 0)
    obs.step = 5000
    t0 = time.process_time()
    with pytest.raises(ra.RewardError) as info:
        fn(obs)
    assert info.value.rule == "time-limit" and info.value.line in (4, 5)
    assert time.process_time() - t0 < 2.0  # the limit is 0.25 s of CPU; one SVD is a few ms
    obs.step = 0
    assert fn(obs)[0].shape == (3,)  # the timer is disarmed: later calls run normally


@pytest.mark.parametrize("source, rule", [
    ("def compute_reward(obs, seen=[]):\n" + SPEED, "mutable-default"),
    ("def compute_reward(obs, w={'a': 1}):\n" + SPEED, "mutable-default"),
    ("W = {'a': 1.0}\ndef compute_reward(obs, w=W):\n" + SPEED, "mutable-default"),
    ("f = lambda x, acc=[]: x\ndef compute_reward(obs):\n" + SPEED, "mutable-default"),
    ("G = (x for x in range(3))\ndef compute_reward(obs):\n" + SPEED, "module-state"),
    ("M = map(abs, [1, -2])\ndef compute_reward(obs):\n" + SPEED, "module-state"),
])
def test_state_across_calls_is_refused(source, rule):
    err = rejected(source)
    assert err.rule == rule and "pure function of obs" in str(err)


def test_module_level_containers_are_frozen_at_every_depth():
    # an array inside a tuple used to stay writable: a counter across calls
    err = rejected("A = (np.zeros(3), [np.zeros(3)])\ndef compute_reward(obs):\n    A[0][0] = A[0][0] + 1\n"
                   "    return obs.agent.speed + A[0][0], {}\n")
    assert err.rule == "runtime-error" and err.line == 3 and "read-only" in str(err)
    err = rejected("A = ({'n': [0]},)\ndef compute_reward(obs):\n    A[0]['n'].append(1)\n" + SPEED)
    assert err.rule == "runtime-error" and err.line == 3
    fn = ra.compile_reward("A = (1.0, (2.0,), {'k': np.ones(3)})\ndef compute_reward(obs, k=('a', -1)):\n"
                           "    return obs.agent.speed * A[2]['k'], {}\n")
    assert fn(sample_reward_obs(3, 0))[0].shape == (3,)
