"""The ``scalenet-sim`` command line. Thin: every sub-command calls importable functions."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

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


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every sub-command."""
    from scalenet_sim import __version__

    parser = argparse.ArgumentParser(
        prog="scalenet-sim",
        description="SCALE-Net trajectory prediction for highway-env agents.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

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
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``scalenet-sim`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.handler(args))
    except (ValueError, FileNotFoundError) as error:
        print(f"scalenet-sim {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
