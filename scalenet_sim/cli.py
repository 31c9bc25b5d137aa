"""The ``scalenet-sim`` command line. Thin: every sub-command calls importable functions."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from scalenet_sim.cliargs import add_dataclass_arguments, dataclass_kwargs, field_help

__all__ = ["main"]


def _demo(args: argparse.Namespace) -> int:
    from scalenet_sim.demo import run_demo

    run_demo(
        predictors=args.predictors.split(","),
        vehicles=args.vehicles,
        density=args.density,
        seed=args.seed,
        out=sys.stdout,
    )
    return 0


def _generate_data(args: argparse.Namespace) -> int:
    from scalenet_sim.data.generate import GenerationConfig, generate_dataset

    config = GenerationConfig(**dataclass_kwargs(GenerationConfig, args))
    manifest = generate_dataset(
        config, args.out, workers=args.workers, progress=not args.no_progress
    )
    for split, info in manifest["splits"].items():
        print(
            f"{split}: {info['rollouts']} rollouts ({info['congested_rollouts']} congested), "
            f"windows {info['windows']}"
        )
    print(f"manifest: {args.out}/manifest.json")
    return 0


def _train(args: argparse.Namespace) -> int:
    import json

    from scalenet_sim.training import TrainConfig, train

    config = TrainConfig(
        **dataclass_kwargs(TrainConfig, args),
        # the adapters of _add_train: one flag per phase, a repeatable flag
        epochs=(args.epochs, args.epochs2),
        lr=(args.lr, args.lr2),
        init_from=tuple(args.init_from) if args.init_from else None,
    )
    result = train(config, args.out, resume=args.resume, progress=not args.no_progress)
    print(json.dumps(result))
    return 0


def _evaluate_predictors(args: argparse.Namespace) -> int:
    from scalenet_sim.accuracy import accuracy_report, plot_accuracy, write_report

    report = accuracy_report(
        args.data,
        args.predictors.split(","),
        split=args.split,
        max_windows=args.max_windows,
        seed=args.seed,
    )
    write_report(report, args.out)
    if args.plot:
        plot_accuracy(report, args.plot)
    print("| predictor | RMSE 1 s | 2 s | 3 s | 4 s |")
    print("|---|---|---|---|---|")
    for name, values in report["results"].items():
        r = values["rmse"]
        print(f"| {name} | {r['1s']:.3f} | {r['2s']:.3f} | {r['3s']:.3f} | {r['4s']:.3f} |")
    return 0


def _import_ngsim(args: argparse.Namespace) -> int:
    from scalenet_sim.data.ngsim import import_ngsim

    written = import_ngsim(args.csv, args.out, args.split, segment=args.segment)
    print(f"wrote {len(written)} rollouts to {args.out}/rollouts/{args.split}/")
    return 0


def _train_agent(args: argparse.Namespace) -> int:
    from agents.rl import TrainAgentConfig, train_agent

    config = TrainAgentConfig(**dataclass_kwargs(TrainAgentConfig, args))
    path = train_agent(
        config,
        args.out,
        progress=not args.no_progress,
        vec_env=args.vec_env,
        resume=args.resume,
        snapshots=args.snapshots,
    )
    print(f"trained {config.algo} on {config.obs}: {path}{_run_summary(path)}")
    return 0


def _run_summary(path: object) -> str:
    """`` (N steps in S s, X steps/s, prediction P)`` from a finished run's recipe, or ``""``."""
    import json
    from pathlib import Path

    recipe_file = Path(path) / "config.json" if isinstance(path, str | Path) else None
    if recipe_file is None or not recipe_file.is_file():
        return ""
    recipe = json.loads(recipe_file.read_text())
    return (
        f" ({recipe.get('timesteps')} steps in {recipe.get('wall_s')} s, "
        f"{recipe.get('steps_per_s')} steps/s, prediction {recipe.get('prediction')}, "
        f"env {recipe.get('env_id')})"
    )


def _render(args: argparse.Namespace) -> int:
    from envs.video import record_clip, write_clip

    frames = record_clip(args.env, steps=args.steps, predictor=args.predictor, seed=args.seed)
    path = write_clip(frames, args.out, fps=args.fps)
    print(f"wrote {len(frames)} frames to {path}")
    return 0


def _sweep(args: argparse.Namespace) -> int:
    from pathlib import Path

    from scalenet_sim.evaluation import SweepConfig, run_sweep, summary_table
    from scalenet_sim.evaluation.config import normalize_env_id, sweep_path

    if args.quick and args.config:
        raise ValueError("give a CONFIG file or --quick, not both")
    if args.quick or args.config:
        config = SweepConfig.from_toml(sweep_path("quick" if args.quick else args.config))
    else:
        config = SweepConfig(name="cli")
    changes: dict = {}
    if args.env:
        ids = [normalize_env_id(e) for e in args.env.split(",") if e.strip()]
        changes["envs"] = {e: config.envs.get(e, {}) for e in ids}
    if args.agents:
        changes["agents"] = tuple(a for a in args.agents.split(",") if a.strip())
    if args.densities is not None:
        try:
            changes["densities"] = tuple(float(d) for d in args.densities.split(",") if d.strip())
        except ValueError:
            raise ValueError(
                "--densities takes comma-separated vehicles_density numbers; "
                f"got {args.densities!r}"
            ) from None
    for name in ("episodes", "seed"):
        if getattr(args, name) is not None:
            changes[name] = getattr(args, name)
    if args.video is not None:
        try:
            changes["videos"] = tuple(int(v) for v in args.video.split(",") if v.strip())
        except ValueError:
            raise ValueError(
                f"--video takes comma-separated episode indices (e.g. 0,3); got {args.video!r}"
            ) from None
    if changes:
        config = config.replace(**changes)
    out = Path(args.out or Path("runs") / "sweeps" / f"{config.name}-{config.config_hash[:8]}")
    print(f"sweep {config.name} (config {config.config_hash}) -> {out}", flush=True)
    try:
        results = run_sweep(
            config,
            out=out,
            workers=args.workers,
            backend=args.backend,
            address=args.address,
            progress=not args.no_progress,
            retry_failed=args.retry_failed,
        )
    except RuntimeError as error:
        print(f"scalenet-sim sweep: error: {error}", file=sys.stderr)
        return 1
    print(summary_table(results.summary))
    total = len(results.episodes)
    print(
        f"{results.ran} episodes run in {results.wall_s:.0f} s, {total} in the sweep, "
        f"{results.failed} failed"
    )
    print(f"results: {out}/report.md (tables, plots), {out}/episodes.csv, {out}/summary.csv")
    if results.failed:
        print(
            f"scalenet-sim sweep: {results.failed} episode(s) failed; their tracebacks are in the "
            f"error column of {out}/episodes.csv (rerun with --retry-failed to run them again)",
            file=sys.stderr,
        )
        return 1
    return 0


def _report(args: argparse.Namespace) -> int:
    from scalenet_sim.evaluation import summary_table, write_report
    from scalenet_sim.evaluation.report import read_summary

    written = write_report(args.dir)
    summary = read_summary(written["summary.csv"])
    # ``failed`` is repeated on every metric row of a group: count each group once.
    failed = sum({(r["env"], r["agent"], r["density"]): r["failed"] for r in summary}.values())
    print(summary_table(summary))
    print(f"wrote {', '.join(str(p) for p in written.values())}")
    if failed:
        print(f"scalenet-sim report: {failed} episode(s) failed", file=sys.stderr)
    return 1 if failed else 0


def _add_demo(commands: argparse._SubParsersAction) -> None:
    demo = commands.add_parser(
        "demo",
        help="record a real highway-env scene, build its graph, predict 4 s, score against truth",
        description=(
            "Simulates highway-v0 (10 Hz simulation, 2 Hz policy: one step = 0.5 s), records 3.5 s "
            "of every vehicle, builds the SCALE-Net graph, predicts the next 4 s with each "
            "predictor, simulates those 4 s and prints each predictor's error against them. A "
            "learned predictor without a shipped checkpoint runs with untrained weights and says "
            "so."
        ),
    )
    demo.add_argument(
        "--predictors",
        default="cv,scalenet",
        help="comma-separated predictor names or checkpoint paths (default: cv,scalenet)",
    )
    demo.add_argument("--vehicles", type=int, default=50, help="highway-env vehicles_count")
    demo.add_argument("--density", type=float, default=1.0, help="highway-env vehicles_density")
    demo.add_argument("--seed", type=int, default=0, help="reset seed")
    demo.set_defaults(handler=_demo)


def _add_generate_data(commands: argparse._SubParsersAction) -> None:
    from scalenet_sim.data.generate import GenerationConfig

    gen = commands.add_parser(
        "generate-data",
        help="simulate highway-env rollouts on the 0.5 s grid into a dataset directory",
        description=(
            "Simulates highway-env episodes in which every vehicle drives by IDM + MOBIL, with "
            "traffic drawn per episode, and records every vehicle on the 0.5 s grid. Resumable: "
            "rerun the same command to finish an interrupted run. The dataset options are the "
            "fields of scalenet_sim.data.generate.GenerationConfig."
        ),
    )
    gen.add_argument("--out", required=True, help="dataset directory")
    group = gen.add_argument_group("dataset (GenerationConfig)")
    add_dataclass_arguments(group, GenerationConfig, rename={"env_id": "--env"})
    gen.add_argument("--workers", type=int, default=1, help="parallel processes")
    gen.add_argument("--no-progress", action="store_true", help="no progress bar")
    gen.set_defaults(handler=_generate_data)


def _add_import_ngsim(commands: argparse._SubParsersAction) -> None:
    ng = commands.add_parser(
        "import-ngsim",
        help="convert NGSIM trajectory CSV files into a dataset split (metres, 0.5 s grid)",
    )
    ng.add_argument("csv", nargs="+", help="NGSIM trajectory CSV file(s)")
    ng.add_argument("--out", required=True, help="dataset directory")
    ng.add_argument("--split", required=True, choices=["train", "val", "test"])
    ng.add_argument("--segment", type=float, default=60.0, help="seconds per rollout")
    ng.set_defaults(handler=_import_ngsim)


def _add_train(commands: argparse._SubParsersAction) -> None:
    from scalenet_sim.models import MODEL_TYPES
    from scalenet_sim.training import TrainConfig

    tr = commands.add_parser(
        "train",
        help="train SCALE-Net, V-LSTM or CS-LSTM on a generated dataset",
        description=(
            "RMSE loss of eqs. 9-10, Adam in two phases with Keras-style time-based decay "
            "(lr_i = lr / (1 + decay * i)), validation each epoch, best and last checkpoints, "
            "CSV and TensorBoard logs. Several processes: torchrun --nproc_per_node=K -m "
            "scalenet_sim.cli train ... (gloo on the CPU, NCCL on GPUs). The run options are the "
            "fields of scalenet_sim.training.TrainConfig."
        ),
    )
    tr.add_argument("--out", required=True, help="output directory (must be empty unless --resume)")
    run = tr.add_argument_group("run (TrainConfig)")
    add_dataclass_arguments(
        run,
        TrainConfig,
        skip=("epochs", "lr", "init_from"),
        choices={"model": tuple(MODEL_TYPES)},
    )
    # Adapters: the flags users know give each phase of the tuple fields `epochs` and `lr` a flag
    # of its own, and `init_from` (a path or a tuple of paths) is a repeatable flag.
    epochs, lr = TrainConfig.epochs, TrainConfig.lr
    for flag, kind, default, text in (
        ("--epochs", int, epochs[0], "epochs of phase 1 (the paper: 100)"),
        ("--epochs2", int, epochs[1], "epochs of phase 2 (the paper: 50)"),
        ("--lr", float, lr[0], "initial learning rate of phase 1"),
        ("--lr2", float, lr[1], "initial learning rate of phase 2"),
    ):
        run.add_argument(flag, type=kind, default=default, help=f"{text} (default: {default})")
    run.add_argument(
        "--init-from",
        action="append",
        metavar="CHECKPOINT",
        help=f"{field_help(TrainConfig, 'init_from')} Repeat the flag for several; e.g. SCALE-Net "
        "from a trained V-LSTM.",
    )
    tr.add_argument("--resume", action="store_true", help="continue from OUT/state.pt")
    tr.add_argument("--no-progress", action="store_true", help="no progress bar")
    tr.set_defaults(handler=_train)


def _add_train_agent(commands: argparse._SubParsersAction) -> None:
    from agents.rl_config import TrainAgentConfig

    ta = commands.add_parser(
        "train-agent",
        help="train a Stable-Baselines3 agent at random traffic densities",
        description=(
            "PPO or DQN on --env-id (default scalenet_sim/highway-interactive-fast-v0; "
            "vehicles_count and vehicles_density drawn per episode), observing highway-env's "
            "kinematics, the SCALE-Net graph, or the graph with predicted trajectories (cv, "
            "scalenet, a checkpoint or oracle). The n-envs training envs predict in one batched "
            "pass in this process (--no-batched-prediction: each env for itself). Every "
            "eval-freq steps the policy plays the same seeded evaluation episodes: curve.csv "
            "(steps, mean return, collision rate, mean speed, wall time) and curve.png. Writes "
            "the final agent as policy.safetensors + config.json (loading never unpickles; the "
            "recipe records every SB3 argument, the env, the steps/s), the best evaluation the "
            "same way in best/, Monitor logs, TensorBoard logs and training_curve.png; "
            "checkpoint.zip + checkpoint.json (signed digests) at every evaluation for --resume, "
            "which loads only checkpoints this user's own training signed. The run options are "
            "the fields of agents.rl.TrainAgentConfig."
        ),
    )
    ta.add_argument("--out", required=True, help="output directory")
    run = ta.add_argument_group("run (TrainAgentConfig)")
    add_dataclass_arguments(run, TrainAgentConfig, rename={"total_timesteps": "--timesteps"})
    ta.add_argument("--vec-env", default="subproc", choices=["subproc", "dummy"])
    ta.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.zip")
    ta.add_argument("--no-progress", action="store_true", help="no progress bar")
    ta.add_argument(
        "--snapshots",
        action="store_true",
        help="keep every evaluation's model as an agent in OUT/snapshots/<steps>/ (for model "
        "selection on validation episodes: benchmarks/rl_validate.py)",
    )
    ta.set_defaults(handler=_train_agent)


def _add_render(commands: argparse._SubParsersAction) -> None:
    rd = commands.add_parser(
        "render", help="write a short clip of a registered env with the predictions drawn"
    )
    rd.add_argument("--env", default="highway-v0", help="id, with or without scalenet_sim/")
    rd.add_argument("--out", required=True, help="FILE.gif or FILE.mp4 (never overwritten)")
    rd.add_argument("--predictor", default="cv", help="predictor name, checkpoint or oracle")
    rd.add_argument("--steps", type=int, default=30)
    rd.add_argument("--seed", type=int, default=0)
    rd.add_argument("--fps", type=int, default=4)
    rd.set_defaults(handler=_render)


def _add_evaluate_predictors(commands: argparse._SubParsersAction) -> None:
    ev = commands.add_parser(
        "evaluate-predictors",
        help="RMSE at 1-4 s, per scene size and per manoeuvre on a dataset split",
    )
    ev.add_argument("--data", required=True, help="dataset directory")
    ev.add_argument(
        "--predictors",
        default="cv,vlstm,cslstm,scalenet",
        help="comma-separated names or checkpoint directories",
    )
    ev.add_argument(
        "--split",
        default="test",
        choices=["train", "val", "test", "all"],
        help="'all' for a dataset held out as a whole (e.g. the congested one)",
    )
    ev.add_argument("--max-windows", type=int, help="a seeded random subset of the windows")
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument("--out", required=True, help="JSON report to write")
    ev.add_argument("--plot", help="PNG of RMSE at 4 s against vehicles in the scene")
    ev.set_defaults(handler=_evaluate_predictors)


def _add_sweep(commands: argparse._SubParsersAction) -> None:
    from scalenet_sim.evaluation.config import SweepConfig

    def doc(name: str) -> str:
        return field_help(SweepConfig, name).replace("%", "%%")

    sw = commands.add_parser(
        "sweep",
        help="closed-loop density sweep: agents x envs x densities x episodes, with CIs and plots",
        description=(
            "Runs every agent on every env at every vehicles_density for the given episodes "
            "(every agent meets the same seeds), scores safety, efficiency, comfort, traffic and "
            "the predictions the agent was given, and writes episodes.csv, summary.csv, "
            "report.md and plots to --out. Resumable: rerun the same command to finish a sweep. "
            "Flags override the CONFIG file's settings (the fields of "
            "scalenet_sim.evaluation.SweepConfig)."
        ),
    )
    sw.add_argument(
        "config",
        nargs="?",
        help="sweep TOML file, or the name of a shipped one: quick, study, study-merge, "
        "scenarios (scalenet_sim/sweeps/)",
    )
    sw.add_argument(
        "--quick", action="store_true", help="the shipped quick sweep (≤ 10 min, 2 cores)"
    )
    # The flags are not generated from SweepConfig: they override a TOML file's settings (unset
    # means "the file's"), and lists are comma-separated text.
    sw.add_argument("--env", help="comma-separated env ids, with or without scalenet_sim/")
    sw.add_argument("--agents", help=f"comma-separated. {doc('agents')}")
    sw.add_argument("--densities", help=f"comma-separated ('' for none). {doc('densities')}")
    sw.add_argument("--episodes", type=int, help=doc("episodes"))
    sw.add_argument("--seed", type=int, help=doc("seed"))
    sw.add_argument("--video", help=f"comma-separated. {doc('videos')}")
    sw.add_argument("--workers", type=int, default=1, help="parallel episodes (default 1)")
    sw.add_argument("--backend", default="local", choices=["local", "ray"])
    sw.add_argument("--address", help="Ray cluster address (default: a local Ray instance)")
    sw.add_argument(
        "--out", help="output folder (default runs/sweeps/NAME-HASH; never overwritten)"
    )
    sw.add_argument("--retry-failed", action="store_true", help="run failed episodes again")
    sw.add_argument("--no-progress", action="store_true", help="no progress bar")
    sw.set_defaults(handler=_sweep)


def _add_report(commands: argparse._SubParsersAction) -> None:
    rp = commands.add_parser(
        "report", help="rebuild summary.csv, report.md and the plots of a sweep folder"
    )
    rp.add_argument("dir", help="a sweep's --out folder")
    rp.set_defaults(handler=_report)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every sub-command (each added by its ``_add_<command>``)."""
    from scalenet_sim._version import __version__

    parser = argparse.ArgumentParser(
        prog="scalenet-sim",
        description="SCALE-Net trajectory prediction for highway-env agents.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in (
        _add_demo,
        _add_generate_data,
        _add_import_ngsim,
        _add_train,
        _add_train_agent,
        _add_render,
        _add_evaluate_predictors,
        _add_sweep,
        _add_report,
    ):
        add(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``scalenet-sim`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.handler(args))
    except (ValueError, FileNotFoundError, FileExistsError, NotADirectoryError) as error:
        print(f"scalenet-sim {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
