"""Disturbances injected into a simulated run (the truth of each goes into RunTruth.events_json).

:class:`SlipEvent`: at ``t_s`` the object is pushed along ``direction_P`` (in the palm frame P at
that moment, unit) by a force of ``force_N`` applied at its centre of mass, until it has moved
``distance_m`` relative to the palm (or ``max_duration_s`` has passed): a held object slipping in
the grasp, as when a heavier load or a bump overcomes friction. While it pushes, the sliding
friction of every contact is scaled by ``friction_scale`` (a wet or oily surface); the push and
the lowered friction pause whenever the object slides faster than ``max_speed_m_s`` relative to
the palm (full friction brakes it). ``direction_P = None`` pushes it along gravity (the world's
-z, expressed in P when the slip starts). The estimator is not told; its health signal should
notice.

Why the lowered friction: a firm grasp holds a 60 N push; the object moves a few millimetres
against the contacts' and the fingers' compliance and springs back when the push stops (the
ketchup and shampoo tuning runs: 0.5 and 5 mm, back to 0 and 2 mm). With it those runs slip
21-28 mm and stay there. Not controlled: on other grasps the distance ranges from 19 to 190 mm
(objects leave the hand when gravity carries them on, or squeezing fingers eject them); a spring
along a path instead of the push, with or without the lowered friction, was tried and did no
better (docs/results.md, Health and slip).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class SlipEvent:
    """A slip of ``distance_m`` (m) along ``direction_P`` starting at ``t_s`` (s since start)."""

    t_s: float
    distance_m: float = 0.020
    direction_P: tuple[float, float, float] | None = None
    force_N: float = 60.0
    max_duration_s: float = 0.5
    max_speed_m_s: float = 0.1
    friction_scale: float = 0.1  # sliding friction of every contact while pushed, x this

    def check(self) -> None:
        """Raise ValueError naming the first bad field."""
        for name in ("t_s", "distance_m", "force_N", "max_duration_s", "max_speed_m_s",
                     "friction_scale"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0.0):
                raise ValueError(f"slip {name} is {v}, expected > 0")
        if self.direction_P is None:
            return
        d = np.asarray(self.direction_P, float)
        if d.shape != (3,) or not np.all(np.isfinite(d)) or np.linalg.norm(d) < 1e-9:
            raise ValueError(f"slip direction {self.direction_P}: expected a non-zero 3-vector")

    def describe(self) -> dict[str, object]:
        d = None if self.direction_P is None else list(self.direction_P)
        return {"kind": "slip", **asdict(self), "direction_P": d}


class SlipDriver:
    """Applies one :class:`SlipEvent` step by step (the force is set before ``mj_step2``)."""

    def __init__(self, event: SlipEvent) -> None:
        event.check()
        self.event = event
        self._dir_P: F64 | None = None
        self._p0_P: F64 | None = None
        self._last: tuple[float, float] | None = None  # (t, moved) of the previous step
        self.done = False
        self.end_s: float | None = None  # when the push stopped
        self._pushing = False

    @property
    def pushing(self) -> bool:
        """Whether the last :meth:`force_W` pushed (friction is lowered only then: when the
        object slides too fast, full friction brakes it, as gravity would not)."""
        return self._pushing

    def force_W(self, t_s: float, R_WP: F64, p_PO: F64) -> F64:
        """The force (3,) N in W to apply at ``t_s`` given the object's position ``p_PO`` (m)."""
        self._pushing = False
        ev = self.event
        if self.done or t_s < ev.t_s:
            return np.zeros(3)
        if self._p0_P is None or self._dir_P is None:
            self._p0_P = np.array(p_PO, float)
            d = (np.asarray(R_WP).T @ np.array([0.0, 0.0, -1.0]) if ev.direction_P is None
                 else np.asarray(ev.direction_P, float))
            self._dir_P = d / np.linalg.norm(d)
        moved = float(self._dir_P @ (np.asarray(p_PO) - self._p0_P))
        last, self._last = self._last, (t_s, moved)
        if moved >= ev.distance_m or t_s >= ev.t_s + ev.max_duration_s:
            self.done, self.end_s = True, t_s
            return np.zeros(3)
        speed = 0.0 if last is None or t_s <= last[0] else (moved - last[1]) / (t_s - last[0])
        if speed > ev.max_speed_m_s:
            return np.zeros(3)
        self._pushing = True
        return ev.force_N * (R_WP @ self._dir_P)
