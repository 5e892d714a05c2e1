"""Several eval JSONs into the paper's Table II: markdown, JSON and a bar chart."""

from __future__ import annotations

import json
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
    scenarios = {(r["scenario"], r["tier"]) for r in reports}
    if len(scenarios) > 1:
        raise ValueError(f"the reports mix scenarios/tiers {sorted(scenarios)}; compare like with like")
    return reports


def _cell(report: dict, key: str) -> str:
    """One cell of Table II: a rate in %, with the spread across evaluation seeds where the report has one."""
    metric, m = METRICS[key], report["metrics"]
    if m.get(key) is None:
        return "-"
    text = metric.format(m[key], percent=True)
    if m.get(f"{key}_std") is not None:
        text += " ± " + metric.format(m[f"{key}_std"], percent=True)
    return text


def table_markdown(reports: list[dict]) -> str:
    r0 = reports[0]
    head = f"Scenario `{r0['scenario']}`, tier `{r0['tier']}`; ± is the spread across evaluation seeds.\n\n"
    cols = ["method", "episodes x seeds"] + [m.heading(percent=True) for m in metrics_of(TABLE_II)]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in reports:
        cells = [r["controller"], f"{r['episodes']} x {len(r['seeds'])}"] + [_cell(r, k) for k in TABLE_II]
        lines.append("| " + " | ".join(cells) + " |")
    return head + "\n".join(lines) + "\n"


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
    """One panel per metric, one labelled bar per method; the error bar is the spread across evaluation seeds."""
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
    fig.suptitle(f"Table II: scenario {r0['scenario']}, tier {r0['tier']} (error bar: spread across evaluation "
                 "seeds; n/a: no value, e.g. no successful episode to time)", fontsize=9)
    return fig


def bar_chart(reports: list[dict], out: str | Path) -> None:
    import matplotlib.pyplot as plt

    fig = bar_figure(reports)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def compare(paths: list[str | Path], out_prefix: str | Path) -> dict:
    """Write <prefix>.md, <prefix>.json and <prefix>.png; returns the JSON table."""
    reports = load_reports(paths)
    prefix = Path(out_prefix)
    prefix.parent.mkdir(parents=True, exist_ok=True)
    md = table_markdown(reports)
    prefix.with_suffix(".md").write_text(md)
    table = {"schema": "fcca-mj/compare/v1", "scenario": reports[0]["scenario"], "tier": reports[0]["tier"],
             "rows": [{"method": r["controller"], "source": r["_path"], "episodes": r["episodes"],
                       "seeds": r["seeds"], "metrics": r["metrics"]} for r in reports]}
    write_json_atomic(prefix.with_suffix(".json"), table)
    bar_chart(reports, prefix.with_suffix(".png"))
    return table
