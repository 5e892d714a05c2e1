"""Scripted designer: an offline, deterministic, NON-LLM baseline.

No language model is involved. It edits the `WEIGHTS` of the reward template
(`rewards/template/reward.py`, rendered with `fcca_mj.design.reward_api.render_template`)
from the evaluation metrics by the fixed rules below, so the tuning loop, its
storage and its tests run without a network, and so the LLM designers have an
honest baseline to beat. Its reply still holds one fenced python block, so the
same pipeline (extraction, `ast` check, compile, sample runs) handles it.

Rules (rules v1; thresholds are the module constants):

0. Start (stage "initial", or iteration 0 without metrics), as in Algorithm 1: only the most
   convergent objective, reaching the goal: `goal` and `progress` at their template
   values, every other weight 0.
1. Safety: collision_rate > COLLISION_HIGH or hazard_incidents > HAZARD_HIGH -> raise
   `collision` and `proximity`.
2. Formation: formation_error > FORMATION_HIGH -> raise `formation`.
3. Arrival: timeout_rate > TIMEOUT_HIGH -> raise `progress` and `time`.
4. Steadiness (only once success_rate >= STEADY_MIN_SUCCESS): avg_accel > ACCEL_HIGH -> raise
   `velocity_stability`.

"Raise" multiplies a weight by RAISE (its sign is kept); a weight at 0 is switched
on at its template value; no weight grows beyond MAX_GAIN times its template value.
The current weights come from the `WEIGHTS` of `request.previous_source`, else from
the last history entry with "weights", else from the template. Candidate j > 0 of an
iteration multiplies every non-zero weight by a factor in [1/(1+p), 1+p] drawn from
`numpy.random.default_rng([seed, iteration, j])`: deterministic, and K candidates differ.
"""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np

from fcca_mj import REWARDS
from fcca_mj.design.designers.base import DesignerError, DesignReply, DesignRequest, finite_or_none
from fcca_mj.design.designers.codeblock import find_python

RULES_VERSION = "rules-v1"
TEMPLATE = REWARDS / "template" / "reward.py"

COLLISION_HIGH = 0.05  # fraction of episodes with a collision
HAZARD_HIGH = 0.5  # hazard-zone entries per episode
FORMATION_HIGH = 0.1  # mean formation error f until arrival
TIMEOUT_HIGH = 0.1  # fraction of episodes hitting the time limit
ACCEL_HIGH = 1.0  # mean |a| [m/s^2]
STEADY_MIN_SUCCESS = 0.5
RAISE = 1.5
MAX_GAIN = 20.0
START_TERMS = ("goal", "progress")

BANNER = "Scripted designer (non-LLM baseline, {version}): no language model wrote this reply."


def read_weights(source: str) -> dict[str, float] | None:
    """The literal top-level `WEIGHTS = {...}` of a reward file, None if it has none."""
    try:
        tree = ast.parse(source)
    except SyntaxError:
        return None
    for node in tree.body:
        targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) else []
        if any(isinstance(t, ast.Name) and t.id == "WEIGHTS" for t in targets) and node.value is not None:
            try:
                value = ast.literal_eval(node.value)
            except ValueError:
                return None
            if isinstance(value, dict) and all(isinstance(k, str) for k in value):
                try:
                    return {k: float(v) for k, v in value.items()}
                except (TypeError, ValueError):
                    return None
    return None


def _round(x: float) -> float:
    return float(f"{x:.4g}")


class ScriptedDesigner:
    """Fixed metric -> weight rules on the reward template. `is_llm = False`: a baseline, not an LLM."""

    name = "scripted"
    is_llm = False

    def __init__(self, seed: int = 0, perturbation: float = 0.3, template: str | Path | None = None):
        self.seed, self.perturbation = int(seed), float(perturbation)
        self.template = Path(template) if template else TEMPLATE
        if not self.template.is_file():
            raise DesignerError(f"scripted designer: reward template {self.template} not found", kind="config")
        self.template_source = self.template.read_text(encoding="utf-8")
        defaults = read_weights(self.template_source)
        if not defaults:
            raise DesignerError(f"scripted designer: {self.template} has no literal WEIGHTS dict", kind="config")
        self.defaults = defaults
        self.model = f"scripted-{RULES_VERSION}"

    # --- the rules -------------------------------------------------------------

    def current_weights(self, request: DesignRequest) -> dict[str, float]:
        found = read_weights(request.previous_source) if request.previous_source else None
        if found is None:
            found = next((h["weights"] for h in reversed(request.history) if h.get("weights")), None)
        weights = dict(self.defaults)
        weights.update({k: float(v) for k, v in (found or {}).items() if k in self.defaults})
        return weights

    def _raise(self, weights: dict, terms, reason: str, notes: list[str]):
        changed = []
        for t in terms:
            if t not in weights:
                continue
            w, d = weights[t], self.defaults[t]
            new = d if w == 0 else w * RAISE
            if d != 0 and abs(new) > MAX_GAIN * abs(d):
                new = MAX_GAIN * d
            if new != w:
                weights[t] = new
                changed.append(f"{t} {w:g} -> {new:g}")
        notes.append(f"{reason}: " + (", ".join(changed) if changed else "already at the cap"))

    def rules(self, request: DesignRequest) -> tuple[dict[str, float], list[str]]:
        """(weights before perturbation, notes on the rules that fired)."""
        notes: list[str] = []
        if request.stage == "initial" or (request.iteration == 0 and not request.metrics):
            weights = {k: (v if k in START_TERMS else 0.0) for k, v in self.defaults.items()}
            notes.append("rule 0 (Algorithm 1 start): only the most convergent objective, reaching the goal: "
                         + ", ".join(k for k in START_TERMS if k in weights) + "; all other weights 0")
            return weights, notes
        weights = self.current_weights(request)
        if request.stage == "execution_error":
            notes.append("the previous scripted reply failed; sending the current weights again")
            return weights, notes
        m = request.metrics or {}
        get = lambda k: finite_or_none(m.get(k))  # noqa: E731
        coll, haz = get("collision_rate"), get("hazard_incidents")
        unsafe = [f"{k} {v:.4g} > {t}" for k, v, t in (("collision_rate", coll, COLLISION_HIGH),
                                                       ("hazard_incidents", haz, HAZARD_HIGH)) if v is not None and v > t]
        if unsafe:
            self._raise(weights, ("collision", "proximity"), f"rule 1 (safety): {' and '.join(unsafe)}", notes)
        form = get("formation_error")
        if form is not None and form > FORMATION_HIGH:
            self._raise(weights, ("formation",), f"rule 2 (formation): formation_error {form:.4g} > {FORMATION_HIGH}",
                        notes)
        tout = get("timeout_rate")
        if tout is not None and tout > TIMEOUT_HIGH:
            self._raise(weights, ("progress", "time"), f"rule 3 (arrival): timeout_rate {tout:.4g} > {TIMEOUT_HIGH}",
                        notes)
        succ, acc = get("success_rate"), get("avg_accel")
        if succ is not None and succ >= STEADY_MIN_SUCCESS and acc is not None and acc > ACCEL_HIGH:
            self._raise(weights, ("velocity_stability",), f"rule 4 (steadiness): avg_accel {acc:.4g} > {ACCEL_HIGH}",
                        notes)
        if not notes:
            notes.append("no rule fired (all metrics within the thresholds): weights kept")
        return weights, notes

    def perturb(self, weights: dict[str, float], iteration: int, candidate: int) -> dict[str, float]:
        if candidate <= 0 or self.perturbation <= 0:
            return dict(weights)
        rng = np.random.default_rng([self.seed, max(int(iteration), 0), int(candidate)])
        span = np.log1p(self.perturbation)
        factors = np.exp(rng.uniform(-span, span, size=len(weights)))
        return {k: (w * float(f) if w != 0 else 0.0) for (k, w), f in zip(weights.items(), factors)}

    def design(self, request: DesignRequest) -> DesignReply:
        from fcca_mj.design.reward_api import render_template

        weights, notes = self.rules(request)
        weights = {k: _round(v) for k, v in self.perturb(weights, request.iteration, request.candidate).items()}
        source = render_template(weights, source=self.template_source).rstrip() + "\n"
        lines = [BANNER.format(version=RULES_VERSION),
                 f"Iteration {request.iteration}, candidate {request.candidate}, stage {request.stage}.", "",
                 "Rules applied:", *(f"- {n}" for n in notes)]
        if request.candidate > 0:
            lines.append(f"- candidate {request.candidate}: non-zero weights perturbed by up to "
                         f"x{1 + self.perturbation:g} (seed {self.seed})")
        lines += ["", "Weights: " + ", ".join(f"{k}={v:g}" for k, v in weights.items()), "", "```python",
                  source.rstrip("\n"), "```", ""]
        text = "\n".join(lines)
        return DesignReply(text=text, source=find_python(text), model=self.model, usage=None, stop_reason="scripted")
