"""``graspstate service NAME [args...]``: run one pipeline process (what ``launch`` spawns).

Each service is the module ``graspstate.services.<NAME>.service`` with ``add_arguments(parser)``
and ``run(args) -> int``; every service also takes the shared transport flags
(:mod:`graspstate.common.transport`). A service module is imported only when that service runs,
so a missing optional dependency of one service cannot break the others;
``graspstate service NAME --help`` shows its flags.
"""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Sequence

import zenoh

from graspstate.common import transport
from graspstate.common.log import get_logger

log = get_logger("service")

# service name -> one-line help: the services that exist as processes today (a test checks
# this against the service modules in the tree). The module is graspstate.services.<name>.service.
SERVICES: dict[str, str] = {
    "player": "publish an MCAP recording onto Zenoh with its original timing",
    "recorder": "record every key under the namespace to MCAP",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="service", metavar="NAME", required=True,
                                parser_class=_ServiceParser)
    for name, help_text in SERVICES.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.service_name = name


class _ServiceParser(argparse.ArgumentParser):
    """A service's parser that imports the service and adds its flags only when it parses, so
    ``graspstate service --help`` and the other services never import it."""

    service_name: str = ""
    _loaded = False

    def parse_known_args(  # type: ignore[override]
            self, args: Sequence[str] | None = None, namespace: argparse.Namespace | None = None,
    ) -> tuple[argparse.Namespace, list[str]]:
        if not self._loaded:
            self._loaded = True
            try:
                module = importlib.import_module(f"graspstate.services.{self.service_name}.service")
            except ModuleNotFoundError as exc:
                if not (exc.name or "").startswith(f"graspstate.services.{self.service_name}"):
                    raise  # a dependency of the service is missing: show the real error
                self.error(f"service `{self.service_name}` is not available in this build")
            module.add_arguments(self)
            transport.add_transport_arguments(self)
            self.set_defaults(_service_run=module.run)
        return super().parse_known_args(args, namespace)


def build_service_parser(name: str) -> argparse.ArgumentParser:
    """The full parser of service ``name`` alone (its flags plus the transport flags), e.g. for
    ``launch`` to check a node's arguments before spawning it. KeyError if ``name`` is unknown."""
    parser = _ServiceParser(prog=f"graspstate service {name}", description=SERVICES[name])
    parser.service_name = name
    return parser


def run(args: argparse.Namespace) -> int:
    try:
        transport.zenoh_config(args)  # reject bad transport flags before the service starts
    except (ValueError, zenoh.ZError) as exc:
        log.error("graspstate service %s: %s", args.service, exc)
        return 2
    return int(args._service_run(args) or 0)
