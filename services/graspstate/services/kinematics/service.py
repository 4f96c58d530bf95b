"""``graspstate service kinematics``: contact candidates on request (GJK/EPA over convex pieces).

Queryable: ``NS/kinematics/query`` (``--output-query``). Request
:class:`~graspstate.common.messages.ContactQuery` (models, ``X_PO`` 4x4 in P, bias-corrected
joints, distance bound), reply :class:`~graspstate.common.messages.ContactSet` stamped like the
request. Stateless: the reply is a pure function of the request (models are loaded once per id),
which is what keeps a distributed replay equal to the in-process one. Status on
``NS/status/<node>``, liveliness ``NS/health/<node>``.
"""

from __future__ import annotations

import argparse

from graspstate.common.messages import ContactQuery
from graspstate.services.answering import add_answering_arguments, run_answering
from graspstate.services.kinematics.core import KinematicsAnswers


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_answering_arguments(parser, "kinematics", "kinematics/query")


def run(args: argparse.Namespace) -> int:
    return run_answering(args, "kinematics", ContactQuery, KinematicsAnswers().answer)
