"""The one entry point, ``graspstate COMMAND ...``.

Each command lives in its own module of this package with two functions,
``add_arguments(parser)`` and ``run(args) -> int``; modules are imported only when their command
runs, so ``graspstate --help`` stays fast and a broken optional part cannot break the others.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from graspstate.common.log import setup_logging

# command -> (module under graspstate.cli, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("demo", "run the main job on a shipped recording and print the error table"),
    "models": ("models", "load the hand and every object in pinocchio/coal and MuJoCo; summary"),
    "info": ("info", "channels, message counts, rates and time span of an MCAP recording"),
    "sim": ("sim", "simulate one of the paper's experiments and write an MCAP recording"),
    "eval": ("eval", "run the estimator offline on recordings and score it against ground truth"),
    "bench": ("bench", "benchmark the fusion step and offline replay"),
    "service": ("service", "run one pipeline process (what launch spawns)"),
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="graspstate",
        description="In-hand object pose estimation (EKF over joint positions, torques and camera"
        " features) as a Zenoh pipeline, with a MuJoCo simulator of the paper's experiments.")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if only is None or only == name:
            importlib.import_module(f"graspstate.cli.{module}").add_arguments(p)
        else:
            p.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    return parser


def main(argv: list[str] | None = None) -> int:
    # Headless machines render with OSMesa on the CPU; set MUJOCO_GL=egl where a GPU is present.
    # (Must happen before the first `import mujoco`, which every command imports lazily.)
    os.environ.setdefault("MUJOCO_GL", "osmesa")
    if os.environ["MUJOCO_GL"] == "osmesa":
        os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    argv = sys.argv[1:] if argv is None else argv
    command = next((a for a in argv if a in COMMANDS), None)
    args = build_parser(only=command).parse_args(argv)
    setup_logging(args.verbose)
    module = importlib.import_module(f"graspstate.cli.{COMMANDS[args.command][0]}")
    return int(module.run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
