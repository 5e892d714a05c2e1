"""The metric schema: every metric evaluation produces has an entry, and each table built from it shows
the columns its group names, titled and formatted by the schema."""

from __future__ import annotations

import dataclasses

import numpy as np

from fcca_mj.task import metric_schema as S
from fcca_mj.task.metric_schema import METRICS, metrics_of
from fcca_mj.task.metrics import EpisodeMetrics, aggregate


def report(controller: str = "x", **metrics) -> dict:
    base = {"success_rate": 0.9, "success_rate_std": 0.05, "collision_rate": 0.1, "timeout_rate": 0.0,
            "hazard_incidents": 1.25, "hazard_steps": 3.5, "formation_error": 0.06912, "formation_error_sum": 8.04,
            "avg_time_s": 11.4, "avg_accel": 0.512, "episodes": 20}
    return {"schema": "fcca-mj/eval/v1", "controller": controller, "scenario": "complex", "tier": "planar",
            "episodes": 20, "seeds": [0, 1], "wall_time_s": 1.0, "metrics": {**base, **metrics}, "per_seed": {}}


def produced_keys(metrics: dict) -> set[str]:
    """The keys of an eval report's metrics, a seed spread `<key>_std` counted as its metric."""
    return {k[:-len("_std")] if k.endswith("_std") and k[:-len("_std")] in S.SPREAD else k for k in metrics}


def test_every_metric_evaluation_produces_has_a_schema_entry():
    from fcca_mj.baselines import make_controller
    from fcca_mj.rl.evaluate import controller_actor, evaluate
    from fcca_mj.task.scenario import load_scenario

    r = evaluate(load_scenario("simple"), "planar", controller_actor(make_controller("scripted")), "scripted",
                 seeds=[0, 1], n_per_seed=2, progress=False)
    keys = produced_keys(r["metrics"]) | {k for t in r["per_seed"].values() for k in t}
    assert keys <= set(METRICS), keys - set(METRICS)
    assert set(S.SPREAD) <= keys  # two seeds: every spread is reported
    # every episode field the report averages is some metric's
    fields = {f.name for f in dataclasses.fields(EpisodeMetrics)} - {"seed", "steps", "extra"}
    assert fields == {m.field for m in METRICS.values() if m.field}


def test_the_wheeled_tiers_diagnostics_have_schema_entries():
    from fcca_mj.task.fcca_task import FCCATask
    from fcca_mj.task.scenario import load_scenario

    task = FCCATask(load_scenario("open"), "wheeled", n_envs=1)
    task.reset([0], [0])
    task.step(np.zeros((1, task.n, 2)))
    episode = task.episode_metrics(0, False, True)
    assert episode.extra, "the wheeled tier reports its diagnostics"
    assert set(aggregate([episode])) <= set(METRICS), set(aggregate([episode])) - set(METRICS)


def test_schema_entries_are_complete():
    for m in METRICS.values():
        assert m.title and m.label and m.meaning, m.key
        assert m.better in ("higher", "lower") or m.key == "episodes", m.key
    groups = [v for k, v in vars(S).items() if k.isupper() and not k.startswith("_") and isinstance(v, tuple)]
    assert groups and all(set(g) <= set(METRICS) for g in groups)
    assert METRICS["success_rate"].format(0.95) == "0.950" and METRICS["success_rate"].format(0.95, True) == "95.0"
    assert METRICS["success_rate"].format(-0.012, True, signed=True) == "-1.2"
    assert METRICS["avg_time_s"].format(None) == "-" and METRICS["formation_error"].format(float("nan")) == "-"


def test_eval_summary_shows_its_columns():
    from fcca_mj.rl.evaluate import format_table

    text = format_table(report())
    for m in metrics_of(S.EVAL_SUMMARY):
        assert f"{m.title}  " in text and m.format(report()["metrics"][m.key]) in text, m.key


def test_table_ii_and_its_chart_show_their_columns():
    import matplotlib.pyplot as plt

    from fcca_mj.rl.compare import bar_figure, table_markdown

    md = table_markdown([report("a"), report("b", avg_time_s=None)])
    header = next(line for line in md.splitlines() if line.startswith("| method"))
    assert header == "| method | episodes x seeds | " + " | ".join(m.heading(percent=True)
                                                                 for m in metrics_of(S.TABLE_II)) + " |"
    assert "success [%]" in header and "| 90.0 ± 5.0 |" in md and "| 0.0691 |" in md
    fig = bar_figure([report("a"), report("b")])
    assert [ax.get_ylabel() for ax in fig.axes] == [m.axis_label(percent=True) for m in metrics_of(S.TABLE_II_CHART)]
    assert [ax.get_title() for ax in fig.axes] == [f"{m.better} is better" for m in metrics_of(S.TABLE_II_CHART)]
    plt.close(fig)


def test_table_i_its_figure_and_the_tuning_log_show_their_columns(tmp_path):
    import matplotlib.pyplot as plt

    from fcca_mj.design.report import markdown, metrics_figure
    from fcca_mj.design.tune import HEADER, format_row

    m = report()["metrics"]
    cands = [{"candidate": 0, "state": "finished", "error": None, "metrics": m}]
    records = [{"iteration": 0, "phase": "online", "scenario": "complex", "chosen": 0, "candidates": cands,
                "metrics": m, "env_steps": 1000}]
    cfg = {"iterations": 1, "candidates": 1, "total_steps": 1000, "init_scenario": "simple", "init_iterations": 0,
           "eta": 0.8, "scenario": "complex", "eval_episodes": 20, "seed": 0, "tier": "planar"}
    run = {"run": "r", "state": "finished", "config": cfg, "designer": {"name": "scripted", "model": "m",
                                                                         "is_llm": False}}
    md = markdown(tmp_path, run, records, out=tmp_path)
    table_i = "| iteration | phase | scenario | chosen | " + " | ".join(x.label for x in metrics_of(S.TABLE_I))
    assert table_i + " | env steps |" in md
    assert "| state | " + " | ".join(x.label for x in metrics_of(S.CANDIDATES)) + " | reward |" in md
    assert "| 0.900 [" in md and "| 0.0691 | 8.0 | 11.40 | 0.512 | 1000 |" in md
    assert "| target level |" not in md  # a run that stated none
    md = markdown(tmp_path, {**run, "config": {**cfg, "targets": {"success_rate": 0.95, "formation_error": 0.03}}},
                  records, out=tmp_path)
    assert "| target level | - | - | - | >= 0.950 | - | - | <= 0.0300 | - |" in md  # under its columns
    fig = metrics_figure(records, targets={"formation_error": 0.03})
    shown = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_title() for ax in shown] == [x.title for x in metrics_of(S.TABLE_I_PLOT)]
    drawn = {ax.get_title(): [line.get_ydata()[0] for line in ax.get_lines() if line.get_linestyle() == ":"]
             for ax in shown}
    assert drawn[METRICS["formation_error"].title] == [0.03] and drawn[METRICS["success_rate"].title] == []
    plt.close(fig)
    assert HEADER.split()[:4] == ["iter", "phase", "scenario", "chosen"]
    row = format_row(records[0])
    assert len(row) == len(HEADER)  # every value under its column
    for x in metrics_of(S.TUNING_LOG):
        start = HEADER.index(x.label)
        assert row[start:start + len(x.label)].strip() == x.format(m[x.key]), x.key


def test_selection_order_reads_the_schema():
    from fcca_mj.design.tune import SELECTION_ORDER, SUCCESS_BOUND

    assert SELECTION_ORDER[0] == (SUCCESS_BOUND, "higher")
    assert [k for k, _ in SELECTION_ORDER[1:]] == list(S.SELECTION[1:])
    assert all(better == METRICS[k].better for k, better in SELECTION_ORDER[1:])


def test_sim2sim_and_the_designer_history_show_their_columns():
    from fcca_mj.deploy.sim2sim import format_report
    from fcca_mj.design.prompts import history_table, metrics_table

    m = report()["metrics"]
    profile = {"report": {"metrics": m}, "difference": {k: 0.0 for k in m}, "verdict": "PASS", "text": "t",
               "paired": {"both_succeed": 1, "reference_only": 0, "candidate_only": 0, "neither": 0},
               "unstable_episodes": 0, "checks": []}
    text = format_report({"policy": "p", "scenario": "complex", "episodes": 20, "seed": 0, "perturbation": {},
                          "reference": {"metrics": m}, "profiles": {"wheeled": profile}, "verdict": "PASS",
                          "wall_time_s": {"total": 1.0}})
    header = next(line for line in text.splitlines() if line.strip().startswith("profile"))
    assert header.split()[1:-1] == " ".join(x.heading(percent=True) for x in metrics_of(S.SIM2SIM_TABLE)).split()
    assert "90.0 (+0.0)" in text and "0.0691" in text
    history = history_table([{"iteration": 0, "metrics": m}])
    assert history.splitlines()[0] == ("| iteration | " + " | ".join(x.label for x in metrics_of(S.DESIGNER_HISTORY))
                                       + " | reward terms | note |")
    table = metrics_table(m)
    for k in m:  # each with its meaning, in markdown ("|" escaped)
        assert f"| {k} | " in table and (k not in METRICS or METRICS[k].meaning.replace("|", "\\|") in table), k

