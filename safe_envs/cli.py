"""The ``safe-envs`` command: train, evaluate, render, compare, benchmark, reproduce, soak,
sweep, baselines.

Every subcommand has ``--help``. Bad input (an unknown env, algorithm, filter or option)
ends with one line naming the problem and the valid choices, and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any, NoReturn

from .agents.envs import FILTERS, check_env_id, env_ids, env_name
from .agents.extras import MissingExtra
from .agents.hyperparams import ALGORITHMS, VEC_ENVS

if TYPE_CHECKING:
    from .agents.policies import PolicySource

EPILOG = "envs: " + ", ".join(env_ids())


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage block): ``safe-envs train: error: ...``."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _env_id(text: str) -> str:
    try:
        return check_env_id(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _json_object(text: str) -> dict[str, Any]:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as error:
        raise argparse.ArgumentTypeError(f"not JSON ({error.msg}): {text!r}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(
            f"expected a JSON object like '{{\"n\": 8}}', got {text!r}"
        )
    return value


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a seed >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a seed >= 0, got {text!r}")
    return value


def _output_file(text: str) -> Path:
    """A file to write: not a directory, its parent not a file."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a directory; give a file name")
    if any(parent.exists() and not parent.is_dir() for parent in path.parents):
        raise argparse.ArgumentTypeError(f"cannot write {text!r}: a parent is a file")
    return path


def _output_dir(text: str) -> Path:
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a file; give a directory")
    return path


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def _add_training_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--hyperparams", type=Path, default=None, help="TOML file (default: the packaged one)"
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a hyperparameter, e.g. --set learning_rate=1e-3 --set n_envs=2",
    )
    p.add_argument(
        "--n-envs",
        type=_positive,
        default=None,
        metavar="N",
        help="env copies (default: the TOML's n_envs; changes the data, so the result)",
    )
    p.add_argument(
        "--vec",
        choices=VEC_ENVS,
        default=None,
        help="where the copies run: subproc (worker processes, one per core, at most one "
        "per copy), dummy (this process), auto (subproc if that gives > 1 worker; default); "
        "the result does not depend on it",
    )
    p.add_argument(
        "--her",
        action="store_true",
        help="SAC / TD3 with hindsight experience replay on goal-conditioned observations "
        "(envs with the goal interface)",
    )


def _add_env_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--env-kwargs",
        type=_json_object,
        default=None,
        metavar="JSON",
        help="""keyword arguments of the env, e.g. '{"hand": false}'""",
    )
    p.add_argument(
        "--filter-kwargs",
        type=_json_object,
        default=None,
        metavar="JSON",
        help="""filter parameters, e.g. '{"gamma": -10}'; for multi-agent envs also
        '{"sharing": "centralized"}'""",
    )


def _add_policy_source(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "policy",
        metavar="RUN_OR_POLICY",
        help="a run directory (from `safe-envs train`), an SB3 model .zip (with --env and "
        "--algo), nominal / random / zero (with --env), or pretrained:<env> (the packaged "
        "policy trained with --filter)",
    )
    p.add_argument("--env", type=_env_id, default=None, help="the env (default: the run's)")
    p.add_argument("--algo", choices=ALGORITHMS, default=None, help="algorithm of a model .zip")
    p.add_argument(
        "--filter",
        choices=FILTERS,
        default=None,
        help="filter at deployment (default: the one the run was trained with; none for "
        "named policies)",
    )
    p.add_argument("--seed", type=_seed, default=0, help="seed of the first episode (then +1, ...)")
    p.add_argument("--stochastic", action="store_true", help="sample actions, not the mean")
    _add_env_options(p)


def build_parser() -> Parser:
    parser = Parser(
        prog="safe-envs",
        description="Safe RL workflow for the safe_envs environments and safety filters.",
        epilog=EPILOG,
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)

    p = sub.add_parser("train", help="train an SB3 agent (filter in the loop)", epilog=EPILOG)
    p.add_argument("env", type=_env_id, metavar="ENV", help="env id, e.g. safe_envs/SafeReach-v0")
    p.add_argument("--algo", choices=ALGORITHMS, default="ppo")
    p.add_argument("--filter", choices=FILTERS, default="invariance", help="filter while training")
    p.add_argument(
        "--timesteps",
        type=_positive,
        default=None,
        help="default: the env's budget, total_timesteps in the TOML",
    )
    p.add_argument("--seed", type=_seed, default=0)
    p.add_argument(
        "--run-dir", type=_output_dir, default=None, help="default runs/<env>-<algo>-..."
    )
    p.add_argument("--overwrite", action="store_true", help="replace a run in --run-dir")
    _add_training_options(p)
    p.add_argument("--checkpoint-every", type=_positive, default=None, metavar="STEPS")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_env_options(p)

    p = sub.add_parser("evaluate", help="evaluate a run or policy", epilog=EPILOG)
    _add_policy_source(p)
    p.add_argument("--episodes", type=_positive, default=10)
    p.add_argument(
        "--out",
        type=_output_file,
        default=None,
        help="JSON file (default RUN/evaluation_<filter>.json or ./evaluation.json)",
    )

    p = sub.add_parser("render", help="record a video of a run or policy", epilog=EPILOG)
    _add_policy_source(p)
    p.add_argument("--out", type=_output_file, default=Path("video.mp4"), help=".mp4 or .gif")
    p.add_argument("--episodes", type=_positive, default=1)
    p.add_argument("--max-steps", type=_positive, default=None)

    p = sub.add_parser(
        "compare", help="train and evaluate with each filter, write a report", epilog=EPILOG
    )
    p.add_argument("env", type=_env_id, metavar="ENV")
    p.add_argument("--algo", choices=ALGORITHMS, default="ppo")
    p.add_argument("--filters", nargs="+", choices=FILTERS, default=list(FILTERS))
    p.add_argument("--timesteps", type=_positive, default=20_000)
    p.add_argument("--seed", type=_seed, default=0)
    p.add_argument("--episodes", type=_positive, default=10)
    p.add_argument("--out", type=_output_dir, default=None, help="default reports/<env>")
    p.add_argument("--workers", type=_positive, default=None)
    p.add_argument("--no-nominal", action="store_true", help="leave the nominal controller out")
    p.add_argument("--no-video", action="store_true")
    _add_training_options(p)
    _add_env_options(p)

    from .experiments.catalog import BENCHMARKS, REPRODUCTIONS

    p = sub.add_parser("benchmark", help="run the benchmark scripts and print their tables")
    p.add_argument(
        "names", nargs="*", metavar="NAME", help="of " + ", ".join(BENCHMARKS) + " (default: all)"
    )
    p.add_argument("--quick", action="store_true", help="small budgets (a smoke run)")
    p.add_argument(
        "--report",
        metavar="MD",
        help="also write their output to MD (docs/benchmark-history.md) and its JSON beside it, "
        "keeping the sections of benchmarks not run (default: print only)",
    )

    p = sub.add_parser(
        "reproduce",
        help="a thesis reproduction (table and figure)",
        description="\n".join(f"{k}: {v.summary}" for k, v in REPRODUCTIONS.items()),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "name",
        choices=list(REPRODUCTIONS),
        metavar="NAME",
        help="one of " + ", ".join(REPRODUCTIONS),
    )
    p.add_argument("--quick", action="store_true", help="a short smoke run")
    p.add_argument("args", nargs=argparse.REMAINDER, help="options of the reproduction (--help)")

    p = sub.add_parser(
        "soak",
        help="adversarial soak of every env x filter x hostile policy (--help for options)",
        add_help=False,
    )
    p.add_argument("args", nargs=argparse.REMAINDER, help="options of the soak")

    p = sub.add_parser(
        "sweep",
        help="many seeds / configs of train+evaluate on Ray, aggregated",
        epilog=EPILOG,
    )
    p.add_argument("env", type=_env_id, metavar="ENV")
    p.add_argument(
        "--policy",
        default=None,
        metavar="RUN_OR_POLICY",
        help="evaluate this run or policy (nominal, random, zero) instead of training",
    )
    p.add_argument("--algo", choices=ALGORITHMS, nargs="+", default=["ppo"])
    p.add_argument("--filters", nargs="+", choices=FILTERS, default=["none", "invariance"])
    p.add_argument("--seeds", type=_seed, nargs="+", default=[0, 1, 2])
    p.add_argument("--timesteps", type=_positive, default=20_000)
    p.add_argument("--episodes", type=_positive, default=10)
    p.add_argument("--out", type=_output_dir, default=None, help="default sweeps/<env>")
    p.add_argument("--address", default=None, help="Ray cluster to join (default: a local one)")
    p.add_argument("--num-cpus", type=_positive, default=None, help="CPUs of the local Ray")
    _add_training_options(p)
    _add_env_options(p)

    p = sub.add_parser(
        "pretrained",
        help="list the packaged pretrained policies (--evaluate: run their evaluations again)",
        epilog=EPILOG,
    )
    p.add_argument(
        "--evaluate",
        action="store_true",
        help="run each one's recorded evaluation with this code and record it in its "
        "provenance (after a change that moves rounding in a filter or an env)",
    )

    p = sub.add_parser(
        "baselines",
        help="the baseline table: every env x learner x filter x seed, trained and evaluated",
        epilog=EPILOG,
    )
    p.add_argument("--envs", type=_env_id, nargs="+", default=None, help="default: all five")
    p.add_argument(
        "--algo",
        choices=ALGORITHMS,
        nargs="+",
        default=None,
        help="default: ppo sac ppo_lagrangian (SAC with HER where it applies)",
    )
    p.add_argument(
        "--filters", nargs="+", choices=FILTERS, default=None, help="default: none invariance cbf"
    )
    p.add_argument("--seeds", type=_seed, nargs="+", default=None, help="default: 0 1 2")
    p.add_argument(
        "--timesteps",
        type=_positive,
        default=None,
        help="per run (default: each env's budget from the TOMLs)",
    )
    p.add_argument("--episodes", type=_positive, default=None, help="default: 20")
    p.add_argument(
        "--quickstart",
        action="store_true",
        help="the README's quickstart: PPO on SafeReach-v0 without a filter and with "
        "invariance control side by side, seed 0, 300k steps each (--timesteps, --episodes, "
        "--seeds change it); default --out reports/quickstart",
    )
    p.add_argument(
        "--readme",
        type=Path,
        default=None,
        metavar="README",
        help="with --quickstart: train both runs afresh, write their table into README "
        "(between the quickstart markers) and the results, with the command's wall time, to "
        "docs/quickstart.json beside it",
    )
    p.add_argument("--no-her", action="store_true", help="plain SAC on every env")
    p.add_argument("--out", type=_output_dir, default=None, help="default: baselines")
    p.add_argument("--ray", action="store_true", help="run the tasks on a local Ray instance")
    p.add_argument("--address", default=None, help="Ray cluster to join (implies --ray)")
    p.add_argument("--num-cpus", type=_positive, default=None, help="CPUs of the local Ray")
    p.add_argument(
        "--parallel",
        type=_positive,
        default=None,
        metavar="N",
        help="train N tasks at a time here, one process each (default: one per usable core); "
        "the results do not change",
    )
    p.add_argument(
        "--fresh",
        action="store_true",
        help="train every task again (default: reuse the results OUT already holds at the "
        "same budget, hyperparameters and task definition)",
    )
    p.add_argument(
        "--no-train",
        action="store_true",
        help="train nothing: the table (and --report, --export-pretrained) of what OUT holds",
    )
    p.add_argument(
        "--report",
        type=Path,
        default=None,
        metavar="MD",
        help="also publish the table: MD (docs/baselines.md), its record MD.json and the "
        "learning curves in img/ beside it",
    )
    p.add_argument(
        "--export-pretrained",
        type=_output_dir,
        default=None,
        metavar="DIR",
        help="copy the best policy per env and filter to DIR/<env>/<filter>/ (the package's "
        "own: safe_envs/agents/pretrained)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["soak"]:  # its options are the soak's own (argparse.REMAINDER cannot
        return _soak(argparse.Namespace(args=argv[1:]))  # take a leading option)
    parser = build_parser()
    args = parser.parse_args(argv)
    handler = COMMANDS[args.command]
    try:
        return int(handler(args) or 0)
    except (ValueError, MissingExtra, OSError) as error:  # found past argparse (a run dir ...)
        print(f"safe-envs {args.command}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"safe-envs {args.command}: interrupted", file=sys.stderr)
        return 130


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    """``--set`` assignments, then ``--n-envs``, ``--vec`` and ``--her``."""
    from .agents.hyperparams import parse_assignments

    out = parse_assignments(args.set)
    if args.n_envs is not None:
        out["n_envs"] = args.n_envs
    if args.vec is not None:
        out["vec_env"] = args.vec
    if args.her:
        out["her"] = True
    return out


def _train(args: argparse.Namespace) -> int:
    from .agents.hyperparams import load_hyperparams
    from .agents.training import TrainConfig, train

    hyperparams = load_hyperparams(
        args.algo, args.env, args.hyperparams, _overrides(args), filter=args.filter
    )
    config = TrainConfig(
        args.env,
        args.algo,
        args.filter,
        args.timesteps,
        args.seed,
        env_kwargs=args.env_kwargs or {},
        filter_kwargs=args.filter_kwargs or {},
        hyperparams=hyperparams,
        checkpoint_every=args.checkpoint_every or 0,
    )
    # `kill` (SIGTERM) stops like Ctrl-C: what was learned is saved.
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        result = train(
            config, args.run_dir, progress_bar=not args.no_progress, overwrite=args.overwrite
        )
    finally:
        signal.signal(signal.SIGTERM, previous)
    print(
        f"{result.status}: {result.timesteps} timesteps, {result.episodes} episodes, "
        f"{result.cost} violations while training, {result.wall_time:.0f} s"
    )
    print(f"run directory: {result.run_dir}")
    return 0 if result.status == "complete" else 130


def _raise_interrupt(signum: int, frame: FrameType | None) -> NoReturn:
    raise KeyboardInterrupt


def _source(args: argparse.Namespace) -> PolicySource:
    from .agents.policies import load_policy

    return load_policy(args.policy, env_id=args.env, algo=args.algo, filter_name=args.filter)


def _evaluate(args: argparse.Namespace) -> int:
    from .agents.evaluation import evaluate
    from .agents.tables import markdown_table

    source = _source(args)
    evaluation = evaluate(
        source,
        args.filter,
        args.episodes,
        args.seed,
        env_kwargs=args.env_kwargs,
        filter_kwargs=args.filter_kwargs,
        deterministic=not args.stochastic,
    )
    out = args.out
    if out is None:
        name = f"evaluation_{evaluation.filter}.json"
        out = source.run_dir / name if source.run_dir is not None else Path("evaluation.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(evaluation.as_dict(), indent=2) + "\n")
    print(markdown_table([evaluation.summary()]))
    print(f"written: {out}")
    return 0


def _render(args: argparse.Namespace) -> int:
    from .agents.video import check_video_path, record_video

    check_video_path(args.out)
    info = record_video(
        _source(args),
        args.out,
        args.filter,
        args.episodes,
        args.seed,
        env_kwargs=args.env_kwargs,
        filter_kwargs=args.filter_kwargs,
        max_steps=args.max_steps,
        deterministic=not args.stochastic,
    )
    print(f"written: {info['path']} ({info['frames']} frames at {info['fps']} fps)")
    return 0


def _compare(args: argparse.Namespace) -> int:
    from .agents.compare import compare
    from .agents.hyperparams import load_hyperparams

    out = args.out or Path("reports") / env_name(args.env)
    hyperparams = {
        f: load_hyperparams(args.algo, args.env, args.hyperparams, _overrides(args), filter=f)
        for f in args.filters
    }
    compare(
        args.env,
        out,
        algo=args.algo,
        filters=args.filters,
        timesteps=args.timesteps,
        seed=args.seed,
        episodes=args.episodes,
        nominal=not args.no_nominal,
        video=not args.no_video,
        workers=args.workers,
        env_kwargs=args.env_kwargs,
        filter_kwargs=args.filter_kwargs,
        filter_hyperparams=hyperparams,
    )
    return 0


def _benchmark(args: argparse.Namespace) -> int:
    from .experiments.catalog import BENCHMARKS, run

    unknown = [n for n in args.names if n not in BENCHMARKS]
    if unknown:
        raise ValueError(f"unknown benchmark {unknown[0]!r}; choose from {', '.join(BENCHMARKS)}")
    if args.report:
        from .benchmarks.report import write_report

        return write_report(args.report, args.names or list(BENCHMARKS), args.quick)
    status = 0
    for name in args.names or list(BENCHMARKS):
        entry = BENCHMARKS[name]
        print(f"## benchmark {name}: {entry.summary}\n", flush=True)
        with _program_name(f"safe-envs benchmark {name}"):
            status |= run(entry, list(entry.quick) if args.quick else [])
        print(flush=True)
    return status


def _reproduce(args: argparse.Namespace) -> int:
    from .experiments.catalog import REPRODUCTIONS, run

    entry = REPRODUCTIONS[args.name]
    extra = list(args.args)
    if extra[:1] == ["--"]:
        extra = extra[1:]
    quick = args.quick or "--quick" in extra  # also when given after NAME
    if "--quick" in extra and "--quick" not in entry.quick:
        extra.remove("--quick")
    with _program_name(f"safe-envs reproduce {args.name}"):
        return run(entry, [*(entry.quick if quick else ()), *extra])


@contextmanager
def _program_name(name: str) -> Iterator[None]:
    """The name argparse shows in the usage line of a reproduction's or benchmark's own
    options (it reads sys.argv[0])."""
    saved = sys.argv[0] if sys.argv else ""
    if sys.argv:
        sys.argv[0] = name
    try:
        yield
    finally:
        if sys.argv:
            sys.argv[0] = saved


def _sweep(args: argparse.Namespace) -> int:
    from .agents.sweep import SweepSpec, run_sweep

    spec = SweepSpec(
        env_id=args.env,
        algos=tuple(args.algo),
        filters=tuple(args.filters),
        seeds=tuple(args.seeds),
        timesteps=args.timesteps,
        episodes=args.episodes,
        policy=args.policy,
        overrides=_overrides(args),
        hyperparams_file=str(args.hyperparams) if args.hyperparams else None,
        env_kwargs=args.env_kwargs or {},
        filter_kwargs=args.filter_kwargs or {},
    )
    out = args.out or Path("sweeps") / env_name(args.env)
    run_sweep(spec, out, address=args.address, num_cpus=args.num_cpus)
    return 0


def _baselines(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from .agents import baselines, quickstart
    from .agents.vector import usable_cores

    if args.quickstart:
        chosen = [name for name in ("envs", "algo", "filters") if getattr(args, name)]
        if chosen:
            raise ValueError(
                f"--quickstart fixes its grid; drop --{', --'.join(chosen)} (or --quickstart)"
            )
        spec = quickstart.QUICKSTART
        out = args.out or Path("reports/quickstart")
    else:
        if args.readme is not None:
            raise ValueError("--readme writes the quickstart's table: it needs --quickstart")
        spec = baselines.BaselineSpec(
            envs=tuple(args.envs or baselines.ENVS),
            algos=tuple(args.algo or baselines.ALGOS),
            filters=tuple(args.filters or baselines.FILTERS),
            her=not args.no_her,
        )
        out = args.out or Path("baselines")
    changes: dict[str, Any] = {
        name: value
        for name, value in (
            ("seeds", tuple(args.seeds) if args.seeds else None),
            ("timesteps", args.timesteps),
            ("episodes", args.episodes),
        )
        if value is not None
    }
    if args.readme is not None and args.no_train:
        raise ValueError("--readme records a whole timed run of the quickstart; drop --no-train")
    if args.readme is not None and changes:
        raise ValueError(
            "--readme records the quickstart at its own settings; drop "
            + ", ".join(f"--{name}" for name in changes)
        )
    spec = replace(spec, **changes)
    # One training per core, each stepping its envs in its own process: on the measured
    # 2-core machine this beats one training with worker processes (docs/benchmark-history.md).
    parallel = args.parallel or usable_cores()
    started = time.perf_counter()
    data = baselines.run_baselines(
        spec,
        out,
        ray=args.ray,
        address=args.address,
        num_cpus=args.num_cpus,
        # The README's record is a whole timed run: nothing reused from earlier ones.
        fresh=args.fresh or args.readme is not None,
        parallel=parallel,
        train_missing=not args.no_train,
    )
    if args.quickstart:
        print(quickstart.render_quickstart(data["results"]))
        if args.readme is not None:
            record = quickstart.write_record(
                args.readme, data, out, wall_time=time.perf_counter() - started
            )
            print(f"written: {args.readme}, {record}")
    if args.report is not None:
        record = baselines.write_report(data, args.report)
        print(f"written: {args.report}, {record}")
    if args.export_pretrained is not None:
        for path in baselines.export_best(data, out, args.export_pretrained):
            print(f"pretrained: {path}")
    return 0


def _pretrained(args: argparse.Namespace) -> int:
    from .agents import pretrained

    if args.evaluate:
        pretrained.record_evaluations()
        return 0
    for name, filters in pretrained.available().items():
        for filter_name in filters:
            record = pretrained.provenance(pretrained.ROOT / name / filter_name)
            again = record.get("evaluated", {})
            print(
                f"{pretrained.PREFIX}{name} --filter {filter_name}: {record.get('learner')} "
                f"seed {record.get('seed')}, success {again.get('success_rate')} over "
                f"{again.get('episodes')} episodes (evaluated at {again.get('commit')})"
            )
    return 0


def _soak(args: argparse.Namespace) -> int:
    from .reliability.soak import main as soak_main

    with _program_name("safe-envs soak"):
        return soak_main(list(args.args))


COMMANDS = {
    "soak": _soak,
    "train": _train,
    "evaluate": _evaluate,
    "render": _render,
    "compare": _compare,
    "benchmark": _benchmark,
    "reproduce": _reproduce,
    "sweep": _sweep,
    "baselines": _baselines,
    "pretrained": _pretrained,
}

if __name__ == "__main__":
    raise SystemExit(main())
