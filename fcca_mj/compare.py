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


def bar_chart(reports: list[dict], out: str | Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [c for c in COLUMNS if c[0] in ("success_rate", "avg_time_s", "formation_error_sum", "hazard_incidents")]
    fig, axes = plt.subplots(1, len(keys), figsize=(4 * len(keys), 3.6))
    names = [r["controller"] for r in reports]
    for ax, (key, title, _, lower) in zip(axes, keys):
        vals = [(r["metrics"].get(key) or 0.0) * (100 if key in PERCENT else 1) for r in reports]
        ax.bar(range(len(vals)), vals, color=[f"C{i}" for i in range(len(vals))])
        ax.set_xticks(range(len(vals)), names, rotation=30, ha="right", fontsize=8)
        ax.set_title(f"{title} ({'lower' if lower else 'higher'} is better)", fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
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
