"""`fcca-mj`: one sub-command per job. Run `fcca-mj <command> --help` for the options."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from fcca_mj import __version__
from fcca_mj.cli_options import add_model_options, given, option_of
from fcca_mj.config import DEFAULT_TARGETS, TrainConfig, TrainError, TuneConfig, make_config


class CLIError(Exception):
    """A user error: printed as one message, exit code 2."""


def _scenario(name: str):
    from fcca_mj.task.scenario import load_scenario

    return load_scenario(name)


TIER_HELP = ("simulation tier; planar (the default of every command): the rigid-body model policies train and "
             "are scored on; wheeled: 240 Hz Mecanum wheels and contacts, slower (docs/tiers.md)")
SEED_HELP = "evaluation seed: episode K of seed S is the same episode in eval, rollout, render and scenario show"


def _add_common(p: argparse.ArgumentParser, episodes: int = 20) -> None:
    p.add_argument("--scenario", default="complex", help="open | simple | complex | dense | a .toml/.yaml file")
    p.add_argument("--tier", default="planar", choices=["planar", "wheeled"], help=TIER_HELP)
    p.add_argument("--episodes", type=int, default=episodes, help="episodes per seed")
    p.add_argument("--json", dest="json_out", default=None, help="write the metrics JSON here")
    p.add_argument("--n-envs", type=int, default=16, help="environments stepped together")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _positive(name: str, value: int) -> None:
    if value <= 0:
        raise CLIError(f"--{name} must be a positive integer, got {value}")


def _episode_index(value: int) -> None:
    if value < 0:
        raise CLIError(f"--episode must be 0 or more (episodes of a seed are numbered 0, 1, ...), got {value}")


def _check_image(flag: str, path: str) -> None:
    """Refuse, before any work, a plot path whose suffix matplotlib cannot write."""
    from matplotlib.backend_bases import FigureCanvasBase

    kinds = FigureCanvasBase.get_supported_filetypes()
    suffix = Path(path).suffix.lower().lstrip(".")
    if suffix not in kinds:
        raise CLIError(f"{flag} {path}: not an image type matplotlib writes; end it in .png "
                       f"(or one of .{', .'.join(sorted(kinds))})")


# -- rollout / eval -------------------------------------------------------------------------------------
def _policy_label(path: str) -> str:
    """The run or reward directory a policy lives in: runs/x -> x, rewards/human/policy.zip -> human."""
    p = Path(path)
    return p.name if p.is_dir() else (p.parent.name or p.stem)


def cmd_rollout(args) -> int:
    from fcca_mj.baselines import make_controller
    from fcca_mj.rl.evaluate import controller_actor, evaluate, format_table

    _positive("episodes", args.episodes)
    _positive("n-envs", args.n_envs)
    cfg = _scenario(args.scenario)
    ctl = make_controller(args.controller)
    seeds = args.seeds if args.seeds is not None else [args.seed]
    report = evaluate(cfg, args.tier, controller_actor(ctl), ctl.name, seeds, args.episodes, n_envs=args.n_envs,
                      progress=not args.quiet, out=args.json_out)
    print(format_table(report))
    return 0


def cmd_eval(args) -> int:
    from fcca_mj.baselines import make_controller
    from fcca_mj.rl.evaluate import controller_actor, evaluate, format_table, policy_actor

    _positive("episodes", args.episodes)
    _positive("n-envs", args.n_envs)
    cfg = _scenario(args.scenario)
    if (args.policy is None) == (args.controller is None):
        raise CLIError("give exactly one of --policy PATH or --controller NAME")
    if args.policy is not None:
        from fcca_mj.rl.train import load_policy

        actor, name = policy_actor(load_policy(args.policy)), f"ppo:{_policy_label(args.policy)}"
    else:
        if args.margin is not None and args.controller != "orca-f":
            raise CLIError("--margin applies to --controller orca-f only")
        kwargs = {"safety_margin": args.margin} if args.margin is not None else {}
        ctl = make_controller(args.controller, **kwargs)
        actor, name = controller_actor(ctl), getattr(ctl, "label", ctl.name)
    report = evaluate(cfg, args.tier, actor, name, args.seeds, args.episodes, n_envs=args.n_envs,
                      progress=not args.quiet, out=args.json_out)
    print(format_table(report))
    return 0


# -- train --------------------------------------------------------------------------------------------
def _parse_sets(items: list[str] | None, flag: str = "--set", example: str = "n_epochs=5") -> dict:
    """KEY=VALUE pairs; VALUE is read as JSON where it parses (numbers, true/false), else as a string."""
    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise CLIError(f"{flag} {item!r}: expected KEY=VALUE, e.g. {flag} {example}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


# every TrainConfig field is a `train` option; `--set KEY=VALUE` sets the same fields (scripts and docs use it)
TRAIN_FIELDS = tuple(TrainConfig.model_fields)
# `imitate`: the fields that shape the clone's data and network as options, the rest through --set
IMITATE_FIELDS = ("scenario", "tier", "seed", "n_envs", "encoder")


def _config_kwargs(args, fields: tuple[str, ...]) -> dict:
    """The TrainConfig fields of the command line, from their options and --set; one field set both ways is
    refused rather than one of the two values silently winning."""
    options, sets = given(args, fields), _parse_sets(args.set)
    both = sorted(options.keys() & sets.keys())
    if both:
        raise CLIError(f"{option_of(both[0])} and --set {both[0]}=... both set {both[0]}; give one of them")
    return {**options, **sets}


def cmd_train(args) -> int:
    from fcca_mj.rl.train import train

    if args.total_steps is not None:
        _positive("total-steps", args.total_steps)
    cfg = make_config(**_config_kwargs(args, TRAIN_FIELDS))
    reward = Path(cfg.reward)
    if not (reward / "reward.py").exists() and not (reward.suffix == ".py" and reward.exists()):
        raise CLIError(f"--reward {reward}: no reward.py there; give a directory holding reward.py, a .py file "
                       f"or a shipped reward's name (e.g. rewards/human)")
    _scenario(cfg.scenario)
    out = Path(args.out) if args.out else Path("runs") / f"{Path(cfg.reward).name}_{cfg.scenario}_s{cfg.seed}"
    status = train(cfg, out, resume=args.resume, progress=not args.quiet, overwrite=args.overwrite)
    print(json.dumps({k: v for k, v in status.items() if k != "traceback"}, indent=2))
    if status["state"] != "finished":
        print(f"training failed: {status.get('error')}", file=sys.stderr)
        return 1
    print(f"run written to {out}")
    return 0


# -- imitate ------------------------------------------------------------------------------------------
def cmd_imitate(args) -> int:
    from fcca_mj.rl.imitate import imitate

    for name in ("rounds", "steps-per-round", "epochs"):
        _positive(name, getattr(args, name.replace("-", "_")))
    cfg = make_config(**_config_kwargs(args, IMITATE_FIELDS))
    _scenario(cfg.scenario)
    out = Path(args.out) if args.out else Path("runs") / f"bc_{args.controller}_{cfg.scenario}_s{cfg.seed}"
    try:
        summary = imitate(cfg, out, controller=args.controller, margin=args.margin, rounds=args.rounds,
                          steps_per_round=args.steps_per_round, epochs=args.epochs, progress=not args.quiet)
    except FileExistsError as err:
        raise CLIError(str(err)) from None
    print(f"behaviour cloning of {summary['teacher']}: success {summary['success_rate']:.2f} on 100 episodes; "
          f"warm-start PPO from it with: fcca-mj train --init-from {out} --encoder {cfg.encoder}")
    return 0


# -- compare ------------------------------------------------------------------------------------------
def _methods(groups: list[list[str]] | None) -> list[tuple[str, list[str]]]:
    methods = []
    for name, *paths in groups or ():
        if name.endswith(".json"):
            raise CLIError(f"--method {name}: the first value is the method's name, then its eval JSONs, "
                           "e.g. --method human runs/evals/human_s0.json runs/evals/human_s1.json")
        if not paths:
            raise CLIError(f"--method {name}: no eval JSON; name one per training run after the method's name")
        methods.append((name, paths))
    return methods


def cmd_compare(args) -> int:
    from fcca_mj.rl.compare import compare

    try:
        compare(args.reports, args.out, _methods(args.method))
    except ValueError as err:  # a report that fails the schema, mixed scenarios or protocols, nothing to compare
        raise CLIError(str(err)) from None
    prefix = Path(args.out)
    print(prefix.with_suffix(".md").read_text())
    print(f"wrote {prefix.with_suffix('.md')}, {prefix.with_suffix('.json')} and {prefix.with_suffix('.png')}")
    return 0


# -- scenario -----------------------------------------------------------------------------------------
def cmd_scenario_show(args) -> int:
    _episode_index(args.episode)
    cfg = _scenario(args.name)
    if args.out:
        _check_image("--out", args.out)
    ep = cfg.eval_episode(args.seed, args.episode)
    print(cfg.model_dump_json(indent=2))
    if args.out:
        from fcca_mj.plots import plot_layout

        plot_layout(cfg, ep, args.out)
        print(f"layout of episode {args.episode} of evaluation seed {args.seed} (episode seed {ep.seed}) "
              f"written to {args.out}")
    return 0


# -- tune / report ------------------------------------------------------------------------------------
# every TuneConfig field is a `tune` option but the dicts, which --train/--warm-train/--target KEY=VALUE fill
TUNE_FIELDS = tuple(name for name in TuneConfig.model_fields
                    if name not in ("train_overrides", "warm_train_overrides", "targets"))


EXIT_WAITING = 3  # `tune --designer manual`: a request is written out and waits for its reply


def cmd_tune(args) -> int:
    from fcca_mj.design.designers import DesignerError
    from fcca_mj.design.tune import TuneError, make_tune_config, resume_config, tune

    options = {name: getattr(args, name) for name in TUNE_FIELDS}
    # None where the flag is not given
    options["train_overrides"] = _parse_sets(args.train, flag="--train") or None
    options["warm_train_overrides"] = _parse_sets(args.warm_train, flag="--warm-train") or None
    # --target changes the default levels one by one; --no-targets states none
    targets = _parse_sets(args.target, flag="--target", example="formation_error=0.05")
    if args.no_targets and targets:
        raise CLIError("--no-targets does not go with --target (it states no target levels)")
    options["targets"] = {} if args.no_targets else ({**DEFAULT_TARGETS, **targets} if targets else None)
    try:
        if args.resume:
            path = Path(args.resume)
            if args.root:
                raise CLIError("--root does not go with --resume (the run directory is given)")
            cfg = resume_config(path, **options)
            if path.resolve().name != cfg.run:
                raise CLIError(f"--resume {path}: the directory is named {path.resolve().name!r} but its run.json "
                               f"is run {cfg.run!r}; rename it back")
            run = tune(cfg, root=path.resolve().parent, resume=True)
        else:
            if not args.run:
                raise CLIError("--run NAME is required (or --resume runs/tune/<run> to continue one)")
            cfg = make_tune_config(**{k: v for k, v in options.items() if v is not None})
            run = tune(cfg, root=args.root)
    except (TuneError, DesignerError) as err:
        raise CLIError(str(err)) from None
    if run.get("state") == "waiting":  # the manual designer: the replies go beside the prompts it wrote
        return EXIT_WAITING
    if run.get("state") != "finished":  # the loop ran, but its outcome is a failure: say so in the exit code
        print(f"fcca-mj tune: {run.get('state')}: {run.get('error')}", file=sys.stderr)
        return 1
    return 0


def cmd_report(args) -> int:
    from fcca_mj.design.report import write_report
    from fcca_mj.design.tune import TuneError

    try:
        paths = write_report(args.run_dir, baseline=args.baseline, out=args.out)
    except TuneError as err:
        raise CLIError(str(err)) from None
    for path in paths.values():
        print(f"wrote {path}")
    return 0


# -- render / sim2sim / export (pre-deployment) -----------------------------------------------------------
def _pick_actor(args, cfg, pert=None):
    """(actor, name) from --policy (.zip, run directory or .onnx) or --controller."""
    from fcca_mj.baselines import make_controller
    from fcca_mj.deploy.runner import ObsParams
    from fcca_mj.deploy.sim2sim import MeasuredActor, load_actor
    from fcca_mj.rl.evaluate import controller_actor

    if (args.policy is None) == (args.controller is None):
        raise CLIError("give exactly one of --policy PATH or --controller NAME")
    if args.policy is not None:
        act, name, _ = load_actor(args.policy)
        return MeasuredActor(act, ObsParams.from_scenario(cfg), pert), name
    if pert is not None and (pert.observes or pert.latency):
        raise CLIError("--perturb with observation noise or latency needs --policy (controllers read the true state)")
    kwargs = {"safety_margin": args.margin} if args.margin is not None else {}
    ctl = make_controller(args.controller, **kwargs)
    return controller_actor(ctl), getattr(ctl, "label", ctl.name)


def cmd_render(args) -> int:
    from fcca_mj.deploy.render import RenderError, render_episode
    from fcca_mj.deploy.sim2sim import Perturbation, Sim2SimError, apply_physics, scenario_for
    from fcca_mj.task.scenario import episode_seed

    _episode_index(args.episode)
    if args.trajectory is not None:
        _check_image("--trajectory", args.trajectory)
    try:
        pert = Perturbation.parse(args.perturb)
        cfg = scenario_for(_scenario(args.scenario), pert)
        actor, name = _pick_actor(args, cfg, pert)
        if args.out is None and args.trajectory is None:
            raise CLIError("give --out VIDEO.mp4 and/or --trajectory PLOT.png")
        seed = episode_seed(args.seed, args.episode)
        res = render_episode(cfg, args.tier, actor, seed, args.out, trajectory=args.trajectory, width=args.width,
                             height=args.height, fps=args.fps, camera=args.camera, max_steps=args.max_steps,
                             progress=not args.quiet, title=f"{name}: {cfg.name} / {args.tier}, seed {args.seed} "
                             f"episode {args.episode}", task_hook=lambda task: apply_physics(task, pert),
                             quality=args.quality)
    except (RenderError, Sim2SimError) as err:
        raise CLIError(str(err)) from None
    m = res["metrics"]
    outcome = "success" if m.success else ("collision" if m.collision else ("timeout" if m.timeout else "cut short"))
    print(f"{name} on {cfg.name}/{args.tier}, episode seed {seed}: {outcome} after {m.steps} decisions, "
          f"formation error {m.formation_error:.3f}" + (f", {m.time_s:.1f} s" if m.time_s else ""))
    if res["video"]:
        print(f"video: {res['video']} ({res['frames']} frames, {args.width}x{args.height} @ {args.fps:g} fps, "
              f"H.264; {res['backend']}, {res['quality']} quality, {res['render_fps']:.1f} frames/s)")
    if res["trajectory"]:
        print(f"trajectory: {res['trajectory']}")
    return 0


def cmd_sim2sim(args) -> int:
    from fcca_mj.deploy.sim2sim import (Perturbation, Sim2SimError, Thresholds, format_report, policy_scenario,
                                        run_sim2sim)

    _positive("episodes", args.episodes)
    _positive("n-envs", args.n_envs)
    try:
        pert = Perturbation.parse(args.perturb)
        thr = Thresholds(success_drop=args.max_success_drop, formation_rise=args.max_formation_rise,
                         min_success=args.min_success)
        cfg = _scenario(args.scenario or policy_scenario(args.policy) or "complex")
        report = run_sim2sim(args.policy, cfg, episodes=args.episodes, seed=args.seed, perturbation=pert,
                             thresholds=thr, n_envs=args.n_envs, progress=not args.quiet, out=args.json_out,
                             profiles=args.profiles)
    except Sim2SimError as err:
        raise CLIError(str(err)) from None
    print(format_report(report))
    if args.json_out:
        print(f"report written to {args.json_out}")
    return report["exit_code"]


def cmd_export(args) -> int:
    from fcca_mj.deploy.export import ExportError, export_onnx, format_export
    from fcca_mj.rl.evaluate import write_json_atomic

    try:
        report = export_onnx(args.policy, args.out, scenario=args.scenario, opset=args.opset)
    except ExportError as err:
        print(f"fcca-mj export: {err}", file=sys.stderr)
        return 1
    print(format_export(report))
    if args.json_out:
        write_json_atomic(args.json_out, report)
        print(f"report written to {args.json_out}")
    return 0


def cmd_deploy(args) -> int:
    from fcca_mj.deploy.runner import run_cli

    return run_cli(args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fcca-mj", description=__doc__)
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("rollout", help="run a classic controller and write the metrics JSON")
    _add_common(p)
    p.add_argument("--controller", default="scripted", choices=["scripted", "orca-f", "apf"])
    p.add_argument("--seed", type=int, default=0, help=SEED_HELP + "; runs episodes 0..N-1")
    p.add_argument("--seeds", type=int, nargs="+", default=None, help="several evaluation seeds")
    p.set_defaults(func=cmd_rollout)

    p = sub.add_parser("eval", help="evaluate a trained policy or a controller with the paper's protocol")
    _add_common(p, episodes=300)
    p.add_argument("--policy", default=None, help="policy.zip or a run directory")
    p.add_argument("--controller", default=None, choices=["scripted", "orca-f", "apf"])
    p.add_argument("--margin", type=float, default=None, help="ORCA-F safety margin [m]")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2],
                   help="evaluation seeds, episodes 0..N-1 of each: the episodes render and scenario show "
                        "pick with --seed S --episode K")
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser("train", help="train the shared PPO policy on a reward file")
    p.add_argument("--out", default=None, help="run directory (default: runs/<reward>_<scenario>_s<seed>)")
    p.add_argument("--resume", action="store_true", help="continue an interrupted or killed run in --out from "
                   "its last checkpoint")
    p.add_argument("--overwrite", action="store_true", help="replace the run in --out (finished, failed or "
                   "killed): its files are removed first, other files there stay")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="a training setting by its field name, the same as its option below: --set n_epochs=5 "
                        "is --n-epochs 5 (VALUE is read as JSON where it parses); repeatable")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_model_options(p.add_argument_group("training settings (fcca_mj.rl.train.TrainConfig)"), TrainConfig,
                      TRAIN_FIELDS)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("imitate", help="behaviour cloning (DAgger) of a classic controller: a warm start for train")
    p.add_argument("--controller", default="orca-f", choices=["orca-f", "apf", "scripted"])
    p.add_argument("--margin", type=float, default=0.1, help="ORCA-F safety margin [m]")
    add_model_options(p, TrainConfig, IMITATE_FIELDS)
    p.add_argument("--rounds", type=int, default=6, help="DAgger rounds (round 0: the teacher drives)")
    p.add_argument("--steps-per-round", type=int, default=1500, help="team steps per env slot and round")
    p.add_argument("--epochs", type=int, default=10, help="passes over the data after each round")
    p.add_argument("--out", default=None, help="output directory (default: runs/bc_<controller>_<scenario>_s<seed>)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="any other training setting by its field name, as `fcca-mj train --help` lists them, "
                        "e.g. --set hidden=64; repeatable")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_imitate)

    p = sub.add_parser("tune", help="the LLM reward-design loop (Algorithms 1 and 2), K candidates per iteration",
                       epilog=f"exit status: 0 done; 2 bad input or a run that cannot go on; {EXIT_WAITING} waiting "
                              "(--designer manual): the requests are written out as prompt.md, save each reply "
                              "beside it as response.md and continue with --resume (docs/tuning.md)")
    add_model_options(p, TuneConfig, TUNE_FIELDS)
    p.add_argument("--train", action="append", default=None, metavar="KEY=VALUE",
                   help="a training override by its field name, as `fcca-mj train --help` lists them (all but "
                        "the ones the loop sets), e.g. --train n_envs=4; repeatable")
    p.add_argument("--warm-train", action="append", default=None, metavar="KEY=VALUE",
                   help="an override for the iterations that warm-start from the last chosen version, over --train, "
                        "e.g. --warm-train learning_rate=1e-4; repeatable")
    p.add_argument("--target", action="append", default=None, metavar="METRIC=LEVEL",
                   help="the level at which the designer's prompt calls a metric's requirement met, over the "
                        f"defaults ({', '.join(f'{k}={v:g}' for k, v in DEFAULT_TARGETS.items())}), e.g. "
                        "--target formation_error=0.05; repeatable")
    p.add_argument("--no-targets", action="store_true", help="state no target levels in the designer's prompt")
    p.add_argument("--root", default=None, help="where <run>/ is written (default: $FCCA_REWARDS_DIR or runs/tune)")
    p.add_argument("--resume", default=None, metavar="RUN_DIR", help="continue a stopped run where it stopped "
                   "(e.g. runs/tune/<run>)")
    p.set_defaults(func=cmd_tune)

    p = sub.add_parser("report", help="Table I (report.md) and plots of a tuning run")
    p.add_argument("run_dir", help="a tuning run directory, e.g. runs/tune/<run> or rewards/scripted_demo")
    p.add_argument("--baseline", default=None, help="a training run of the human reward (runs/...) to compare")
    p.add_argument("--out", default=None, help="output directory (default: <run_dir>/report, or "
                   "runs/report/<run> for a run shipped with the package)")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("compare", help="several eval JSONs into the paper's Table II (markdown, JSON, bar chart)")
    p.add_argument("reports", nargs="*", help="eval JSON files from `fcca-mj eval` / `rollout`, a row each")
    p.add_argument("--method", nargs="+", action="append", metavar=("NAME", "JSON"),
                   help="one row for several training runs of a method (e.g. one per training seed), "
                   "their mean ± std: --method human s0.json s1.json s2.json (repeatable; after the single rows)")
    p.add_argument("--out", default=str(Path("runs") / "comparison"),
                   help="output prefix: <out>.md, <out>.json, <out>.png (default: runs/comparison)")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("scenario", help="inspect scenarios")
    ssub = p.add_subparsers(dest="scenario_command", required=True)
    s = ssub.add_parser("show", help="print a scenario's config and draw the layout of one evaluation episode")
    s.add_argument("name")
    s.add_argument("--seed", type=int, default=0, help=SEED_HELP)
    s.add_argument("--episode", type=int, default=0, help="episode index within that seed (eval runs 0..N-1)")
    s.add_argument("--out", default=None, help="drawing of the layout (.png, .pdf, .svg, ...)")
    s.set_defaults(func=cmd_scenario_show)

    p = sub.add_parser("render", help="headless MP4 (H.264) and/or trajectory plot of one episode")
    p.add_argument("--policy", default=None, help="policy.zip, a run directory or an exported .onnx")
    p.add_argument("--controller", default=None, choices=["scripted", "orca-f", "apf"])
    p.add_argument("--margin", type=float, default=None, help="ORCA-F safety margin [m]")
    p.add_argument("--scenario", default="complex", help="open | simple | complex | dense | a .toml/.yaml file")
    p.add_argument("--tier", default="planar", choices=["planar", "wheeled"], help=TIER_HELP)
    p.add_argument("--seed", type=int, default=0, help=SEED_HELP)
    p.add_argument("--episode", type=int, default=0, help="episode index within that seed (eval runs 0..N-1)")
    p.add_argument("--out", default=None, help="video file (.mp4, H.264)")
    p.add_argument("--trajectory", default=None, help="trajectory plot (.png), formation drawn every second")
    p.add_argument("--camera", default="top", choices=["top", "perspective", "follow"])
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--fps", type=float, default=10.0,
                   help="playback rate; one frame per 0.1 s decision (10 = real time)")
    p.add_argument("--max-steps", type=int, default=None, help="stop after this many decisions")
    p.add_argument("--quality", default="auto", choices=["auto", "full", "fast"],
                   help="full: 4x MSAA + floor reflection; fast: neither; auto: fast on a software rasterizer")
    p.add_argument("--perturb", nargs="*", default=None, metavar="KEY=VALUE", help="as for sim2sim")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("sim2sim", help="pre-deployment gate: planar vs deployment profiles; exit 0 pass, 1 fail, "
                                       "3 undecided")
    p.add_argument("--policy", required=True, help="policy.zip, a run directory or an exported .onnx")
    p.add_argument("--scenario", default=None, help="default: the policy's training scenario, else complex")
    p.add_argument("--episodes", type=int, default=100,
                   help="paired episodes per run (about 100 are needed to decide a 5-point limit)")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed")
    p.add_argument("--json", dest="json_out", default=None, help="write the sim2sim report here")
    p.add_argument("--perturb", nargs="*", default=None, metavar="KEY=VALUE",
                   help="pos_noise=M diff_velocity=1 velocity_filter=A latency=D mass_scale=S friction_scale=S "
                        "max_speed=V time_limit=T noise_seed=N (the wheeled profile)")
    p.add_argument("--profiles", nargs="+", default=None, metavar="NAME",
                   help="wheeled arrival_stop index_goals large_obstacles obstacles_stop instant_velocity "
                        "(default: all)")
    p.add_argument("--max-success-drop", type=float, default=0.05, help="gate: success drop (rate units)")
    p.add_argument("--max-formation-rise", type=float, default=0.25, help="gate: relative formation-error rise")
    p.add_argument("--min-success", type=float, default=None, help="gate: absolute floor on each profile's success")
    p.add_argument("--n-envs", type=int, default=16)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_sim2sim)

    p = sub.add_parser("export", help="export the actor to ONNX, check parity with torch, time it")
    p.add_argument("--policy", required=True, help="policy.zip or a run directory")
    p.add_argument("--out", required=True, help="the .onnx file")
    p.add_argument("--scenario", default=None, help="scenario parameters for the metadata (default: the run's)")
    p.add_argument("--opset", type=int, default=17)
    p.add_argument("--json", dest="json_out", default=None, help="write the export report here")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("deploy", help="run an exported actor on robots: JSON-line positions in, velocity commands out")
    from fcca_mj.deploy.runner import add_arguments

    add_arguments(p)
    p.set_defaults(func=cmd_deploy)
    return parser


# exceptions that mean bad input, by module; looked up only in modules already imported (one that was
# never imported raised nothing), so that `--help` and light commands do not import them (TrainError lives
# in fcca_mj.config, which the parser imports anyway)
USER_ERRORS = {"fcca_mj.task.scenario": "ScenarioError", "fcca_mj.design.reward_api": "RewardRejected"}


def _user_errors() -> tuple[type[BaseException], ...]:
    loaded = [getattr(sys.modules[m], name) for m, name in USER_ERRORS.items() if m in sys.modules]
    return (CLIError, FileNotFoundError, TrainError, *loaded)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except Exception as err:
        if not isinstance(err, _user_errors()):
            raise
        print(f"fcca-mj {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        hint = " (a training run checkpointed: continue it with --resume)" if args.command == "train" else ""
        print(f"fcca-mj {args.command}: interrupted{hint}", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
