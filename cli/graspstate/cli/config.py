"""``graspstate config --dump [--config FILE]``: the effective configuration as YAML.

Every key of the estimator, of the transport and of each service, with its value (the file's,
else the default), a one-line description and, for the estimator, the allowed range. The output
is itself a valid configuration file: ``graspstate config --dump > mine.yaml``, edit, pass with
``--config mine.yaml``. A bad file exits 2 with one line naming the file and the key
(:mod:`graspstate.common.config_file`).
"""

from __future__ import annotations

import argparse
import importlib
import sys

from graspstate.common import transport
from graspstate.common.config_file import ConfigError, GraspstateConfig, dump, load_config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dump", action="store_true",
                        help="print the effective configuration (the default action)")
    parser.add_argument("--config", metavar="FILE", default=None,
                        help="configuration file to check and merge over the defaults")


def service_parsers() -> dict[str, argparse.ArgumentParser | str]:
    """Each service's own option parser (without the transport flags), by service name; a
    string saying why for a service whose optional dependencies are not installed."""
    from graspstate.cli.service import SERVICES

    out: dict[str, argparse.ArgumentParser | str] = {}
    for name in SERVICES:
        parser = argparse.ArgumentParser(prog=f"graspstate service {name}", add_help=False)
        try:
            importlib.import_module(f"graspstate.services.{name}.service").add_arguments(parser)
        except ModuleNotFoundError as exc:
            out[name] = f"not available here (needs `{exc.name}`)"
            continue
        out[name] = parser
    return out


def transport_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="transport", add_help=False)
    transport.add_transport_arguments(parser)
    return parser


def run(args: argparse.Namespace) -> int:
    try:
        config = load_config(args.config) if args.config else GraspstateConfig()
        unknown = sorted(set(config.services) - set(service_parsers()))
        if unknown:
            raise ConfigError(f"{config.source}: services.{unknown[0]}: unknown service; known: "
                              f"{sorted(service_parsers())}")
        text = dump(config, transport_parser(), service_parsers())
    except ConfigError as exc:
        print(f"graspstate config: {exc}", file=sys.stderr)
        return 2
    sys.stdout.write(text)
    return 0
