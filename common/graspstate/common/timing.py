"""Latency statistics, one way for every report: the median and the 99th percentile.

Machines here are shared and noisy, so the project reports order statistics of many samples,
never a mean or a single run. Samples are in seconds; :func:`latency_stats` scales them to the
unit asked for (``"us"`` or ``"ms"``) and names the keys after it (``median_us``, ``p99_us``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

_SCALE = {"s": 1.0, "ms": 1e3, "us": 1e6}


def latency_stats(samples_s: Sequence[float], unit: str = "us",
                  digits: int = 1) -> dict[str, float]:
    """``{"median_<unit>", "p99_<unit>"}`` of ``samples_s`` (seconds), rounded to ``digits``.

    Raises ``ValueError`` for no samples or an unknown unit.
    """
    if unit not in _SCALE:
        raise ValueError(f"unit `{unit}` is not one of {sorted(_SCALE)}")
    if len(samples_s) == 0:
        raise ValueError("no timing samples")
    a = np.asarray(samples_s, dtype=float) * _SCALE[unit]
    return {f"median_{unit}": round(float(np.median(a)), digits),
            f"p99_{unit}": round(float(np.percentile(a, 99)), digits)}
