"""`fcca-mj`: one sub-command per job. Run `fcca-mj <command> --help` for the options."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from fcca_mj import REWARDS


class CLIError(Exception):
    """A user error: printed as one message, exit code 2."""


def _scenario(name: str):
    from fcca_mj.scenario import load_scenario

    return load_scenario(name)


def _add_common(p: argparse.ArgumentParser, episodes: int = 20) -> None:
    p.add_argument("--scenario", default="complex", help="open | simple | complex | dense | a .toml/.yaml file")
    p.add_argument("--tier", default="planar", choices=["planar", "wheeled"])
    p.add_argument("--episodes", type=int, default=episodes, help="episodes per seed")
    p.add_argument("--json", dest="json_out", default=None, help="write the metrics JSON here")
    p.add_argument("--n-envs", type=int, default=16, help="environments stepped together")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _positive(name: str, value: int) -> None:
    if value <= 0:
        raise CLIError(f"--{name} must be a positive integer, got {value}")


# -- rollout / eval -------------------------------------------------------------------------------------
def cmd_rollout(args) -> int:
    from fcca_mj.baselines import make_controller
    from fcca_mj.evaluate import controller_actor, evaluate, format_table

    _positive("episodes", args.episodes)
    cfg = _scenario(args.scenario)
    ctl = make_controller(args.controller)
    seeds = args.seeds if args.seeds is not None else [args.seed]
    report = evaluate(cfg, args.tier, controller_actor(ctl), ctl.name, seeds, args.episodes, n_envs=args.n_envs,
                      progress=not args.quiet, out=args.json_out)
    print(format_table(report))
    return 0


def cmd_eval(args) -> int:
    from fcca_mj.baselines import make_controller
    from fcca_mj.evaluate import controller_actor, evaluate, format_table, policy_actor

    _positive("episodes", args.episodes)
    cfg = _scenario(args.scenario)
    if (args.policy is None) == (args.controller is None):
        raise CLIError("give exactly one of --policy PATH or --controller NAME")
    if args.policy is not None:
        from fcca_mj.train import load_policy

        actor, name = policy_actor(load_policy(args.policy)), f"ppo:{Path(args.policy).parent.name or args.policy}"
    else:
        kwargs = {"safety_margin": args.margin} if args.margin is not None else {}
        ctl = make_controller(args.controller, **kwargs)
        actor, name = controller_actor(ctl), getattr(ctl, "label", ctl.name)
    report = evaluate(cfg, args.tier, actor, name, args.seeds, args.episodes, n_envs=args.n_envs,
                      progress=not args.quiet, out=args.json_out)
    print(format_table(report))
    return 0


# -- train --------------------------------------------------------------------------------------------
def _parse_sets(items: list[str] | None) -> dict:
    """--set KEY=VALUE pairs; VALUE is read as JSON where it parses (numbers, true/false), else as a string."""
    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise CLIError(f"--set {item!r}: expected KEY=VALUE, e.g. --set n_epochs=5")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def cmd_train(args) -> int:
    from fcca_mj.train import make_config, train

    kwargs = {k: v for k, v in dict(reward=args.reward, scenario=args.scenario, tier=args.tier,
                                     total_steps=args.total_steps, seed=args.seed, n_envs=args.n_envs,
                                     init_from=args.init_from, encoder=args.encoder).items() if v is not None}
    if args.total_steps is not None:
        _positive("total-steps", args.total_steps)
    kwargs.update(_parse_sets(args.set))
    reward = Path(kwargs.get("reward", REWARDS / "human"))
    if not (reward / "reward.py").exists() and not (reward.suffix == ".py" and reward.exists()):
        raise CLIError(f"--reward {reward}: no reward.py there; give a directory holding reward.py "
                       f"(e.g. rewards/human) or a .py file")
    _scenario(kwargs.get("scenario", "complex"))
    cfg = make_config(**kwargs)
    out = Path(args.out) if args.out else Path("runs") / f"{Path(cfg.reward).name}_{cfg.scenario}_s{cfg.seed}"
    status = train(cfg, out, resume=args.resume, progress=not args.quiet)
    print(json.dumps(status, indent=2))
    if status["state"] != "finished":
        print(f"training failed: {status.get('error')}", file=sys.stderr)
        return 1
    print(f"run written to {out}")
    return 0


# -- scenario -----------------------------------------------------------------------------------------
def cmd_scenario_show(args) -> int:
    from fcca_mj.plots import plot_layout

    cfg = _scenario(args.name)
    ep = cfg.sample(args.seed)
    print(cfg.model_dump_json(indent=2))
    if args.out:
        plot_layout(cfg, ep, args.out)
        print(f"layout written to {args.out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fcca-mj", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("rollout", help="run a classic controller and write the metrics JSON")
    _add_common(p)
    p.add_argument("--controller", default="scripted", choices=["scripted", "orca-f", "apf"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seeds", type=int, nargs="+", default=None, help="several evaluation seeds")
    p.set_defaults(func=cmd_rollout)

    p = sub.add_parser("eval", help="evaluate a trained policy or a controller with the paper's protocol")
    _add_common(p, episodes=300)
    p.add_argument("--policy", default=None, help="policy.zip or a run directory")
    p.add_argument("--controller", default=None, choices=["scripted", "orca-f", "apf"])
    p.add_argument("--margin", type=float, default=None, help="ORCA-F safety margin [m]")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser("train", help="train the shared PPO policy on a reward file")
    p.add_argument("--reward", default=None, help="reward directory or reward.py (default: rewards/human)")
    p.add_argument("--scenario", default=None, help="default: complex")
    p.add_argument("--tier", default=None, choices=["planar", "wheeled"])
    p.add_argument("--total-steps", type=int, default=None, help="environment-step budget (hard bound)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--n-envs", type=int, default=None)
    p.add_argument("--encoder", default=None, choices=["lstm", "deepset", "mlp"])
    p.add_argument("--out", default=None, help="run directory (default: runs/<reward>_<scenario>_s<seed>)")
    p.add_argument("--init-from", default=None, help="warm-start from this run or policy.zip")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run in --out")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="any other training setting (see fcca_mj.train.TrainConfig), e.g. --set n_epochs=5")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("scenario", help="inspect scenarios")
    ssub = p.add_subparsers(dest="scenario_command", required=True)
    s = ssub.add_parser("show", help="print a scenario's config and draw one sampled layout")
    s.add_argument("name")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--out", default=None, help="PNG of the layout")
    s.set_defaults(func=cmd_scenario_show)
    return parser


def main(argv: list[str] | None = None) -> int:
    from fcca_mj.scenario import ScenarioError
    from fcca_mj.train import TrainError

    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (CLIError, ScenarioError, TrainError) as err:
        print(f"fcca-mj {args.command}: error: {err}", file=sys.stderr)
        return 2
    except FileNotFoundError as err:
        print(f"fcca-mj {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
