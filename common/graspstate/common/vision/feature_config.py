"""Parameters of the two feature sources, AprilTag corners
(:mod:`graspstate.common.vision.tag_features`) and extracted contour features
(:mod:`graspstate.common.vision.contour_features`), in a module that imports neither the
detector nor the renderer, so that a configuration file is read without loading them.

A configuration file sets them under ``features.apriltag`` and ``features.extracted``
(:mod:`graspstate.common.config_file`); the vision service and ``graspstate eval`` use them.
Pixels are of the full image; every number must be finite, at least
:data:`MINIMUM` of its field where listed there, else >= 0, and > 0 where its default is a
positive float.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar


@dataclass(frozen=True)
class TagFeatureConfig:
    """Which detections become features (see the tag_features module docstring)."""

    max_hamming: int = 0  # corrected bit errors accepted: 0 leaves no room for a wrong id
    # Quads searched on the image decimated by this (corners refined at full resolution): 1.5
    # halves the time of 1 on the shipped images (7-8 ms against 15-17 ms median) with the same
    # detections but 7 of 402 of the water bottle's small cap tag, corners within 0.1 px.
    quad_decimate: float = 1.5
    min_margin: float = 20.0  # libapriltag decision margin (intensity units)
    min_quad_area_px: float = 100.0  # smallest quad area in the image (px^2)
    sigma_px: float = 1.0  # pixel noise the features are published with (px)


@dataclass(frozen=True, slots=True)
class ContourFeatureConfig:
    """Parameters of the five steps (the contour_features module docstring)."""

    blur_sigma_px: float = 1.2
    canny_virtual: tuple[float, float] = (30.0, 90.0)
    max_corners: int = 60
    harris_quality: float = 0.02
    min_corner_distance_px: float = 8.0
    corner_object_px: int = 2
    corner_hand_px: int = 5
    piece_radius_px: int = 9
    search_radius_px: int = 20
    orientation_bins: int = 16
    chamfer_cap_px: float = 4.0
    max_chamfer_px: float = 1.0  # the piece's mean distance to real edges at its match
    min_chamfer_margin_px: float = 0.1  # and how much worse the best offset 3 px away is
    corner_tolerance_px: float | None = None  # a real Harris corner this near the match
    vote_window_px: float | None = 5.0  # pieces placed this near the translation all vote for
    max_vote_px: float | None = 2.9  # and its mean score (px) at most this, else no feature
    rim_from_model_slant: float | None = 0.3  # below this slant, the point from the model's rim
    min_surface_slant: float | None = None  # |n . ray| below this: a rim point, not a feature
    ransac_px: float = 2.5
    min_matches: int = 5
    sigma_px: float = 3.0  # the pixel std the features are published with (matching noise)


@dataclass(frozen=True)
class FeatureConfigs:
    """Both sources' parameters: the ``features`` section of a configuration file."""

    apriltag: TagFeatureConfig = field(default_factory=TagFeatureConfig)
    extracted: ContourFeatureConfig = field(default_factory=ContourFeatureConfig)


# One line per field, for ``graspstate config --dump`` (a test checks it covers every field).
DOCS: Mapping[str, Mapping[str, str]] = {
    "apriltag": {
        "max_hamming": "bit errors a detection may have corrected",
        "quad_decimate": "quads searched on the image decimated by this (>= 1)",
        "min_margin": "smallest libapriltag decision margin (intensity units)",
        "min_quad_area_px": "smallest tag quad area in the image (px^2)",
        "sigma_px": "pixel std the features are published with (px)",
    },
    "extracted": {
        "blur_sigma_px": "Gaussian blur of the real image before Canny (px)",
        "canny_virtual": "Canny thresholds of the virtual image (the real one's are its own)",
        "max_corners": "most Harris corners per edge image",
        "harris_quality": "Harris corner quality, a share of the strongest",
        "min_corner_distance_px": "smallest distance between two corners (px)",
        "corner_object_px": "a virtual corner has object pixels this near (px)",
        "corner_hand_px": "and no hand pixel this near (px)",
        "piece_radius_px": "half-size of the contour piece around a corner (px)",
        "search_radius_px": "farthest offset a piece is searched at (px)",
        "orientation_bins": "edge orientation bins (mod pi)",
        "chamfer_cap_px": "cap on the distance to a real edge in the chamfer score (px)",
        "max_chamfer_px": "largest mean distance of a piece to real edges at its match (px)",
        "min_chamfer_margin_px": "how much worse the best offset 3 px away must score (px)",
        "corner_tolerance_px": "a match lands this near a real Harris corner (px); null: "
                               "no such test",
        "vote_window_px": "each piece placed within this of the translation all pieces vote "
                          "for (px); null: each piece on its own",
        "max_vote_px": "the pieces' mean chamfer score at their shared translation must be at "
                       "most this (px), else the image gives no feature; null: no such test",
        "rim_from_model_slant": "a feature whose surface faces the camera less than this "
                                "(|normal . ray|) takes its point from the model's rim; null: "
                                "from the depth map",
        "min_surface_slant": "a feature's surface must face the camera at least this much "
                             "(|normal . ray|); null: rim points kept",
        "ransac_px": "RANSAC inlier distance of the 2-D similarity (px)",
        "min_matches": "fewest inliers for an image to give features",
        "sigma_px": "pixel std the features are published with (px)",
    },
}

# Fields whose smallest allowed value is not 0 (counts of things that must exist).
MINIMUM: Mapping[str, float] = {"max_corners": 1, "orientation_bins": 1, "min_matches": 1,
                                "piece_radius_px": 1, "search_radius_px": 1, "quad_decimate": 1}

C = TypeVar("C", TagFeatureConfig, ContourFeatureConfig)


def config_from_mapping(cls: type[C], values: Mapping[str, Any]) -> C:
    """``cls`` with the fields in ``values`` replaced; ``ValueError`` whose text starts with
    the offending key (unknown, wrong type, out of range)."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    defaults = cls()
    out: dict[str, Any] = {}
    for key, value in values.items():
        if key not in fields:
            raise ValueError(f"{key}: unknown key; known: {sorted(fields)}")
        default = getattr(defaults, key)
        try:
            out[key] = _value(key, value, default)
        except ValueError as exc:
            raise ValueError(f"{key}: {value!r} is not allowed ({exc})") from None
    return dataclasses.replace(defaults, **out)


def _value(key: str, value: Any, default: Any) -> Any:
    if isinstance(default, tuple):
        if not isinstance(value, list | tuple) or len(value) != len(default):
            raise ValueError(f"expected a list of {len(default)} numbers")
        return tuple(_number(key, v, default[0]) for v in value)
    if default is None and value is None:
        return None
    return _number(key, value, default)


def _number(key: str, value: Any, default: Any) -> float | int:
    if isinstance(value, str) and not isinstance(default, int):
        try:  # YAML 1.1 reads 1e9 (no dot, no sign) as text
            value = float(value)
        except ValueError:
            raise ValueError("expected a number") from None
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError("expected an integer" if isinstance(default, int) else "expected a number")
    if isinstance(default, int) and not isinstance(value, int):
        raise ValueError("expected an integer")
    if not math.isfinite(value):
        raise ValueError("expected a finite number")
    low = MINIMUM.get(key, 0)
    if value < low:
        raise ValueError(f"expected >= {low:g}")
    if isinstance(default, float) and default > 0 and key not in MINIMUM and value <= 0:
        raise ValueError("expected > 0")
    return float(value) if not isinstance(default, int) else value
