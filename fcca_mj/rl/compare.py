"""Several eval JSONs into the paper's Table II: markdown, JSON and a bar chart.

A row is one eval JSON, or one method: the eval JSONs of several training runs of it (one per training seed),
shown as their mean and the standard deviation across the runs, each run listed beneath it.
"""

from __future__ import annotations

import json
import statistics
from pathlib import Path

from fcca_mj.rl.evaluate import write_json_atomic
from fcca_mj.task.metric_schema import METRICS, TABLE_II, TABLE_II_CHART, metrics_of
from fcca_mj.task.metrics import validate_report

def load_reports(paths: list[str | Path]) -> list[dict]:
    reports = []
    for p in paths:
        path = Path(p)
        if not path.exists():
            raise FileNotFoundError(f"eval JSON not found: {path}")
        report = json.loads(path.read_text())
        try:
            validate_report(report)
        except ValueError as err:
            raise ValueError(f"{path}: {err}") from None
        report["_path"] = str(path)
        reports.append(report)
    _one_scenario(reports)
    return reports


def _one_scenario(reports: list[dict]) -> None:
    scenarios = {(r["scenario"], r["tier"]) for r in reports}
    if len(scenarios) > 1:
        raise ValueError(f"the reports mix scenarios/tiers {sorted(scenarios)}; compare like with like")


def combine(method: str, reports: list[dict]) -> dict:
    """The training runs of one method as one row: each metric's mean over the runs and, as its `_std`, the
    sample standard deviation across them (a metric no run has, e.g. the time of runs that never succeeded,
    stays None). The runs must have been evaluated on the same episodes, or their mean means nothing."""
    protocols = {(r["episodes"], tuple(r["seeds"])) for r in reports}
    if len(protocols) > 1:
        raise ValueError(f"--method {method}: its runs were evaluated on different episodes x seeds "
                         f"{sorted(protocols)}; evaluate every run on the same protocol")
    metrics: dict[str, float | None] = {}
    for key in TABLE_II:
        values = [r["metrics"][key] for r in reports if r["metrics"].get(key) is not None]
        metrics[key] = statistics.fmean(values) if values else None
        metrics[f"{key}_std"] = statistics.stdev(values) if len(values) > 1 else None
    return {"controller": method, "scenario": reports[0]["scenario"], "tier": reports[0]["tier"],
            "episodes": reports[0]["episodes"], "seeds": reports[0]["seeds"], "metrics": metrics,
            "runs": reports}


def load_rows(paths: list[str | Path], methods: list[tuple[str, list[str | Path]]] = ()) -> list[dict]:
    """Table II's rows: one per eval JSON in `paths`, then one per (name, eval JSONs of its training runs)."""
    if not paths and not methods:
        raise ValueError("no eval JSON to compare: name eval JSONs, or --method NAME JSON [JSON ...]")
    rows = load_reports(paths)
    for name, group in methods:
        runs = load_reports(group)
        rows.append(combine(name, runs) if len(runs) > 1 else {**runs[0], "controller": name})
    _one_scenario(rows)
    return rows


def _cell(report: dict, key: str) -> str:
    """One cell of Table II: a rate in %, with its spread (across evaluation seeds for one eval JSON, across
    training runs for a method's row) where the row has one."""
    metric, m = METRICS[key], report["metrics"]
    if m.get(key) is None:
        return "-"
    text = metric.format(m[key], percent=True)
    if m.get(f"{key}_std") is not None:
        text += " ± " + metric.format(m[f"{key}_std"], percent=True)
    return text


def _line(name: str, report: dict, runs: str = "") -> str:
    cells = [name, f"{report['episodes']} x {len(report['seeds'])}{runs}"] + [_cell(report, k) for k in TABLE_II]
    return "| " + " | ".join(cells) + " |"


def table_markdown(reports: list[dict]) -> str:
    r0 = reports[0]
    head = f"Scenario `{r0['scenario']}`, tier `{r0['tier']}`; ± is the spread across evaluation seeds"
    if any("runs" in r for r in reports):
        head += (", and in a row of several training runs (`x N runs`) their mean ± the standard deviation "
                 "across the runs; each run follows its row, in *italics*")
    cols = ["method", "episodes x seeds"] + [m.heading(percent=True) for m in metrics_of(TABLE_II)]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in reports:
        if "runs" not in r:
            lines.append(_line(r["controller"], r))
            continue
        lines.append(_line(f"**{r['controller']}**", r, f" x {len(r['runs'])} runs"))
        lines += [_line(f"*{run['controller']}*", run) for run in r["runs"]]
    return head + ".\n\n" + "\n".join(lines) + "\n"


def chart_values(report: dict, key: str) -> tuple[float | None, float | None, str]:
    """(value, spread, label) of one bar; value None with label "n/a" when the report has no value (e.g. the
    time of a method that never succeeded), so that a missing value never looks like a zero."""
    metric = METRICS[key]
    v, std = report["metrics"].get(key), report["metrics"].get(f"{key}_std")
    if v is None:
        return None, None, "n/a"
    scale = 100 if metric.rate else 1
    return (v * scale, None if std is None else std * scale,
            metric.format(v, percent=True) + (" %" if metric.rate else ""))


def bar_figure(reports: list[dict]):
    """One panel per metric, one labelled bar per row; the error bar is the spread across evaluation seeds, or
    across training runs for a method's row."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [r["controller"] for r in reports]
    x = range(len(reports))
    fig, axes = plt.subplots(1, len(TABLE_II_CHART), figsize=(3.4 * len(TABLE_II_CHART), 3.9),
                             constrained_layout=True)
    for ax, metric in zip(axes, metrics_of(TABLE_II_CHART)):
        cells = [chart_values(r, metric.key) for r in reports]
        heights = [0.0 if v is None else v for v, _, _ in cells]
        errs = [0.0 if e is None else e for _, e, _ in cells]
        bars = ax.bar(x, heights, yerr=errs if any(errs) else None, capsize=3, ecolor="0.3",
                      color=[f"C{i}" for i in x])
        ax.bar_label(bars, labels=[t for _, _, t in cells], padding=2, fontsize=8)
        top = max([h + e for h, e in zip(heights, errs)] + [100.0 if metric.rate else 0.0])
        ax.set_ylim(0, (top or 1.0) * 1.15)  # room for the labels above the highest bar
        ax.set_xticks(list(x), names, rotation=30, ha="right", fontsize=8)
        ax.set_ylabel(metric.axis_label(percent=True), fontsize=8)
        ax.set_title(f"{metric.better} is better", fontsize=8)
        ax.grid(axis="y", alpha=0.3)
    r0 = reports[0]
    spread = ("spread across evaluation seeds, or across training runs for a method of several"
              if any("runs" in r for r in reports) else "spread across evaluation seeds")
    fig.suptitle(f"Table II: scenario {r0['scenario']}, tier {r0['tier']} (error bar: {spread}; "
                 "n/a: no value, e.g. no successful episode to time)", fontsize=9)
    return fig


def bar_chart(reports: list[dict], out: str | Path) -> None:
    import matplotlib.pyplot as plt

    fig = bar_figure(reports)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def _json_row(r: dict) -> dict:
    row = {"method": r["controller"], "episodes": r["episodes"], "seeds": r["seeds"], "metrics": r["metrics"]}
    if "runs" in r:
        return {**row, "runs": [_json_row(run) for run in r["runs"]]}
    return {**row, "source": r["_path"]}


def compare(paths: list[str | Path], out_prefix: str | Path,
            methods: list[tuple[str, list[str | Path]]] = ()) -> dict:
    """Write <prefix>.md, <prefix>.json and <prefix>.png; returns the JSON table."""
    rows = load_rows(paths, methods)
    prefix = Path(out_prefix)
    prefix.parent.mkdir(parents=True, exist_ok=True)
    prefix.with_suffix(".md").write_text(table_markdown(rows))
    table = {"schema": "fcca-mj/compare/v1", "scenario": rows[0]["scenario"], "tier": rows[0]["tier"],
             "rows": [_json_row(r) for r in rows]}
    write_json_atomic(prefix.with_suffix(".json"), table)
    bar_chart(rows, prefix.with_suffix(".png"))
    return table
