"""Models by the ids a :class:`~graspstate.common.messages.SceneInit` or a query names, loaded once.

A hand id is what :func:`~graspstate.common.models.hand.resolve_hand_urdf` accepts (a shipped
hand's file name or stem, or a URDF path); an object id what
:meth:`~graspstate.common.models.objects.ObjectModel.load` accepts (a shipped name, a folder, a
user-data object). The services answer queries for whatever models a run names, so they keep the
loaded models here instead of loading them per query.
"""

from __future__ import annotations

from functools import lru_cache

from graspstate.common.models.hand import HandModel, resolve_hand_urdf
from graspstate.common.models.objects import ObjectModel


@lru_cache(maxsize=8)
def hand_named(hand_id: str) -> HandModel:
    """The hand ``hand_id`` names; ``FileNotFoundError`` (or the URDF's own error) otherwise."""
    return HandModel.from_urdf(resolve_hand_urdf(hand_id))


def object_named(object_id: str) -> ObjectModel:
    """The object ``object_id`` names (cached by :meth:`ObjectModel.load` itself)."""
    return ObjectModel.load(object_id)
