"""``graspstate service torque``: torque contacts on request (``lambda = (J^T)^+ tau``).

Queryable: ``NS/torque/query`` (``--output-query``). Request
:class:`~graspstate.common.messages.TorqueQuery` (the candidates from kinematics, measured
torques, the stage's parameters), reply :class:`~graspstate.common.messages.TorqueForces`: per
candidate accepted or not, and its force (N, in P). Stateless; the parameters travel with the
query, so the fusion that asks decides as its in-process twin would. Status on
``NS/status/<node>``, liveliness ``NS/health/<node>``.
"""

from __future__ import annotations

import argparse

from graspstate.common.messages import TorqueQuery
from graspstate.services.answering import add_answering_arguments, run_answering
from graspstate.services.torque.core import TorqueAnswers


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_answering_arguments(parser, "torque", "torque/query")


def run(args: argparse.Namespace) -> int:
    return run_answering(args, "torque", TorqueQuery, TorqueAnswers().answer)
