"""``graspstate service NAME [args...]``: run one pipeline process (what ``launch`` spawns).

Each service is the module ``graspstate.services.<NAME>.service`` with ``add_arguments(parser)``
and ``run(args) -> int``; every service also takes the shared transport flags
(:mod:`graspstate.common.transport`) and ``--config FILE``, a YAML file
(:mod:`graspstate.common.config_file`) whose ``transport`` section and ``services.<NAME>``
section become the defaults of those flags (a flag on the command line still wins); its
``estimator`` section is checked and handed to the service as ``args.estimator_config``. A bad
file stops the service before it starts, with one line naming the file and the key. A service
module is imported only when that service runs, so a missing optional dependency of one
service cannot break the others; ``graspstate service NAME --help`` shows its flags.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable, Sequence

import zenoh

from graspstate.common import transport
from graspstate.common.config_file import (
    ConfigError,
    GraspstateConfig,
    apply_section,
    config_flag_value,
    load_config,
    settable_actions,
)
from graspstate.common.log import get_logger

log = get_logger("service")

# service name -> one-line help: the services that exist as processes today (a test checks
# this against the service modules in the tree). The module is graspstate.services.<name>.service.
SERVICES: dict[str, str] = {
    "player": "publish an MCAP recording onto Zenoh with its original timing",
    "recorder": "record every key under the namespace to MCAP",
    "foxglove": "serve the pipeline's messages to Foxglove (WebSocket, Foxglove schemas)",
    "kinematics": "answer contact queries: GJK/EPA candidates at a state (pinocchio, coal)",
    "torque": "answer torque queries: which candidates the joint torques make contacts",
    "fusion": "the EKF: an estimate at every joint state, late features fused by rollback",
    "vision": "feature sets from camera images: AprilTag corners, extracted contour features",
    "sim": "a simulated run, live: driver-like messages paced in real time, truth beside",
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
            own = set(settable_actions(_probe(module.add_arguments)))
            module.add_arguments(self)
            transport.add_transport_arguments(self)
            self.add_argument("--config", metavar="FILE", default=None,
                              help="YAML configuration file (graspstate config --dump shows "
                                   "its keys); the command line wins over it")
            self.set_defaults(_service_run=module.run, estimator_config=None,
                              features_config=None)
            argv = list(sys.argv[1:] if args is None else args)
            self._apply_config(config_flag_value(argv), own)
        return super().parse_known_args(args, namespace)

    def _apply_config(self, path: str | None, own: set[str]) -> None:
        """The file's ``transport`` and ``services.<name>`` sections as this parser's defaults."""
        if path is None:
            return
        try:
            config: GraspstateConfig = load_config(path)
            actions = settable_actions(self)
            transport_keys = set(settable_actions(_probe(transport.add_transport_arguments)))
            apply_section(self, config.transport, config.source, "transport",
                          allowed={k: a for k, a in actions.items() if k in transport_keys})
            apply_section(self, config.services.get(self.service_name, {}), config.source,
                          f"services.{self.service_name}",
                          allowed={k: a for k, a in actions.items() if k in own})
        except ConfigError as exc:  # one line, no usage: the command line was not at fault
            self.exit(2, f"{self.prog}: {exc}\n")
        self.set_defaults(estimator_config=config.estimator, features_config=config.features)


def _probe(add: Callable[[argparse.ArgumentParser], None]) -> argparse.ArgumentParser:
    """A scratch parser with only the options ``add`` defines (to tell whose a key is)."""
    parser = argparse.ArgumentParser(add_help=False)
    add(parser)
    return parser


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
