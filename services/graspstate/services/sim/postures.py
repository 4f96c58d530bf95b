"""Joint postures of the scripted scenarios, for the project hand (``graspstate_hand.urdf``).

A posture maps joint names to targets (rad); joints not named are 0. :func:`posture` writes one
per digit: ``index=(abd, mcp, pip, dip)`` (likewise middle, ring) and
``thumb=(cmc_rot, cmc_flex, mcp, ip)``.

The grasp postures were found offline by inverse kinematics of the finger pads on the project
hand: each pad on a chosen contact point of the object, its pad normal against the surface, a few
millimetres inside it so that the force-limited actuators squeeze. They are plain data here, so a
run needs no optimiser and stays reproducible. Contact points are given in P (mm).
"""

from __future__ import annotations

from collections.abc import Mapping

Posture = Mapping[str, float]
_JOINTS = {"index": ("abd", "mcp", "pip", "dip"), "middle": ("abd", "mcp", "pip", "dip"),
           "ring": ("abd", "mcp", "pip", "dip"), "thumb": ("cmc_rot", "cmc_flex", "mcp", "ip")}


def posture(**digits: tuple[float, float, float, float]) -> dict[str, float]:
    """Joint targets from per-digit tuples, e.g. ``posture(index=(0, 1.2, 1.0, 0.5))``."""
    out: dict[str, float] = {}
    for digit, values in digits.items():
        out |= {f"{digit}_{j}": float(v) for j, v in zip(_JOINTS[digit], values, strict=True)}
    return out


def merge(*postures: Posture) -> dict[str, float]:
    """One posture from several (later ones win)."""
    out: dict[str, float] = {}
    for p in postures:
        out |= dict(p)
    return out


# Side grasps (palm vertical). OPEN_SIDE: hand open, thumb turned towards the fingers. POWER:
# closes beyond any object, the torque limits stop it. THUMB_HOOK: the thumb curled round the
# wrist side of an object standing close to the palm (every thumb joint at its upper limit).
OPEN_SIDE: Posture = {"thumb_cmc_rot": 0.8}
POWER: Posture = posture(index=(0.0, 1.3, 1.5, 1.2), middle=(0.0, 1.3, 1.5, 1.2),
                         ring=(0.0, 1.3, 1.5, 1.2), thumb=(1.3, 0.9, 0.8, 0.8))
THUMB_HOOK: Posture = posture(thumb=(-0.1, 1.2, 1.4, 1.5))
RELAXED_RING: Posture = posture(ring=(0.0, 0.3, 0.5, 0.3))

# Water: pads (normal (-0.95, 0, -0.3)) along x 105 -> 62 mm, z 68 -> 50 mm at y -26, 0, 26 mm:
# they pull a bottle standing in front of the fingers towards the wrist.
WATER_PULL: tuple[Posture, ...] = (
    posture(index=(0.047, 0.754, 0.007, 0.953),
            middle=(0.000, 0.754, 0.007, 0.953),
            ring=(-0.047, 0.754, 0.007, 0.953)),
    posture(index=(0.045, 0.795, 0.043, 1.013),
            middle=(0.000, 0.795, 0.043, 1.013),
            ring=(-0.045, 0.795, 0.043, 1.013)),
    posture(index=(0.043, 0.522, 0.958, 0.397),
            middle=(0.000, 0.522, 0.958, 0.397),
            ring=(-0.043, 0.522, 0.958, 0.397)),
    posture(index=(0.042, 0.457, 1.426, 0.001),
            middle=(0.000, 0.458, 1.427, 0.001),
            ring=(-0.042, 0.457, 1.426, 0.001)),
    posture(index=(0.042, 0.483, 1.522, 0.000),
            middle=(0.000, 0.483, 1.522, 0.000),
            ring=(-0.042, 0.483, 1.522, 0.000)),
    posture(index=(0.041, 0.510, 1.600, 0.000),
            middle=(0.000, 0.510, 1.600, 0.000),
            ring=(-0.041, 0.510, 1.600, 0.000)),
)
# Water: pads 40 deg past the far side of the pulled bottle (centre x 25, z 48 mm, radius 33
# mm), 6 mm inside.
WATER_WRAP: Posture = posture(index=(0.062, 1.055, 1.178, 0.037),
                              middle=(0.000, 1.055, 1.178, 0.037),
                              ring=(-0.062, 1.055, 1.178, 0.037))
# Shampoo: pads 50 deg round the far side of its section (centre x 30, z 42 mm, half axes 32
# and 20 mm): 12 mm outside (PRE) and 12 mm inside (WRAP).
SHAMPOO_PRE: Posture = posture(index=(0.027, 1.215, 0.351, 1.090),
                               middle=(0.000, 1.215, 0.352, 1.089),
                               ring=(-0.027, 1.215, 0.351, 1.090))
SHAMPOO_WRAP: Posture = posture(index=(0.070, 0.881, 1.717, 0.063),
                                middle=(0.000, 0.880, 1.717, 0.063),
                                ring=(-0.070, 0.881, 1.717, 0.063))
# Tripods close to the palm: thumb pad on the +x face, index and middle pads on the -x face of
# a bar whose axis runs along y_P at x 45, z 30 mm (brush handle 25 mm wide, pen 11 mm). PRE: 8
# mm outside; GRASP: 5 mm (pen 4 mm) inside; TURN_POS/NEG: the grasp turned by +-30 deg about
# z_P, thumb and fingers moving in opposite directions along the bar (the abduction limits stop
# the real turn at about 17 deg).
BRUSH_PRE: Posture = posture(index=(0.049, 1.570, 1.590, 1.387),
                             middle=(0.000, 1.570, 1.590, 1.387),
                             thumb=(1.162, 0.875, 0.009, 1.068))
BRUSH_GRASP: Posture = posture(index=(0.050, 1.553, 1.717, 1.400),
                               middle=(0.000, 1.553, 1.717, 1.400),
                               thumb=(1.128, 0.688, 0.603, 0.785))
BRUSH_TURN_POS: Posture = posture(index=(0.350, 1.443, 1.750, 1.400),
                                  middle=(0.350, 1.570, 1.645, 1.400),
                                  thumb=(1.190, 1.004, 0.009, 1.435))
BRUSH_TURN_NEG: Posture = posture(index=(-0.350, 1.570, 1.642, 1.400),
                                  middle=(-0.350, 1.449, 1.750, 1.400),
                                  thumb=(1.072, 0.378, 1.400, -0.176))
PEN_PRE: Posture = posture(index=(0.049, 1.570, 1.645, 1.400),
                           middle=(0.000, 1.570, 1.646, 1.400),
                           thumb=(1.145, 0.898, 0.037, 1.113))
PEN_GRASP: Posture = posture(index=(0.053, 1.457, 1.750, 1.400),
                             middle=(0.000, 1.456, 1.750, 1.400),
                             thumb=(1.109, 0.569, 0.978, 0.527))
PEN_TURN_POS: Posture = posture(index=(0.350, 1.351, 1.750, 1.400),
                                middle=(0.350, 1.554, 1.716, 1.400),
                                thumb=(1.168, 1.003, 0.028, 1.500))
PEN_TURN_NEG: Posture = posture(index=(-0.350, 1.561, 1.709, 1.400),
                                middle=(-0.350, 1.357, 1.750, 1.400),
                                thumb=(1.071, 0.458, 1.400, -0.200))
