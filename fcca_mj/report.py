"""Report of a tuning run: the metrics per iteration (the paper's Table I) and two figures.

    fcca-mj report rewards/<run> [--baseline runs/<human run>] [--out DIR]

writes into the run directory (or --out):

- `report.md`: one row per iteration (the chosen candidate's metrics on its evaluation
  episodes), every candidate of every iteration, the best version; with a baseline run, its own
  final evaluation (`eval.json`) as a reference row;
- `metrics.png`: success rate, collision rate, hazard incidents, formation error, total time and
  average acceleration per iteration (chosen: line; every trained candidate: grey dots);
- `reward_curves.png`: the training curves (`train_log.csv`) of each chosen version against the
  baseline's: training return and evaluation success over environment steps. The training return
  is of each version's own reward (after SB3's reward normalization), so its level does not compare
  across rewards; its shape (rise and plateau) and the success curve do.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from fcca_mj.tune import SELECTION_ORDER, best_record, load_run, read_json  # noqa: E402

# (metric key, column title, decimals)
TABLE_METRICS = (
    ("success_rate", "success", 2),
    ("collision_rate", "collision", 2),
    ("hazard_incidents", "hazard / ep", 2),
    ("formation_error", "formation (mean f)", 4),
    ("formation_error_sum", "formation (sum f)", 1),
    ("avg_time_s", "time [s]", 2),
    ("avg_accel", "accel [m/s^2]", 3),
)
PLOT_METRICS = (
    ("success_rate", "success rate"),
    ("collision_rate", "collision rate"),
    ("hazard_incidents", "hazard incidents / episode"),
    ("formation_error", "formation error (mean f)"),
    ("avg_time_s", "total time [s]"),
    ("avg_accel", "average |acceleration| [m/s^2]"),
)


def _fmt(v, p: int) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{p}f}" if isinstance(v, (int, float)) else str(v)


def _row(cells) -> str:
    return "| " + " | ".join(str(c).replace("|", "\\|").replace("\n", " ") for c in cells) + " |"


def read_train_log(run: str | Path) -> dict[str, list[float]]:
    """Columns of a training run's train_log.csv as float lists (empty cells -> nan); {} if absent."""
    path = Path(run) / "train_log.csv"
    if not path.is_file():
        return {}
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    cols: dict[str, list[float]] = {}
    for r in rows:
        for k, v in r.items():
            try:
                x = float(v)
            except (TypeError, ValueError):
                x = math.nan
            cols.setdefault(k, []).append(x)
    return cols


def baseline_eval(baseline: str | Path | None) -> dict | None:
    if baseline is None:
        return None
    p = Path(baseline) / "eval.json"
    return read_json(p) if p.is_file() else None


def markdown(run_dir: Path, run: dict, records: list[dict], baseline: str | Path | None = None) -> str:
    cfg = run["config"]
    d = run["designer"]
    lines = [f"# Tuning run `{run['run']}`", "",
             f"Designer: **{d['name']}** (model `{d['model']}`, {'an LLM' if d['is_llm'] else 'no LLM'}); "
             f"state: {run['state']}; {len(records)}/{cfg['iterations']} iterations; {cfg['candidates']} "
             f"candidate(s) x {cfg['total_steps']} environment steps per iteration; Algorithm 1 on "
             f"`{cfg['init_scenario']}` for at most {cfg['init_iterations']} iteration(s) (until success >= "
             f"{cfg['eta']}), then Algorithm 2 on `{cfg['scenario']}`"
             + (f" (trained on `{Path(cfg['train_scenario']).name}`)" if cfg.get("train_scenario") else "")
             + ". Each version is evaluated on the same "
             f"{cfg['eval_episodes']} episodes (evaluation seed {cfg['seed']}), tier `{cfg['tier']}`.", "",
             "Chosen per iteration by " + ", then ".join(f"{n} ({b})" for n, b in SELECTION_ORDER)
             + " — never by reward magnitude.", "",
             "## Metrics per iteration (chosen candidate)", "",
             _row(["iteration", "phase", "scenario", "chosen", *(t for _, t, _ in TABLE_METRICS), "env steps"]),
             "|" + "---|" * (5 + len(TABLE_METRICS))]
    for r in records:
        m = r.get("metrics") or {}
        n_ok = sum(1 for c in r["candidates"] if c["state"] == "finished")
        chosen = "none (all failed)" if r["chosen"] is None else f"{r['chosen']} ({n_ok}/{len(r['candidates'])} ok)"
        lines.append(_row([r["iteration"], r["phase"], r["scenario"], chosen,
                           *(_fmt(m.get(k), p) for k, _, p in TABLE_METRICS), _fmt(r.get("env_steps"), 0)]))
    base = baseline_eval(baseline)
    if base is not None:
        m = base["metrics"]
        lines.append(_row([f"baseline `{Path(baseline).name}`", "-", base.get("scenario", "-"),
                           f"{base.get('episodes')} ep x seeds {base.get('seeds')}",
                           *(_fmt(m.get(k), p) for k, _, p in TABLE_METRICS), _fmt(base.get("env_steps"), 0)]))
    best = best_record(records)
    if best is not None:
        lines += ["", f"Best version: `iter_{best['iteration']}/cand_{best['chosen']}` "
                      f"(success {_fmt(best['metrics']['success_rate'], 2)} on `{best['scenario']}`)."]
    lines += ["", "## Every candidate", "", _row(["iteration", "candidate", "state", "success", "collision",
                                                 "formation (mean f)", "time [s]", "error"]), "|" + "---|" * 8]
    for r in records:
        for c in r["candidates"]:
            m = c.get("metrics") or {}
            mark = " (chosen)" if c["candidate"] == r["chosen"] else ""
            err = (c.get("error") or "")[:160]
            lines.append(_row([r["iteration"], f"{c['candidate']}{mark}", c["state"], _fmt(m.get("success_rate"), 2),
                               _fmt(m.get("collision_rate"), 2), _fmt(m.get("formation_error"), 4),
                               _fmt(m.get("avg_time_s"), 2), err]))
    lines += ["", "Figures: `metrics.png` (metrics per iteration), `reward_curves.png` (training curves of the "
                  "chosen versions" + (" against the baseline" if baseline else "") + ").", ""]
    return "\n".join(lines)


def plot_metrics(records: list[dict], out: Path, baseline: str | Path | None = None) -> None:
    fig, axes = plt.subplots(2, 3, figsize=(13, 7), constrained_layout=True)
    base = baseline_eval(baseline)
    switch = next((r["iteration"] for r in records if r["phase"] == "online"), None)
    for ax, (key, title) in zip(axes.flat, PLOT_METRICS):
        xs, ys = [], []
        for r in records:
            for c in r["candidates"]:
                v = (c.get("metrics") or {}).get(key)
                if v is not None:
                    ax.scatter(r["iteration"], v, color="0.7", s=14, zorder=1)
            v = (r.get("metrics") or {}).get(key)
            if v is not None:
                xs.append(r["iteration"])
                ys.append(v)
        ax.plot(xs, ys, "o-", color="tab:blue", label="chosen", zorder=2)
        if not ys:
            ax.text(0.5, 0.5, "no successful episode" if key == "avg_time_s" else "no data", ha="center",
                    va="center", transform=ax.transAxes, color="0.4")
        if base is not None and base["metrics"].get(key) is not None:
            ax.axhline(base["metrics"][key], color="k", ls="--", lw=1, label=f"baseline {Path(baseline).name}")
        if switch is not None and switch > 0:
            ax.axvline(switch - 0.5, color="tab:red", ls=":", lw=1, label="Algorithm 1 -> 2")
        ax.set_title(title)
        ax.set_xlabel("iteration")
        ax.grid(alpha=0.3)
        if records:
            ax.set_xticks([r["iteration"] for r in records])
    axes.flat[0].legend(fontsize=8, loc="best")
    fig.savefig(out, dpi=110)
    plt.close(fig)


def plot_reward_curves(records: list[dict], out: Path, baseline: str | Path | None = None) -> None:
    fig, (ax_r, ax_s) = plt.subplots(1, 2, figsize=(12, 4.5), constrained_layout=True)
    drawn = 0
    curves = [(f"iter {r['iteration']} (cand {r['chosen']}, {r['scenario']})", r.get("train_dir"), None)
              for r in records if r["chosen"] is not None]
    if baseline is not None:
        curves.append((f"baseline {Path(baseline).name}", str(baseline), "k"))
    for label, run, color in curves:
        log = read_train_log(run) if run else {}
        steps = log.get("env_steps") or []
        if not steps:
            continue
        kw = {"color": color, "lw": 2.0 if color else 1.3}
        ax_r.plot(steps, log.get("train_return", [math.nan] * len(steps)), ".-", label=label, **kw)
        ax_s.plot(steps, log.get("eval_success", [math.nan] * len(steps)), ".-", label=label, **kw)
        drawn += 1
    ax_r.set_title("training return (own reward, normalized)")
    ax_s.set_title("evaluation success during training")
    for ax in (ax_r, ax_s):
        ax.set_xlabel("environment steps")
        ax.grid(alpha=0.3)
    ax_s.set_ylim(-0.05, 1.05)
    if drawn:
        ax_s.legend(fontsize=8, loc="best")
    else:
        ax_r.text(0.5, 0.5, "no train_log.csv rows\n(eval_every > total_steps?)", ha="center", va="center",
                  transform=ax_r.transAxes)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def write_report(run_dir: str | Path, baseline: str | Path | None = None, out: str | Path | None = None) -> dict:
    """Write report.md, metrics.png, reward_curves.png; -> {name: path}."""
    run_dir = Path(run_dir)
    run, records = load_run(run_dir)
    if baseline is not None and not (Path(baseline) / "train_log.csv").is_file():
        raise FileNotFoundError(f"--baseline {baseline}: no train_log.csv there (give a training run directory, "
                                "e.g. runs/human_complex)")
    out = Path(out) if out else run_dir
    out.mkdir(parents=True, exist_ok=True)
    paths = {"report": out / "report.md", "metrics": out / "metrics.png", "reward_curves": out / "reward_curves.png"}
    text = markdown(run_dir, run, records, baseline)
    tmp = paths["report"].with_name(".report.md.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(paths["report"])
    plot_metrics(records, paths["metrics"], baseline)
    plot_reward_curves(records, paths["reward_curves"], baseline)
    return paths
