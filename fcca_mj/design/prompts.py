"""Prompt templates (`prompts/*.md`): loading, strict rendering, and the stage prompts.

Templates are plain text with named placeholders `{name}` (`str.format` syntax,
literal braces written `{{` / `}}`). `render` refuses a missing value and an unused
(extra) value, so a template and the code that fills it cannot drift apart.

The stage builders at the bottom (`system_prompt`, `initial_prompt`,
`feedback_prompt`, `execution_error_prompt`) are what the tuning loop sends:

- system:           `system.md` (role), sent as the system prompt;
- initial:          `initial.md` = task + observation classes + output format (Algorithm 1 start);
- feedback:         `feedback.md` = current reward, metrics table, per-component statistics,
                    history of ALL earlier iterations, the best earlier version's code when the current
                    one is worse (`best_version.md`), the original requirements restated;
- execution_error:  `execution_error.md` = the error/traceback of the failing reply.
"""

from __future__ import annotations

import math
import string
from collections.abc import Mapping, Sequence
from pathlib import Path

from fcca_mj import PROMPTS
from fcca_mj.task.metric_schema import DESIGNER_HISTORY, METRICS, REQUIREMENT, metrics_of
from fcca_mj.task.observe import prompt_context

class PromptError(ValueError):
    """A template that cannot be loaded or rendered; the message names the template and the placeholder."""


# --- templates ---------------------------------------------------------------


def template_names(directory: Path | None = None) -> list[str]:
    """Names (file stems) of all templates in `prompts/`."""
    return sorted(p.stem for p in (directory or PROMPTS).glob("*.md"))


def _path(name: str, directory: Path | None) -> Path:
    if not name or "/" in name or "\\" in name or name.startswith("."):
        raise PromptError(f"bad template name {name!r}: use a file stem of prompts/, e.g. 'feedback'")
    path = (directory or PROMPTS) / f"{name.removesuffix('.md')}.md"
    if not path.is_file():
        raise PromptError(f"no prompt template {name!r} (looked for {path}); templates: {template_names(directory)}")
    return path


def load_template(name: str, directory: Path | None = None) -> str:
    """The text of `prompts/<name>.md`."""
    return _path(name, directory).read_text(encoding="utf-8")


def _fields(name: str, text: str) -> set[str]:
    names = set()
    try:
        parsed = list(string.Formatter().parse(text))
    except ValueError as err:  # a lone '{' or '}'
        raise PromptError(f"template {name!r}: {err} (write literal braces as '{{{{' and '}}}}')") from None
    for _, field, spec, conversion in parsed:
        if field is None:
            continue
        if not field.isidentifier() or spec or conversion:
            raise PromptError(f"template {name!r}: placeholder {{{field}{'!' + conversion if conversion else ''}"
                              f"{':' + spec if spec else ''}}} must be a plain name such as {{metrics_table}}")
        names.add(field)
    return names


def placeholders(name: str, directory: Path | None = None) -> set[str]:
    """The named placeholders of a template."""
    return _fields(name, load_template(name, directory))


def render(name: str, /, directory: Path | None = None, **values) -> str:
    """Fill a template. Every placeholder needs a value and every value must be used."""
    text = load_template(name, directory)
    wanted = _fields(name, text)
    missing, unused = sorted(wanted - values.keys()), sorted(values.keys() - wanted)
    if missing or unused:
        parts = []
        if missing:
            parts.append(f"missing value(s) for {', '.join(missing)}")
        if unused:
            parts.append(f"unused value(s) {', '.join(unused)} (the template has no such placeholder)")
        raise PromptError(f"template {name!r}: {'; '.join(parts)}; its placeholders are {sorted(wanted)}")
    return text.format(**{k: str(v) for k, v in values.items()}).strip() + "\n"


# --- tables ------------------------------------------------------------------
# the metrics' order, column labels and meanings come from fcca_mj.task.metric_schema


def fmt(value) -> str:
    """A metric value as table text."""
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        return f"{value:.4g}"
    return str(value)


def _cell(value) -> str:
    return fmt(value).replace("|", "\\|").replace("\n", " ")


def _table(header: Sequence[str], rows: Sequence[Sequence]) -> str:
    lines = ["| " + " | ".join(_cell(h) for h in header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_cell(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _bound(level: float, key: str) -> str:
    """A target level as text, e.g. '>= 0.95' for success_rate."""
    return f"{METRICS[key].reaches} {fmt(float(level))}"


def target_met(key: str, value, level: float) -> bool:
    """Whether a metric's value reaches its target level (a missing value, e.g. no arrival's time, does not)."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return False
    return value >= level if METRICS[key].better == "higher" else value <= level


def metrics_table(metrics: Mapping | None, targets: Mapping[str, float] | None = None) -> str:
    """The latest evaluation metrics as a markdown table (metric, value, meaning), with a target column saying
    which target levels are met where `targets` sets any."""
    if not metrics:
        return "(no metrics)"
    keys = [k for k in METRICS if k in metrics] + sorted(k for k in metrics if k not in METRICS)
    keys = [k for k in keys if not isinstance(metrics[k], (dict, list))]
    meaning = {k: METRICS[k].meaning if k in METRICS else "" for k in keys}
    if not targets:
        return _table(("metric", "value", "meaning"), [(k, metrics[k], meaning[k]) for k in keys])
    target = {k: f"{_bound(level, k)}: {'met' if target_met(k, metrics.get(k), level) else 'not met'}"
              for k, level in targets.items()}
    return _table(("metric", "value", "target", "meaning"),
                  [(k, metrics[k], target.get(k, ""), meaning[k]) for k in keys])


def targets_text(targets: Mapping[str, float] | None) -> str:
    """The target levels of `task.md`, by requirement; "" where none are set."""
    if not targets:
        return ""
    by_requirement: dict[int, list[str]] = {}
    for key, level in targets.items():
        by_requirement.setdefault(REQUIREMENT[key], []).append(f"{key} {_bound(level, key)}")
    lines = [f"- requirement {r}: {', '.join(bounds)}" for r, bounds in sorted(by_requirement.items())]
    return ("\nA requirement is met when the evaluation after training reaches every target level set for it:\n\n"
            + "\n".join(lines)
            + "\n\nOnce a requirement is met, work on the highest-priority one that is not, and keep every target "
            "that is met.\n")


def components_table(components: Mapping | None) -> str:
    """Per-component reward statistics: {name: {stat: value}} (or {name: value}) as a markdown table."""
    if not components:
        return "(no component statistics)"
    stats: list[str] = []
    for v in components.values():
        if isinstance(v, Mapping):
            stats += [s for s in v if s not in stats]
    if not stats:
        return _table(("component", "mean"), [(k, v) for k, v in components.items()])
    rows = [(k, *((v.get(s) for s in stats) if isinstance(v, Mapping) else (v, *[None] * (len(stats) - 1))))
            for k, v in components.items()]
    return _table(("component", *stats), rows)


def _weights_text(weights: Mapping | None) -> str:
    if not weights:
        return ""
    return ", ".join(f"{k}={fmt(float(v))}" for k, v in weights.items())


def history_table(history: Sequence[Mapping] | None) -> str:
    """All earlier iterations, one row each: the key metrics, the reward's terms or weights, a note.

    Each entry: {"iteration", "metrics", optional "candidate", "weights", "components" (names or stats), "note"}.
    """
    if not history:
        return "(no earlier iterations)"
    has_cand = any("candidate" in h for h in history)
    header = ["iteration", *(["candidate"] if has_cand else []),
              *(metric.label for metric in metrics_of(DESIGNER_HISTORY)), "reward terms", "note"]
    rows = []
    for h in history:
        m = h.get("metrics") or {}
        terms = _weights_text(h.get("weights")) or ", ".join(h.get("components") or ())
        rows.append([h.get("iteration"), *([h.get("candidate")] if has_cand else []),
                     *(m.get(k) for k in DESIGNER_HISTORY), terms or "", h.get("note", "")])
    return _table(header, rows)


# --- stage prompts -----------------------------------------------------------


EPISODE_END = {
    # training's end_on_success=True: success is the last step
    False: "an episode ends after {time_limit} s ({n_steps} decisions), when every robot has arrived (success: "
           "`obs.events.all_reached`; this step is the last one, so a bonus paid on every step inside the goal "
           "tolerance rewards lingering instead of finishing), when a robot collides (failure) or when a robot "
           "leaves the arena.",
    # end_on_success=False ("reach and stay"): the episode goes on after the team has arrived
    True: "an episode lasts {time_limit} s ({n_steps} decisions) unless a robot collides (failure) or leaves the "
          "arena; the team succeeds the first time every robot is inside its goal tolerance "
          "(`obs.events.all_reached`), and in training the episode goes on after that, so a reward paid on every "
          "step while `obs.events.all_reached` holds is paid for as long as the team stays at its goals.",
}


def task_values(scenario=None, reach_and_stay: bool = False,
                targets: Mapping[str, float] | None = None) -> dict[str, object]:
    """The numbers, episode rule and target levels of `task.md`, from a `ScenarioConfig` (default: the
    `complex` defaults).

    reach_and_stay: training episodes go on after the team has arrived (`TrainConfig.end_on_success=False`).
    targets: metric -> the level at which its requirement counts as met (`TuneConfig.targets`).
    """
    if scenario is None:
        from fcca_mj.task.scenario import ScenarioConfig

        scenario = ScenarioConfig()
    s = scenario
    n_moving = s.n_moving
    n_static = s.n_obstacles - n_moving
    return {
        "n_robots": s.n_robots,
        "formation_edge": fmt(float(s.formation_edge)),
        "arena_size": fmt(float(2 * s.arena_half)),
        "n_obstacles": s.n_obstacles,
        "obstacle_mix": f"{n_moving} moving, {n_static} static",
        "decision_hz": fmt(float(1.0 / s.dt)),
        "dt": fmt(float(s.dt)),
        "time_limit": fmt(float(s.time_limit)),
        "robot_max_speed": fmt(float(s.max_speed)),
        "obstacle_max_speed": fmt(float(s.obstacle_max_speed)),
        "robot_radius": fmt(float(s.robot_radius)),
        "obstacle_radius": fmt(float(s.obstacle_radius)),
        "hazard_distance": fmt(float(s.hazard_distance)),
        "goal_tolerance": fmt(float(s.goal_tolerance)),
        "episode_end": EPISODE_END[reach_and_stay].format(time_limit=fmt(float(s.time_limit)), n_steps=s.n_steps),
        "targets": targets_text(targets),
    }


def system_prompt() -> str:
    return render("system")


def task_prompt(scenario=None, reach_and_stay: bool = False, targets: Mapping[str, float] | None = None) -> str:
    return render("task", **task_values(scenario, reach_and_stay, targets))


def observation_prompt() -> str:
    """The observation classes rendered from `fcca_mj.task.observe` itself, so prompt and code cannot drift."""
    return render("observation", observation_classes=prompt_context())


def output_format_prompt() -> str:
    return render("output_format")


def initial_prompt(scenario=None, reach_and_stay: bool = False, targets: Mapping[str, float] | None = None) -> str:
    """Algorithm 1, first message: task, observation classes, output format; start from reaching the goal."""
    return render("initial", task=task_prompt(scenario, reach_and_stay, targets), observation=observation_prompt(),
                  output_format=output_format_prompt())


def feedback_prompt(*, iteration: int, metrics: Mapping | None, components: Mapping | None,
                    history: Sequence[Mapping] | None, reward_source: str, evaluation: str | None = None,
                    scenario=None, reach_and_stay: bool = False, best: tuple[int, str] | None = None,
                    targets: Mapping[str, float] | None = None) -> str:
    """Algorithm 2 feedback: metrics, component statistics, ALL earlier iterations, the requirements and the
    observation classes restated (each request is a new conversation, so nothing else tells the model what
    `obs` holds).

    `evaluation` says what was evaluated (e.g. "20 episodes of the complex scenario"); default from metrics["episodes"].
    `best`: (iteration, code) of the best earlier version when the current one is worse. The prompt asks the
    model to keep what made an earlier version better, and the history table holds only its terms' weights.
    `targets`: the levels at which each requirement counts as met, stated in the task and marked in the metrics.
    """
    if evaluation is None:
        n = (metrics or {}).get("episodes")
        evaluation = f"{n} evaluation episodes" if n else "evaluation episodes"
    best_version = "" if best is None else "\n" + render("best_version", iteration=best[0],
                                                          reward_source=best[1].strip())
    return render("feedback", iteration=iteration, evaluation=evaluation, reward_source=reward_source.strip(),
                  metrics_table=metrics_table(metrics, targets), components_table=components_table(components),
                  history_table=history_table(history), best_version=best_version,
                  task=task_prompt(scenario, reach_and_stay, targets), observation=observation_prompt(),
                  output_format=output_format_prompt())


def execution_error_prompt(error: str) -> str:
    """Ask for a corrected version after the reply failed (no code, syntax, refused by the checker, runtime)."""
    return render("execution_error", error=error.strip(), output_format=output_format_prompt())
