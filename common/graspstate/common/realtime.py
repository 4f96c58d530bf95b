"""Process settings that keep a loop's latency tail short.

:func:`freeze_heap`: Python's cyclic collector walks every tracked object on a full pass; a
service holds tens of thousands of them from its start (models, libraries, Zenoh), none of which
ever becomes garbage, so each full pass costs about a millisecond in the middle of a step. Moving
them to the permanent generation once everything is loaded (``gc.freeze``) leaves the passes only
the objects the loop makes. Measured on the bench's fusion step (2000 steps, three runs each):
p99 1.6-1.7 ms before, 1.13-1.2 ms after, the median unchanged.
"""

from __future__ import annotations

import gc


def freeze_heap() -> int:
    """Collect once, then exempt every object alive now from later collections (call it when a
    process has loaded what it keeps: at its start, and when a new run's models are loaded).
    What an earlier call froze is thawed first, so that a finished run's objects can still be
    freed. Returns how many objects are frozen."""
    gc.unfreeze()
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()
