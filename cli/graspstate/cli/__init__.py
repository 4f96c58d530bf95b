"""The one entry point, ``graspstate COMMAND ...``.

Each command lives in its own module of this package with two functions,
``add_arguments(parser)`` and ``run(args) -> int``; modules are imported only when their command
runs, so ``graspstate --help`` stays fast and a broken optional part cannot break the others.
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
from types import ModuleType

from graspstate.common.log import setup_logging

# third-party top-level module -> the extra that installs it (pyproject.toml)
EXTRA_OF = {"mujoco": "sim", "cv2": "vision", "matplotlib": "plots", "coacd": "models",
            "trimesh": "models", "manifold3d": "models", "foxglove": "foxglove"}

# command -> (module under graspstate.cli, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("demo", "run the main job on a shipped recording and print the error table"),
    "models": ("models", "load the hand and objects in pinocchio/coal and MuJoCo; add-object"),
    "info": ("info", "channels, message counts, rates and time span of an MCAP recording"),
    "sim": ("sim", "simulate an experiment (the paper's five or a scenario file) into MCAP"),
    "eval": ("eval", "run the estimator offline on recordings and score it against ground truth"),
    "bench": ("bench", "benchmark the fusion step and offline replay"),
    "service": ("service", "run one pipeline process (what launch spawns)"),
    "launch": ("launch", "run a launch file's nodes on this host, supervised (launch/*.yaml)"),
    "export": ("export", "write recordings and their estimates as an MCAP that Foxglove opens"),
    "config": ("config", "print the effective configuration (every default, one line on each)"),
}


class MissingExtraError(RuntimeError):
    """A command needs a package of an extra that is not installed."""


def _command_module(name: str, parser: argparse.ArgumentParser | None = None) -> ModuleType:
    """The module of command ``name`` (with its arguments added to ``parser``, if given);
    MissingExtraError naming the package and the extra when a third-party package it needs is not
    installed (e.g. ``sim`` on a robot PC)."""
    try:
        module = importlib.import_module(f"graspstate.cli.{COMMANDS[name][0]}")
        if parser is not None:
            module.add_arguments(parser)
        return module
    except ModuleNotFoundError as exc:
        missing = (exc.name or "").split(".")[0]
        if not missing or missing == "graspstate":
            raise
        extra = EXTRA_OF.get(missing, "all")
        raise MissingExtraError(f"graspstate {name}: needs `{missing}`, which is not installed "
                                f"(pip install 'graspstate[{extra}]')") from exc


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="graspstate",
        description="In-hand object pose estimation (EKF over joint positions, torques and camera"
        " features) as a Zenoh pipeline, with a MuJoCo simulator of the paper's experiments.")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (_module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if only == name:
            _command_module(name, p)
        else:
            p.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    return parser


def main(argv: list[str] | None = None) -> int:
    # A shell's `cmd &` starts us with SIGINT ignored; launch and the services stop on it.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    # Headless machines render with OSMesa on the CPU; set MUJOCO_GL=egl where a GPU is present.
    # (Must happen before the first `import mujoco`, which every command imports lazily.)
    os.environ.setdefault("MUJOCO_GL", "osmesa")
    if os.environ["MUJOCO_GL"] == "osmesa":
        os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    argv = sys.argv[1:] if argv is None else argv
    command = next((a for a in argv if a in COMMANDS), None)
    try:
        args = build_parser(only=command).parse_args(argv)
        setup_logging(args.verbose)
        module = _command_module(args.command)
    except MissingExtraError as exc:
        print(exc, file=sys.stderr)
        return 2
    return int(module.run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
