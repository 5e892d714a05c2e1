import json
import subprocess
import sys

from fcca_mj.baselines import make_controller
from fcca_mj.evaluate import controller_actor, evaluate
from fcca_mj.scenario import load_scenario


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
