import json
import subprocess
import sys

from fcca_mj.baselines import make_controller
from fcca_mj.rl.evaluate import controller_actor, evaluate
from fcca_mj.task.scenario import load_scenario


def test_compare_writes_table_json_and_chart(tmp_path):
    cfg = load_scenario("simple")
    paths = []
    for name in ("scripted", "apf"):
        out = tmp_path / f"{name}.json"
        evaluate(cfg, "planar", controller_actor(make_controller(name)), name, [0, 1], 4, progress=False, out=out)
        paths.append(str(out))
    r = subprocess.run([sys.executable, "-m", "fcca_mj.cli", "compare", *paths, "--out", str(tmp_path / "t2")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    md = (tmp_path / "t2.md").read_text()
    assert "| scripted | 4 x 2 |" in md and "| apf | 4 x 2 |" in md
    table = json.loads((tmp_path / "t2.json").read_text())
    assert [row["method"] for row in table["rows"]] == ["scripted", "apf"]
    assert (tmp_path / "t2.png").stat().st_size > 10_000
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"schema": "other"}))
    r = subprocess.run([sys.executable, "-m", "fcca_mj.cli", "compare", str(bad)], capture_output=True, text=True)
    assert r.returncode == 2 and "missing key" in r.stderr


def test_chart_labels_every_bar_and_tells_zero_from_missing():
    """A 0 % bar and a missing time look alike as bars: their labels say "0.0 %" and "n/a"."""
    import matplotlib.pyplot as plt

    from fcca_mj.rl.compare import bar_figure
    from fcca_mj.task.metric_schema import TABLE_II_CHART

    def report(name, **m):
        metrics = {"success_rate": 0.0, "collision_rate": 0.0, "avg_time_s": None, "formation_error_sum": 3.0,
                   "hazard_incidents": 0.0, **m}
        return {"controller": name, "scenario": "simple", "tier": "planar", "metrics": metrics}

    fig = bar_figure([report("good", success_rate=0.9, success_rate_std=0.05, collision_rate=0.1, avg_time_s=21.5),
                      report("stuck")])
    labels = {key: [t.get_text() for t in ax.texts] for ax, key in zip(fig.axes, TABLE_II_CHART)}
    units = {key: ax.get_ylabel() for ax, key in zip(fig.axes, TABLE_II_CHART)}
    plt.close(fig)
    assert labels == {"success_rate": ["90.0 %", "0.0 %"], "collision_rate": ["10.0 %", "0.0 %"],
                      "avg_time_s": ["21.50", "n/a"], "formation_error_sum": ["3.0", "3.0"],
                      "hazard_incidents": ["0.00", "0.00"]}
    assert units["success_rate"] == "success rate [%]" and "successful episodes" in units["avg_time_s"]


def test_a_method_of_several_training_runs_is_one_row_of_their_mean_and_spread(tmp_path):
    """--method NAME JSON...: the runs' mean ± their sample std, each run listed beneath; runs of one method
    must share the protocol, and a forgotten name is refused."""
    import statistics

    cfg = load_scenario("simple")
    runs = []
    for name in ("scripted", "apf"):  # two controllers stand in for two training seeds of one method
        out = tmp_path / f"{name}.json"
        evaluate(cfg, "planar", controller_actor(make_controller(name)), name, [0, 1], 4, progress=False, out=out)
        runs.append(json.loads(out.read_text()))
    paths = [str(tmp_path / "scripted.json"), str(tmp_path / "apf.json")]
    r = subprocess.run([sys.executable, "-m", "fcca_mj.cli", "compare", paths[1], "--method", "both", *paths,
                        "--out", str(tmp_path / "t2")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    table = json.loads((tmp_path / "t2.json").read_text())
    assert [row["method"] for row in table["rows"]] == ["apf", "both"]
    both = table["rows"][1]
    assert [run["method"] for run in both["runs"]] == ["scripted", "apf"]
    for key in ("success_rate", "formation_error_sum", "avg_accel"):
        values = [run["metrics"][key] for run in runs]
        assert both["metrics"][key] == statistics.fmean(values)
        assert both["metrics"][f"{key}_std"] == statistics.stdev(values)
    md = (tmp_path / "t2.md").read_text()
    assert "| **both** | 4 x 2 x 2 runs |" in md and "| *scripted* | 4 x 2 |" in md and "| apf | 4 x 2 |" in md
    assert "standard deviation across the runs" in md

    other = tmp_path / "other.json"  # the same controller on other evaluation seeds
    evaluate(cfg, "planar", controller_actor(make_controller("apf")), "apf", [5], 4, progress=False, out=other)
    r = subprocess.run([sys.executable, "-m", "fcca_mj.cli", "compare", "--method", "mixed", paths[0], str(other),
                        "--out", str(tmp_path / "bad")], capture_output=True, text=True)
    assert r.returncode == 2 and "--method mixed" in r.stderr and "same protocol" in r.stderr
    r = subprocess.run([sys.executable, "-m", "fcca_mj.cli", "compare", "--method", *paths], capture_output=True,
                       text=True)
    assert r.returncode == 2 and "the first value is the method's name" in r.stderr
    r = subprocess.run([sys.executable, "-m", "fcca_mj.cli", "compare", "--method", "human"], capture_output=True,
                       text=True)
    assert r.returncode == 2 and "--method human: no eval JSON" in r.stderr
    r = subprocess.run([sys.executable, "-m", "fcca_mj.cli", "compare"], capture_output=True, text=True)
    assert r.returncode == 2 and "no eval JSON to compare" in r.stderr
