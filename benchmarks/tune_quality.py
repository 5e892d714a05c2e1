"""Quality of the tuning loop: the scripted designer (the non-LLM baseline) from `rewards/goal_only`
on `complex`, per iteration, next to the human reward trained with the same total budget.

    python benchmarks/tune_quality.py [--budget 1000000] [--iterations 5] [--candidates 2] [--out DIR]
    python benchmarks/tune_quality.py --tiny          # a smoke run of a few hundred steps (CI-sized)
    python benchmarks/tune_quality.py ... --protocol-episodes 100   # also re-check on seeds 0-2 x 100

Iteration 0 trains `rewards/goal_only` (Algorithm 1's start, here directly on `complex`: no
`simple` phase); every later iteration trains the scripted designer's next candidates,
warm-started from the last chosen policy (if it reached --warm-start-min-success). The budget per
candidate defaults to `fcca-mj tune`'s (1M steps; about 1.5 h per 4 iterations on 2 cores with the
from-scratch settings of docs/results.md). Every version and the human reward are evaluated on
the same `--eval-episodes` episodes (evaluation seed = --seed). The human reward gets the total
environment steps the whole tuning run used (all candidates of all iterations; `--human-budget
lineage` gives it only the steps along the chosen warm-start chain instead). 20 episodes decide the
loop but are coarse (one episode is 5 points): `--protocol-episodes N` evaluates every chosen version
and the human run again on seeds 0, 1, 2 x N episodes and adds a second table.

Writes <out>/tune_quality.json (schema fcca-mj/bench/tune-quality/v1) and <out>/tune_quality.md;
the tuning run itself lies in <out>/rewards/<run>/ (report it with `fcca-mj report`), training
dirs in <out>/runs/. Rerunning with the same --out resumes the tuning run and reuses a finished
human run; `--human-run DIR` uses one trained elsewhere if its budget never bound it.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from fcca_mj import REWARDS
from fcca_mj.cli import _parse_sets
from fcca_mj.design.reward_api import load_reward
from fcca_mj.design.tune import TuneConfig, load_run, make_tune_config, resume_config, tune
from fcca_mj.design.tune_store import read_json
from fcca_mj.rl.evaluate import evaluate, policy_actor, write_json_atomic
from fcca_mj.rl.train import load_policy, make_config, train
from fcca_mj.task.metric_schema import TABLE_I, metrics_of
from fcca_mj.task.metrics import git_revision
from fcca_mj.task.scenario import load_scenario

SCHEMA = "fcca-mj/bench/tune-quality/v1"
TINY_TRAIN = {"n_envs": 4, "n_steps": 32, "batch_size": 64, "n_epochs": 2, "eval_every": 128, "eval_episodes": 2,
              "final_eval_episodes": 2}
PROTOCOL_SEEDS = (0, 1, 2)
COLUMNS = metrics_of(TABLE_I)  # the columns of `fcca-mj report`'s Table I


def _cells(metrics: dict) -> list[str]:
    return [m.format(metrics.get(m.key)) for m in COLUMNS]


def protocol(policy, label: str, tier: str, args, out: Path) -> dict:
    """The policy on seeds 0-2 x --protocol-episodes (the loop itself decides on 20 episodes of one seed)."""
    report = evaluate(load_scenario(args.scenario), tier, policy_actor(load_policy(policy)), label,
                      seeds=list(PROTOCOL_SEEDS), n_per_seed=args.protocol_episodes, progress=False, out=out)
    return {m.key: report["metrics"].get(m.key) for m in COLUMNS}


def same_human_run(run: Path, tc) -> dict:
    """The status of a finished human run that is the run this benchmark would train: the same config
    but for the budget, and stopped by the plateau rule before this budget. The learning rate and clip
    range are constants, so the budget only caps a run: one stopped early is the same under any larger
    budget. Anything else exits with the reason."""
    status = read_json(run / "status.json") if (run / "status.json").exists() else {}
    if status.get("state") != "finished":
        raise SystemExit(f"--human-run {run}: not a finished training run (status.json state {status.get('state')})")
    saved, wanted = read_json(run / "config.json"), tc.model_dump()
    differ = sorted(k for k in wanted if k not in ("total_steps", "reward") and saved.get(k) != wanted[k])
    if load_reward(saved["reward"]).source != load_reward(wanted["reward"]).source:
        differ.append("reward")
    if differ:
        raise SystemExit(f"--human-run {run}: its config differs in {', '.join(differ)}; train the human run here")
    stopped_early = status.get("stop_reason") == "plateau" and status["env_steps"] < wanted["total_steps"]
    if saved["total_steps"] != wanted["total_steps"] and not stopped_early:
        raise SystemExit(f"--human-run {run}: budget {saved['total_steps']} and not stopped by the plateau rule "
                         f"before this run's {wanted['total_steps']} steps; train the human run here")
    return status


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--budget", type=int, default=TuneConfig.model_fields["total_steps"].default,
                    help="environment steps per candidate (tune's default: %(default)s)")
    ap.add_argument("--iterations", type=int, default=TuneConfig.model_fields["iterations"].default)
    ap.add_argument("--candidates", type=int, default=1)
    ap.add_argument("--eval-episodes", type=int, default=20)
    ap.add_argument("--scenario", default="complex")
    ap.add_argument("--train-scenario", default=None, help="train the iterations and the human run on this scenario "
                    "(tune's option; default: --scenario); evaluation always uses --scenario")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--start-policy", default=None, help="warm start of iteration 0 and of the human run "
                    "(e.g. an `fcca-mj imitate` clone); default: both from scratch")
    ap.add_argument("--warm-start-min-success", type=float, metavar="S",
                    default=TuneConfig.model_fields["warm_start_min_success"].default,
                    help="warm-start only from versions with success >= S "
                         "(tune's option; default %(default)s; 0: always)")
    ap.add_argument("--human-budget", choices=["total", "lineage"], default="total")
    ap.add_argument("--human-run", default=None, metavar="DIR",
                    help="a finished human run to use instead of training one: the same config but for the budget, "
                         "and stopped by the plateau rule before this budget (e.g. trained in parallel with the loop)")
    ap.add_argument("--protocol-episodes", type=int, default=0, metavar="N",
                    help="also evaluate every chosen version and the human run on seeds 0-2 x N episodes")
    ap.add_argument("--train", action="append", default=[], metavar="KEY=VALUE", help="TrainConfig override")
    ap.add_argument("--warm-train", action="append", default=[], metavar="KEY=VALUE",
                    help="TrainConfig override for the iterations that warm-start (the human run never does)")
    ap.add_argument("--out", default="runs/bench_tune_quality", help="output directory")
    ap.add_argument("--tiny", action="store_true", help="smoke run: 256 steps, 2 iterations, 4 episodes")
    args = ap.parse_args()
    overrides = _parse_sets(args.train, flag="--train")
    if args.tiny:
        args.budget, args.iterations, args.eval_episodes = 256, 2, 4
        overrides = {**TINY_TRAIN, **overrides}
    out = Path(args.out)
    root, runs = out / "rewards", out / "runs"
    trained_on = f"_train_{Path(args.train_scenario).stem}" if args.train_scenario else ""
    name = (f"scripted_goal_only_{args.scenario}_s{args.seed}{trained_on}"
            + ("_from_policy" if args.start_policy else ""))
    t0 = time.perf_counter()

    # 1. the tuning run (resumed if this --out already holds it)
    if (root / name / "run.json").exists():
        cfg = resume_config(root / name, workers=args.workers)
        tune(cfg, root=root, resume=True)
    else:
        cfg = make_tune_config(run=name, designer="scripted", iterations=args.iterations, candidates=args.candidates,
                               total_steps=args.budget, init_iterations=0, scenario=args.scenario,
                               start_reward=str(REWARDS / "goal_only"), seed=args.seed,
                               eval_episodes=args.eval_episodes, workers=args.workers, runs_root=str(runs.resolve()),
                               train_overrides=overrides, start_policy=args.start_policy,
                               warm_train_overrides=_parse_sets(args.warm_train, flag="--warm-train"),
                               warm_start_min_success=args.warm_start_min_success,
                               train_scenario=args.train_scenario)
        tune(cfg, root=root)
    run, records = load_run(root / name)
    cfg = run["config"]
    rows, total_steps, lineage_steps = [], 0, 0
    for r in records:
        for c in r["candidates"]:  # failed trainings used their steps too
            res = read_json(root / name / f"iter_{r['iteration']}" / f"cand_{c['candidate']}" / "result.json")
            total_steps += (res.get("train_status") or {}).get("env_steps") or 0
        lineage_steps += r.get("env_steps") or 0
        rows.append({"iteration": r["iteration"], "chosen": r["chosen"], "env_steps": r.get("env_steps"),
                     "lineage_env_steps": lineage_steps,
                     **{m.key: (r.get("metrics") or {}).get(m.key) for m in COLUMNS}})
        if args.protocol_episodes and r["chosen"] is not None:
            version = f"iter_{r['iteration']}/cand_{r['chosen']}"
            rows[-1]["protocol"] = protocol(root / name / version / "policy.zip", f"ppo:{name}/{version}", cfg["tier"],
                                            args, out / f"protocol_iter_{r['iteration']}.json")

    # 2. the human reward with the same total budget, evaluated on the same episodes
    budget = max(1, total_steps if args.human_budget == "total" else lineage_steps)
    start = cfg.get("start_policy")
    train_scenario = cfg.get("train_scenario") or args.scenario
    tc = make_config(**{**cfg["train_overrides"], "reward": str(REWARDS / "human"),
                        "scenario": train_scenario,
                        "total_steps": budget, "seed": args.seed, "init_from": start})
    if args.human_run:
        hdir, status = Path(args.human_run), same_human_run(Path(args.human_run), tc)
    else:
        hdir = runs / (f"human_{args.scenario}_s{args.seed}_{budget}{trained_on}" + ("_from_policy" if start else ""))
        status = read_json(hdir / "status.json") if (hdir / "status.json").exists() else {}
        if status.get("state") != "finished":
            status = train(tc, hdir, resume=(hdir / "checkpoints" / "policy.zip").exists(), progress=False)
    human = None
    if status.get("state") == "finished":
        report = evaluate(load_scenario(args.scenario), cfg["tier"], policy_actor(load_policy(hdir)), "ppo:human",
                          seeds=[cfg["seed"]], n_per_seed=cfg["eval_episodes"], progress=False,
                          out=out / "human_eval.json", extra={"env_steps": status.get("env_steps")})
        human = {"env_steps": status.get("env_steps"), "stop_reason": status.get("stop_reason"),
                 **{m.key: report["metrics"].get(m.key) for m in COLUMNS}}
        if args.protocol_episodes:
            human["protocol"] = protocol(hdir, "ppo:human", cfg["tier"], args, out / "protocol_human.json")

    result = {"schema": SCHEMA, "scenario": args.scenario, "designer": run["designer"], "start_reward": "goal_only",
              "budget_per_candidate": cfg["total_steps"], "iterations": cfg["iterations"],
              "candidates": cfg["candidates"], "eval_episodes": cfg["eval_episodes"], "eval_seed": cfg["seed"],
              "train_overrides": cfg["train_overrides"], "warm_train_overrides": cfg.get("warm_train_overrides", {}),
              "train_scenario": train_scenario, "start_policy": start,
              "warm_start_min_success": cfg.get("warm_start_min_success", 0.0), "tuning_total_env_steps": total_steps,
              "human_budget": args.human_budget, "human_total_steps": budget, "per_iteration": rows,
              "human": human, "human_status": status.get("state"), "human_run_dir": str(hdir),
              "run_dir": str(root / name),
              "wall_time_s": round(time.perf_counter() - t0, 1), "git_revision": git_revision(), "tiny": args.tiny}
    write_json_atomic(out / "tune_quality.json", result)
    head = ["version", "env steps", *(m.label for m in COLUMNS)]
    lines = [f"# Tuning quality: scripted designer from goal_only on `{args.scenario}`", "",
             f"{cfg['candidates']} candidate(s) x {cfg['total_steps']} steps per iteration; every version evaluated "
             f"on the same {cfg['eval_episodes']} episodes (seed {cfg['seed']}). The human reward was given "
             f"{budget} steps ({args.human_budget} budget of the tuning run: {total_steps} steps in all, "
             f"{lineage_steps} along the chosen chain)"
             + (f" and ran {human['env_steps']} (stop: {human['stop_reason']})." if human else ".")
             + (f" The human run is `{hdir}` (`--human-run`, trained with a budget of "
                f"{read_json(hdir / 'config.json')['total_steps']})." if args.human_run else "")
             + (f" The iterations and the human run train on `{Path(train_scenario).name}`, every evaluation is on "
                f"`{args.scenario}`." if train_scenario != args.scenario else "")
             + (f" Iteration 0 and the human run start from the policy {start}, not from scratch." if start else "")
             + (f" An iteration warm-starts from the last chosen version only if its success reached "
                f"{cfg['warm_start_min_success']}, else it trains from "
                + ("the start policy." if start else "scratch.") if cfg.get("warm_start_min_success")
                else " Every iteration warm-starts from the last chosen version.")
             + (" **Tiny smoke run: the numbers mean nothing.**"
                                                            if args.tiny else ""), "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        lines.append("| " + " | ".join([f"iter {r['iteration']} (cand {r['chosen']})", str(r["lineage_env_steps"]),
                                        *_cells(r)]) + " |")
    if human:
        lines.append("| " + " | ".join(["human", str(human["env_steps"]), *_cells(human)]) + " |")
    checked = [(f"iter {r['iteration']} (cand {r['chosen']})", r["protocol"]) for r in rows if r.get("protocol")]
    checked += [("human", human["protocol"])] if human and human.get("protocol") else []
    if checked:
        lines += ["", f"The same policies on the protocol's seeds {', '.join(map(str, PROTOCOL_SEEDS))} x "
                  f"{args.protocol_episodes} episodes:", "", "| " + " | ".join(head[:1] + head[2:]) + " |",
                  "|" + "---|" * (len(head) - 1)]
        lines += ["| " + " | ".join([label, *_cells(m)]) + " |" for label, m in checked]
    (out / "tune_quality.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    print("\n".join(lines))
    print(f"\nwrote {out / 'tune_quality.json'} and {out / 'tune_quality.md'}")


if __name__ == "__main__":
    main()
