"""Report of a tuning run: the metrics per iteration (the paper's Table I) and two figures.

    fcca-mj report runs/tune/<run> [--baseline runs/<human run>] [--out DIR]

writes into --out (default: `<run>/report/`; for a run that ships with the package, e.g.
`rewards/scripted_demo`, `runs/report/<run>/`: the shipped files are never written over):

- `report.md`: one row per iteration (the chosen candidate's metrics on its evaluation
  episodes, with the 95 % Wilson interval of its success), with a baseline run its own final
  evaluation (`eval.json`) as a reference row; the reward terms and weights of every chosen
  version side by side (the `WEIGHTS = {...}` of its `reward.py`, read with `ast`, never run),
  with relative links to each version's `reward.py` and the designer's `response.md`; every
  candidate of every iteration with its links; the best version;
- `metrics.png`: success rate (with its Wilson interval), collision rate, formation error, time to
  goal, hazard incidents and average acceleration per iteration (chosen: line; every trained
  candidate: grey dots; the baseline: dashed, its success interval shaded), one legend for all;
- `reward_curves.png`: the training curves (`train_log.csv`) of each chosen version against the
  baseline's: training return and evaluation success over environment steps. The training return
  is of each version's own reward (after SB3's reward normalization), so its level does not compare
  across rewards; its shape (rise and plateau) and the success curve do. A version's log is read from
  its `cand_<j>/train_log.csv` (the tuning loop keeps a copy there), else from its training directory;
  what cannot be found is named in the figure and on stdout, never left as an empty plot.
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path
from urllib.parse import quote

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from fcca_mj import REWARDS, shipped  # noqa: E402
from fcca_mj.design.designers.scripted import read_weights  # noqa: E402
from fcca_mj.design.tune import SELECTION_ORDER, best_record, load_run, success_interval  # noqa: E402
from fcca_mj.design.tune_store import cand_dir, read_json  # noqa: E402
from fcca_mj.task.metric_schema import CANDIDATES, METRICS, TABLE_I, TABLE_I_PLOT, metrics_of  # noqa: E402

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


def baseline_reward(baseline: str | Path | None) -> Path | None:
    """The reward.py a baseline training run was trained on (its config.json), None if it cannot be found."""
    config = Path(baseline) / "config.json" if baseline is not None else None
    if config is None or not config.is_file():
        return None
    reward = read_json(config).get("reward")
    if not reward:
        return None
    path = shipped(reward)  # stored as given: relative to where it ran, or a shipped name
    path = path / "reward.py" if path.is_dir() else path
    return path if path.is_file() else None


def link(target: Path, out: Path, text: str) -> str:
    """A relative markdown link from report.md in `out` to `target`, '-' if the file does not exist."""
    if not target.is_file():
        return "-"
    return f"[{text}]({quote(os.path.relpath(target.resolve(), out.resolve()).replace(os.sep, '/'))})"


def terms_of(source: str, components: dict | None) -> dict[str, float | None] | None:
    """A version's reward terms: its WEIGHTS (parsed with ast), else the component names it returns (weight
    None); None when neither is known."""
    weights = read_weights(source)
    if weights is not None:
        return weights
    names = [k for k in (components or {}) if k != "(total)"]
    return {k: None for k in names} or None


def weights_table(run_dir: Path, records: list[dict], out: Path, baseline: str | Path | None) -> list[str]:
    """Rows: the chosen version of each iteration (and the baseline's reward); columns: every term."""
    rows = []
    for r in records:
        if r["chosen"] is None:
            continue
        cdir = cand_dir(run_dir, r["iteration"], r["chosen"])
        source = r.get("reward_source") or ((cdir / "reward.py").read_text(encoding="utf-8")
                                            if (cdir / "reward.py").is_file() else "")
        rows.append((f"{r['iteration']} (cand {r['chosen']})", link(cdir / "reward.py", out, "reward.py"),
                     link(cdir / "response.md", out, "response.md"), terms_of(source, r.get("components"))))
    human = baseline_reward(baseline)
    if human is not None:
        rows.append((f"baseline `{Path(baseline).name}`", link(human, out, "reward.py"), "-",
                     terms_of(human.read_text(encoding="utf-8"), None)))
    if not rows:
        return []
    names: list[str] = []
    for *_, terms in rows:
        names += [k for k in (terms or {}) if k not in names]
    lines = ["## Reward terms and weights per version", "",
             "The `WEIGHTS` of each chosen version's `reward.py` (read with `ast`); `x`: a term the version returns "
             "but whose weight is written into its code (no `WEIGHTS` dict); `-`: not a term of that version.", "",
             _row(["iteration", "reward", "reply", *(f"`{n}`" for n in names)]), "|" + "---|" * (3 + len(names))]
    for label, reward, reply, terms in rows:
        terms = terms or {}
        cells = ["-" if n not in terms else "x" if terms[n] is None else f"{terms[n]:.4g}" for n in names]
        lines.append(_row([label, reward, reply, *cells]))
    return lines + [""]


def _success_cell(m: dict) -> str:
    i = success_interval(m)
    if i["success"] is None:
        return "-"
    text = METRICS["success_rate"].format
    if i["episodes"] and i["wilson_lower"] is not None:
        return f"{text(i['success'])} [{text(i['wilson_lower'])}, {text(i['wilson_upper'])}]"
    return text(i["success"])


def metric_cells(m: dict, keys) -> list[str]:
    """The table cells of `keys`; success with its Wilson interval."""
    return [_success_cell(m) if k == "success_rate" else METRICS[k].format(m.get(k)) for k in keys]


def markdown(run_dir: Path, run: dict, records: list[dict], baseline: str | Path | None = None,
             out: Path | None = None) -> str:
    """report.md; links are relative to `out` (where report.md goes; default the run directory)."""
    out = Path(out) if out is not None else Path(run_dir)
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
             + " — never by reward magnitude. Success is given with its 95 % Wilson interval [lower, upper] on "
             "the evaluation episodes.", "",
             "## Table I: metrics per iteration (chosen candidate)", "",
             _row(["iteration", "phase", "scenario", "chosen", *(m.label for m in metrics_of(TABLE_I)), "env steps"]),
             "|" + "---|" * (5 + len(TABLE_I))]
    for r in records:
        m = r.get("metrics") or {}
        n_ok = sum(1 for c in r["candidates"] if c["state"] == "finished")
        chosen = "none (all failed)" if r["chosen"] is None else f"{r['chosen']} ({n_ok}/{len(r['candidates'])} ok)"
        lines.append(_row([r["iteration"], r["phase"], r["scenario"], chosen, *metric_cells(m, TABLE_I),
                           _fmt(r.get("env_steps"), 0)]))
    base = baseline_eval(baseline)
    if base is not None:
        m = base["metrics"]
        lines.append(_row([f"baseline `{Path(baseline).name}`", "-", base.get("scenario", "-"),
                           f"{base.get('episodes')} ep x seeds {base.get('seeds')}", *metric_cells(m, TABLE_I),
                           _fmt(base.get("env_steps"), 0)]))
    targets = cfg.get("targets") or {}
    if targets:  # the levels the designer's prompt called met
        lines.append(_row(["target level", "-", "-", "-",
                           *(f"{METRICS[k].reaches} {METRICS[k].format(targets[k])}"
                             if k in targets else "-" for k in TABLE_I), "-"]))
    best = best_record(records)
    if best is not None:
        success = METRICS["success_rate"].format(best["metrics"]["success_rate"])
        lines += ["", f"Best version: `iter_{best['iteration']}/cand_{best['chosen']}` "
                      f"(success {success} on `{best['scenario']}`)."]
    lines += ["", *weights_table(Path(run_dir), records, out, baseline)]
    lines += ["## Every candidate", "", _row(["iteration", "candidate", "state",
                                             *(m.label for m in metrics_of(CANDIDATES)), "reward", "reply", "error"]),
              "|" + "---|" * (6 + len(CANDIDATES))]
    for r in records:
        for c in r["candidates"]:
            m = c.get("metrics") or {}
            mark = " (chosen)" if c["candidate"] == r["chosen"] else ""
            err = (c.get("error") or "")[:160]
            cdir = cand_dir(Path(run_dir), r["iteration"], c["candidate"])
            lines.append(_row([r["iteration"], f"{c['candidate']}{mark}", c["state"], *metric_cells(m, CANDIDATES),
                               link(cdir / "reward.py", out, "reward.py"),
                               link(cdir / "response.md", out, "response.md"), err]))
    reasons = [f"- iteration {r['iteration']}: {r['selection_reason']}" for r in records if r.get("selection_reason")]
    if reasons:
        lines += ["", "## Why each version was chosen", "", *reasons]
    lines += ["", "Figures: `metrics.png` (metrics per iteration), `reward_curves.png` (training curves of the "
                  "chosen versions" + (" against the baseline" if baseline else "") + ").", ""]
    return "\n".join(lines)


def plot_metrics(records: list[dict], out: Path, baseline: str | Path | None = None,
                 targets: dict | None = None) -> None:
    fig = metrics_figure(records, baseline, targets)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def metrics_figure(records: list[dict], baseline: str | Path | None = None, targets: dict | None = None):
    """One panel per metric of TABLE_I_PLOT over the iterations; `targets`: the run's target levels, drawn."""
    rows = math.ceil(len(TABLE_I_PLOT) / 3)
    fig, axes = plt.subplots(rows, 3, figsize=(13, 3.5 * rows), constrained_layout=True, squeeze=False)
    for ax in axes.flat[len(TABLE_I_PLOT):]:
        ax.set_visible(False)
    base = baseline_eval(baseline)
    switch = next((r["iteration"] for r in records if r["phase"] == "online"), None)
    for ax, metric in zip(axes.flat, metrics_of(TABLE_I_PLOT)):
        key = metric.key
        xs, ys, lo, hi = [], [], [], []
        for r in records:
            for c in r["candidates"]:
                v = (c.get("metrics") or {}).get(key)
                if v is not None:
                    ax.scatter(r["iteration"], v, color="0.6", s=30, marker="x", zorder=3,
                               label="every trained candidate")
            m = r.get("metrics") or {}
            if m.get(key) is not None:
                xs.append(r["iteration"])
                ys.append(m[key])
                i = success_interval(m) if key == "success_rate" else {}
                lo.append(m[key] - (i.get("wilson_lower") if i.get("wilson_lower") is not None else m[key]))
                hi.append((i.get("wilson_upper") if i.get("wilson_upper") is not None else m[key]) - m[key])
        if key == "success_rate" and xs:  # the selection's uncertainty: 95 % Wilson interval of each version
            ax.errorbar(xs, ys, yerr=[lo, hi], fmt="o-", color="tab:blue", capsize=3, zorder=2,
                        label="chosen (95 % Wilson interval)")
        else:
            ax.plot(xs, ys, "o-", color="tab:blue", label="chosen", zorder=2)
        if not ys:
            ax.text(0.5, 0.5, "no successful episode" if key == "avg_time_s" else "no data", ha="center",
                    va="center", transform=ax.transAxes, color="0.4")
        bm = (base or {}).get("metrics") or {}
        if bm.get(key) is not None:
            ax.axhline(bm[key], color="k", ls="--", lw=1,
                       label=f"human baseline ({Path(baseline).name}, {base.get('scenario', '?')})")
            i = success_interval(bm) if key == "success_rate" else {}
            if i.get("episodes") and i["wilson_lower"] is not None:
                ax.axhspan(i["wilson_lower"], i["wilson_upper"], color="k", alpha=0.08, lw=0,
                           label="baseline 95 % interval")
        elif base is not None:
            ax.text(0.02, 0.02, "baseline: no value" + (" (no successful episode)" if key == "avg_time_s" else ""),
                    transform=ax.transAxes, fontsize=8, color="0.3")
        if key in (targets or {}):
            ax.axhline(targets[key], color="tab:green", ls=":", lw=1.5, label="target level (stated in the prompt)")
        if switch is not None and switch > 0:
            ax.axvline(switch - 0.5, color="tab:red", ls=":", lw=1, label="Algorithm 1 -> 2")
        if metric.rate:
            ax.set_ylim(-0.03, 1.03)
        ax.set_title(metric.title, fontsize=10)
        ax.set_xlabel("iteration")
        ax.set_ylabel(f"{metric.label}, {metric.better} is better", fontsize=9)
        ax.grid(alpha=0.3)
        if records:
            ax.set_xticks([r["iteration"] for r in records])
            ax.set_xlim(min(r["iteration"] for r in records) - 0.4, max(r["iteration"] for r in records) + 0.4)
    legend = {}  # every entry of every panel, once: a panel may lack one (e.g. no successful episode to time)
    for ax in axes.flat:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            legend.setdefault(label, handle)
    if legend:
        fig.legend(legend.values(), legend.keys(), loc="outside lower center", ncol=min(len(legend), 5), fontsize=8)
    return fig


def curve_logs(records: list[dict], run_dir: Path | None, baseline: str | Path | None):
    """[(label, colour, train_log columns or None, where it was looked for)] of each chosen version and the
    baseline: a version's log is its cand_<j>/train_log.csv (kept by the tuning loop), else its training run's."""
    out = []
    for r in records:
        if r["chosen"] is None:
            continue
        places = [cand_dir(run_dir, r["iteration"], r["chosen"])] if run_dir is not None else []
        places += [Path(r["train_dir"])] if r.get("train_dir") else []
        log = next((cols for cols in map(read_train_log, places) if cols.get("env_steps")), None)
        out.append((f"iter {r['iteration']} (cand {r['chosen']}, {r['scenario']})", None, log, _looked(places)))
    if baseline is not None:
        log = read_train_log(baseline)
        out.append((f"baseline {Path(baseline).name}", "k", log if log.get("env_steps") else None,
                    _looked([Path(baseline)])))
    return out


def _looked(places: list[Path]) -> str:
    """Where a train_log.csv was looked for, and what was there."""
    if not places:
        return "no training directory recorded"
    return "; ".join(f"{p / 'train_log.csv'} ({'no rows' if (p / 'train_log.csv').is_file() else 'not found'})"
                     for p in places)


def plot_reward_curves(records: list[dict], out: Path, baseline: str | Path | None = None,
                       run_dir: Path | None = None) -> list[str]:
    """Draw the training curves there are; -> one line per version whose curve is missing, and why (also
    written into the figure). A log without rows is a run shorter than its evaluation period (`eval_every`)."""
    logs = curve_logs(records, run_dir, baseline)
    missing = [f"{label}: {where}" for label, _, log, where in logs if log is None]
    if not logs:
        missing = ["no chosen version and no baseline: nothing to draw"]
    drawn = [(label, color, log) for label, color, log, _ in logs if log is not None]
    note = ("missing training curves (a run shorter than its eval_every writes no rows; a training directory "
            "that was deleted or is on another machine cannot be read):\n" + "\n".join(missing)) if missing else ""
    if not drawn:
        fig = plt.figure(figsize=(12, 2.0 + 0.25 * len(missing)))
        fig.text(0.02, 0.5, "No training curves to draw.\n\n" + note, fontsize=9, va="center", family="monospace")
        fig.savefig(out, dpi=110)
        plt.close(fig)
        return missing
    extra = 0.6 + 0.2 * len(missing) if note else 0.0  # inches for the note under the panels
    layout, ratios = ([["r", "s"], ["note", "note"]], [4.5, extra]) if note else ([["r", "s"]], [1])
    fig, panels = plt.subplot_mosaic(layout, height_ratios=ratios, figsize=(12, 4.5 + extra), constrained_layout=True)
    ax_r, ax_s = panels["r"], panels["s"]
    for label, color, log in drawn:
        steps = log["env_steps"]
        kw = {"color": color, "lw": 2.0 if color else 1.3}
        ax_r.plot(steps, log.get("train_return", [math.nan] * len(steps)), ".-", label=label, **kw)
        ax_s.plot(steps, log.get("eval_success", [math.nan] * len(steps)), ".-", label=label, **kw)
    ax_r.set_title("training return (own reward, normalized)")
    ax_r.set_ylabel("mean episode return (normalized reward)")
    ax_s.set_title("evaluation success during training")
    ax_s.set_ylabel("fraction of evaluation episodes at the goal")
    for ax in (ax_r, ax_s):
        ax.set_xlabel("environment steps")
        ax.grid(alpha=0.3)
    ax_s.set_ylim(-0.05, 1.05)
    ax_s.legend(fontsize=8, loc="best")
    if note:
        panels["note"].axis("off")
        panels["note"].text(0, 1, note, fontsize=8, color="0.3", va="top", family="monospace",
                            transform=panels["note"].transAxes)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return missing


def default_out(run_dir: Path) -> Path:
    """<run>/report/, or runs/report/<run>/ for a shipped run (the package's files are not to be written)."""
    if run_dir.resolve().is_relative_to(REWARDS.resolve()):
        return Path("runs") / "report" / run_dir.name
    return run_dir / "report"


def write_report(run_dir: str | Path, baseline: str | Path | None = None, out: str | Path | None = None,
                 log=print) -> dict:
    """Write report.md, metrics.png, reward_curves.png; -> {name: path}. Training curves that cannot be
    found are named through `log` (and in the figure)."""
    run_dir = shipped(run_dir)
    run, records = load_run(run_dir)
    if baseline is not None and not (Path(baseline) / "train_log.csv").is_file():
        raise FileNotFoundError(f"--baseline {baseline}: no train_log.csv there (give a training run directory, "
                                "e.g. runs/human_complex)")
    out = Path(out) if out else default_out(run_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"report": out / "report.md", "metrics": out / "metrics.png", "reward_curves": out / "reward_curves.png"}
    text = markdown(run_dir, run, records, baseline, out=out)
    tmp = paths["report"].with_name(".report.md.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(paths["report"])
    plot_metrics(records, paths["metrics"], baseline, run["config"].get("targets"))
    missing = plot_reward_curves(records, paths["reward_curves"], baseline, run_dir)
    for line in missing:
        log(f"reward_curves.png: {line}")
    return paths
