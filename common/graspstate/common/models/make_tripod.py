"""Generate ``tripod3``, a second hand of another shape, shipped as data only.

Run ``python -m graspstate.common.models.make_tripod [--out DIR]``: writes ``tripod3.urdf`` and
``meshes/*.obj`` into ``graspstate/common/models/hands/tripod3/`` (by default). Deterministic.
Nothing in graspstate's code names this hand: the simulator, the estimator and the evaluation
read it from its URDF like any other (``graspstate sim --hand``, ``graspstate eval``); it exists
to show that (``tests/services/test_second_hand.py``).

The hand, after the Barrett hand's layout: a rectangular palm ``base_plate`` (the root link,
frame P: origin at the palm's centre, z out of its inner face, x across it between the fingers,
y along it) and three fingers standing on its inner face, straight along +z_P at q = 0:

- ``f1`` and ``f2`` on the +x edge (at y = +-25 mm): ``<f>_spread`` turns the finger about its
  own axis (the palm normal), ``<f>_prox`` and ``<f>_dist`` curl it towards -x (over the palm);
- ``f3`` on the -x edge (y = 0), opposing them, without a spread joint but with three
  phalanges: ``f3_prox``, ``f3_mid``, ``f3_dist`` curl it towards +x.

Nine revolute joints, 1-DoF each, with limits, efforts and damping. Collision geometry mixes URDF
primitives (the palm is a ``box``, the knuckles ``cylinder``) and convex OBJ hulls (the
phalanges, rounded boxes with a domed tip), each link in the frame of the joint that moves it,
the segment running along the link's +x.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from graspstate.common.log import setup_logging
from graspstate.common.models.make_hand import (
    FLEX_AXIS,
    JointSpec,
    LinkSpec,
    RobotSpec,
    segment,
    write_urdf,
)
from graspstate.common.resources import package_path

NAME = "tripod3"
OUT_DIR = package_path("graspstate.common.models", "hands", NAME)
PALM_HALF_M = (0.052, 0.045, 0.012)  # x (between the fingers), y, z (thickness)
ROOT_X_M = 0.046  # the finger roots' distance from the palm's centre line, along x
SPREAD_Y_M = 0.025  # f1 and f2 at y = +-this
KNUCKLE_RADIUS_M = 0.009
KNUCKLE_LENGTH_M = 0.014
WIDTH_M = 0.018
THICK_M = 0.016
F12_SEGMENTS_M = (0.055, 0.042)  # proximal, distal
F3_SEGMENTS_M = (0.040, 0.032, 0.030)  # proximal, middle, distal (from the palm's face)
SPREAD_LIMITS = (-0.6, 0.6)
PROX_LIMITS = (-0.3, 1.8)
DIST_LIMITS = (0.0, 1.6)


def _finger_rpy(curl_towards_plus_x: bool) -> tuple[float, float, float]:
    """``rpy`` of a finger's root frame in P: x along +z_P (the finger), z the curl direction
    (-x_P or +x_P: towards the palm's centre), y = z x x. Written out: at pitch -90 deg a
    matrix's roll and yaw are one angle, and a decomposition may return the other pair."""
    if curl_towards_plus_x:
        return (math.pi, -math.pi / 2, 0.0)  # columns x = z_P, y = -y_P, z = x_P
    return (0.0, -math.pi / 2, 0.0)  # columns x = z_P, y = y_P, z = -x_P


def _knuckle(name: str) -> LinkSpec:
    """A cylinder along the link's x (the finger's axis), from the palm's face."""
    attrs = {"radius": f"{KNUCKLE_RADIUS_M:g}", "length": f"{KNUCKLE_LENGTH_M - 0.001:g}"}
    return LinkSpec(name, primitives=(("cylinder", attrs, (KNUCKLE_LENGTH_M / 2, 0.0, 0.0),
                                       (0.0, math.pi / 2, 0.0)),))


def _spread_finger(f: str, y: float) -> tuple[list[LinkSpec], list[JointSpec]]:
    lp, ld = F12_SEGMENTS_M
    links = [_knuckle(f"{f}_knuckle"),
             LinkSpec(f"{f}_proximal", (segment(lp, WIDTH_M, THICK_M, 0.005),)),
             LinkSpec(f"{f}_distal", (segment(ld, WIDTH_M, THICK_M, 0.005, 0.0075),))]
    joints = [
        JointSpec(f"{f}_spread", "revolute", "base_plate", f"{f}_knuckle",
                  (ROOT_X_M, y, PALM_HALF_M[2]), _finger_rpy(False), (1.0, 0.0, 0.0),
                  *SPREAD_LIMITS, 2.0),
        JointSpec(f"{f}_prox", "revolute", f"{f}_knuckle", f"{f}_proximal",
                  (KNUCKLE_LENGTH_M, 0.0, 0.0), axis=FLEX_AXIS, lower=PROX_LIMITS[0],
                  upper=PROX_LIMITS[1], effort=6.0),
        JointSpec(f"{f}_dist", "revolute", f"{f}_proximal", f"{f}_distal", (lp, 0.0, 0.0),
                  axis=FLEX_AXIS, lower=DIST_LIMITS[0], upper=DIST_LIMITS[1], effort=3.0),
    ]
    return links, joints


def _opposing_finger(f: str) -> tuple[list[LinkSpec], list[JointSpec]]:
    lp, lm, ld = F3_SEGMENTS_M
    links = [LinkSpec(f"{f}_proximal", (segment(lp, WIDTH_M, THICK_M, 0.005),)),
             LinkSpec(f"{f}_middle", (segment(lm, WIDTH_M, THICK_M, 0.005),)),
             LinkSpec(f"{f}_distal", (segment(ld, WIDTH_M, THICK_M, 0.005, 0.0075),))]
    joints = [
        JointSpec(f"{f}_prox", "revolute", "base_plate", f"{f}_proximal",
                  (-ROOT_X_M, 0.0, PALM_HALF_M[2] + 0.004), _finger_rpy(True), FLEX_AXIS,
                  *PROX_LIMITS, 8.0),
        JointSpec(f"{f}_mid", "revolute", f"{f}_proximal", f"{f}_middle", (lp, 0.0, 0.0),
                  axis=FLEX_AXIS, lower=DIST_LIMITS[0], upper=DIST_LIMITS[1], effort=5.0),
        JointSpec(f"{f}_dist", "revolute", f"{f}_middle", f"{f}_distal", (lm, 0.0, 0.0),
                  axis=FLEX_AXIS, lower=DIST_LIMITS[0], upper=DIST_LIMITS[1], effort=3.0),
    ]
    return links, joints


def tripod_spec() -> RobotSpec:
    """The tripod hand (see the module docstring)."""
    hx, hy, hz = PALM_HALF_M
    palm = LinkSpec("base_plate", primitives=(
        ("box", {"size": f"{2 * hx:g} {2 * hy:g} {2 * hz:g}"}, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),))
    links, joints = [palm], []
    for ls, js in (_spread_finger("f1", SPREAD_Y_M), _spread_finger("f2", -SPREAD_Y_M),
                   _opposing_finger("f3")):
        links += ls
        joints += js
    return RobotSpec(NAME, tuple(links), tuple(joints))


def write_tripod_urdf(out_dir: Path = OUT_DIR) -> Path:
    """Write ``out_dir/tripod3.urdf`` and its meshes; returns the URDF path."""
    path = write_urdf(tripod_spec(), out_dir, f"{NAME}.urdf")
    text = path.read_text().replace("Generated by graspstate.common.models.make_hand",
                                    "Generated by graspstate.common.models.make_tripod")
    path.write_text(text)
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=OUT_DIR, help="output folder")
    args = parser.parse_args(argv)
    setup_logging()
    write_tripod_urdf(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
