"""Several eval JSONs into the paper's Table II: markdown, JSON and a bar chart."""

from __future__ import annotations

import json
from pathlib import Path

from fcca_mj.evaluate import write_json_atomic
from fcca_mj.metrics import validate_report

# (key in metrics, column title, format, lower is better)
COLUMNS = (
    ("success_rate", "success [%]", "{:.1f}", False),
    ("collision_rate", "collision [%]", "{:.1f}", True),
    ("avg_time_s", "time [s]", "{:.2f}", True),
    ("formation_error", "formation f (mean)", "{:.3f}", True),
    ("formation_error_sum", "formation f (sum)", "{:.1f}", True),
    ("hazard_incidents", "hazard entries / ep", "{:.2f}", True),
    ("hazard_steps", "hazard robot-steps / ep", "{:.2f}", True),
    ("avg_accel", "avg accel [m/s^2]", "{:.3f}", True),
)
PERCENT = {"success_rate", "collision_rate"}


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


def _cell(report: dict, key: str, fmt: str) -> str:
    v = report["metrics"].get(key)
    if v is None:
        return "-"
    v = 100 * v if key in PERCENT else v
    std = report["metrics"].get(f"{key}_std")
    text = fmt.format(v)
    if std is not None:
        text += " ± " + fmt.format(100 * std if key in PERCENT else std)
    return text


def table_markdown(reports: list[dict]) -> str:
    r0 = reports[0]
    head = f"Scenario `{r0['scenario']}`, tier `{r0['tier']}`; ± is the spread across evaluation seeds.\n\n"
    cols = ["method", "episodes x seeds"] + [c[1] for c in COLUMNS]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in reports:
        cells = [r["controller"], f"{r['episodes']} x {len(r['seeds'])}"] + [_cell(r, k, f) for k, _, f, _ in COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    return head + "\n".join(lines) + "\n"


# the chart's panels: (key, y-axis label); time is the mean over successful episodes only
CHART = (
    ("success_rate", "success rate [%]"),
    ("collision_rate", "collision rate [%]"),
    ("avg_time_s", "time to goal [s] (successful episodes)"),
    ("formation_error_sum", "formation error f, sum per episode"),
    ("hazard_incidents", "hazard-zone entries per episode"),
)


def chart_values(report: dict, key: str) -> tuple[float | None, float | None, str]:
    """(value, spread, label) of one bar; value None with label "n/a" when the report has no value (e.g. the
    time of a method that never succeeded), so that a missing value never looks like a zero."""
    v, std = report["metrics"].get(key), report["metrics"].get(f"{key}_std")
    if v is None:
        return None, None, "n/a"
    fmt = next(f for k, _, f, _ in COLUMNS if k == key)
    scale = 100 if key in PERCENT else 1
    return v * scale, None if std is None else std * scale, fmt.format(v * scale) + (" %" if key in PERCENT else "")


def bar_figure(reports: list[dict]):
    """One panel per metric, one labelled bar per method; the error bar is the spread across evaluation seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lower = {k: low for k, _, _, low in COLUMNS}
    names = [r["controller"] for r in reports]
    x = range(len(reports))
    fig, axes = plt.subplots(1, len(CHART), figsize=(3.4 * len(CHART), 3.9), constrained_layout=True)
    for ax, (key, label) in zip(axes, CHART):
        cells = [chart_values(r, key) for r in reports]
        heights = [0.0 if v is None else v for v, _, _ in cells]
        errs = [0.0 if e is None else e for _, e, _ in cells]
        bars = ax.bar(x, heights, yerr=errs if any(errs) else None, capsize=3, ecolor="0.3",
                      color=[f"C{i}" for i in x])
        ax.bar_label(bars, labels=[t for _, _, t in cells], padding=2, fontsize=8)
        top = max([h + e for h, e in zip(heights, errs)] + [100.0 if key in PERCENT else 0.0])
        ax.set_ylim(0, (top or 1.0) * 1.15)  # room for the labels above the highest bar
        ax.set_xticks(list(x), names, rotation=30, ha="right", fontsize=8)
        ax.set_ylabel(label, fontsize=8)
        ax.set_title(f"{'lower' if lower[key] else 'higher'} is better", fontsize=8)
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
