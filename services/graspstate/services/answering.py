"""The shell of a service that only answers queries (kinematics, torque): decode, answer, encode.

The request and reply types of each query key are :data:`graspstate.common.messages.QUERIES`.
A request that does not decode, or that the core rejects (``ValueError``: unknown model, wrong
shape), gets an error reply naming the problem and is counted under ``rejected``; the service
keeps answering.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import TypeVar

from graspstate.common import messages
from graspstate.common.log import get_logger
from graspstate.services.shell import ServiceShell, ShellError, add_node_arguments

Req = TypeVar("Req", bound=messages.Message)
log = get_logger("answering")


def add_answering_arguments(parser: argparse.ArgumentParser, service: str, query_key: str) -> None:
    """Node flags and ``--output-query KEY`` (the queryable's key below the namespace)."""
    add_node_arguments(parser, service)
    parser.add_argument("--output-query", default=query_key, metavar="KEY",
                        help="key of the queryable, below the namespace (default: %(default)s)")


def run_answering(args: argparse.Namespace, service: str, request: type[Req],
                  answer: Callable[[Req], messages.Message]) -> int:
    """Serve ``answer`` on ``NS/<--output-query>`` until SIGINT/SIGTERM; exit code."""

    def on_request(payload: bytes) -> bytes:
        return messages.encode(answer(messages.decode(request, payload)))

    try:
        with ServiceShell(args, service) as shell:
            shell.queryable(args.output_query, on_request)
            shell.serve()
    except ShellError as exc:
        log.error("%s", exc)
        return 2
    return 0
