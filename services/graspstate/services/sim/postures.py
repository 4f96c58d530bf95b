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


# Side grasps (palm vertical). OPEN_SIDE: hand open, the thumb lying in the palm plane
# (out of the way of a bottle at the palm). POWER (fingers only): closes beyond any object,
# the torque limits stop it. RELAXED_RING: the ring finger curled a little, clear of a
# tripod's object.
OPEN_SIDE: Posture = {}
POWER: Posture = posture(index=(0.0, 1.3, 1.5, 1.2), middle=(0.0, 1.3, 1.5, 1.2),
                         ring=(0.0, 1.3, 1.5, 1.2))
RELAXED_RING: Posture = posture(ring=(0.0, 0.3, 0.5, 0.3))

# Ketchup (hand-tuned in simulation, not by IK: the bottle is an oval 65 x 50 mm standing 12 mm
# off the palm, its cap 30 mm across level with the thumb). PRE: the fingers half curled in front
# of its +x side, not touching (the fingers then close to POWER). THUMB_BACK: the thumb swung
# in front of the palm but bent back towards the wrist (clear of the cap however the bottle has
# slid); THUMB_CAP: its metacarpal pressed on the cap's wrist side, the tip curled round it.
KETCHUP_PRE: Posture = posture(index=(0.0, 0.6, 0.8, 0.2), middle=(0.0, 0.6, 0.8, 0.2),
                               ring=(0.0, 0.6, 0.8, 0.2))
THUMB_BACK: Posture = posture(thumb=(1.5, -0.5, 0.0, 0.0))
THUMB_CAP: Posture = posture(thumb=(1.6, 0.0, 0.8, 0.8))

# Power-grasp thumb, solved by posture_search: a bottle of radius 32.5 mm standing against the
# palm, axis along y_P through x 33, z 47 mm (WATER_CENTRE_XZ_P); thumb proximal face at 150 deg
# and the distal dome at 90 deg round it (from +x_P towards +z_P) at y -50 mm, 6 mm inside.
THUMB_WRAP: Posture = posture(thumb=(1.475, -0.375, 1.001, 0.947))

# Water: pads (normal (-0.95, 0, -0.3)) along x 105 -> 62 mm, z 68 -> 50 mm at y -26, 0, 26 mm:
# they pull a bottle standing in front of the fingers towards the wrist (the finger geometry is
# that of the earlier hand; only the thumb changed).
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
# Water grasp (tuned in simulation, not by IK): the pull stops halfway between WATER_PULL[2]
# and [3] (the bottle some 45 mm out from the wrist end, clear of the thumb's swing); the
# fingers let go back to WATER_RELEASE (= WATER_PULL[1]) while the thumb swings in bent back
# (THUMB_BACK) and the arm brings the palm WATER_PALM_APPROACH_M (along +z_P) onto the bottle;
# then the fingers close to POWER and the thumb wraps (THUMB_WATER).
WATER_PULL_STOP = 2.5  # index into WATER_PULL (fractions blend two postures)
WATER_RELEASE: Posture = WATER_PULL[1]
WATER_PALM_APPROACH_M = 0.024
# THUMB_WATER, solved by posture_search like THUMB_WRAP but for the bottle against the palm at
# x 45, z 45 mm (WATER_GRASP_CENTRE_XZ_P).
THUMB_WATER: Posture = posture(thumb=(1.472, -0.077, 0.738, 1.032))
# Shampoo (tuned in simulation, not by IK: the bottle stands 13 mm off the palm, its section's
# -x end some 15 mm out from the thumb's CMC joint). THUMB_FOLD: the thumb bent back in the palm
# plane first, so that its swing in front of the palm (to THUMB_BACK) clears the bottle however
# it stands. PRE: the fingers half curled in front of its +x end, not touching. GRASP (closes
# inside the bottle, the torque limits stop it) and THUMB (pressing its -x end towards the
# fingers) close together: the middle phalanges take the bottle's +x end and the fingertips its
# far side, against the thumb, the palm left free (the fingers closing alone pull it onto the
# palm).
SHAMPOO_THUMB_FOLD: Posture = posture(thumb=(0.0, -0.5, 0.0, 0.0))
SHAMPOO_PRE: Posture = posture(index=(0.05, 0.5, 0.6, 0.3), middle=(0.0, 0.5, 0.6, 0.3),
                               ring=(-0.05, 0.5, 0.6, 0.3))
SHAMPOO_GRASP: Posture = posture(index=(0.05, 1.0, 1.05, 0.6), middle=(0.0, 1.0, 1.05, 0.6),
                                 ring=(-0.05, 1.0, 1.05, 0.6))
SHAMPOO_THUMB: Posture = posture(thumb=(1.5, 0.3, 0.3, 0.0))  # its tip kept off the tag

# Fingertip tripods, solved by posture_search (bar_tripod): the thumb dome on the -x side, the
# index and middle domes on the +x side of a bar along y_P, index 12 mm towards -y and middle 12
# mm towards +y of the centre. PRE: 10 mm outside; GRASP: 4 mm inside; TURN_POS/NEG: the grasp
# turned about z_P through the centre (brush +-25 deg, pen +-20 deg): the index and middle pads
# move in x in opposite directions, the thumb in y against them.
# Pen (radius 5.5 mm) at PEN_CENTRE_P (x 82, y -14, z 78 mm), contacts 10 deg above its equator
# (towards the palm: the lowest that keeps the fingertip domes off the table), GRASP and
# TURN_POS/NEG 12 mm inside (not 4), so that all three pads press on a pen lying up to 10 mm off
# and turned; the pads of TURN_POS/NEG fall short of their points (the fingers' reach).
PEN_PRE: Posture = posture(index=(0.043, 0.938, 0.030, 0.153),
                           middle=(-0.033, 0.938, 0.030, 0.152),
                           thumb=(2.024, 0.055, 1.044, -0.270))
PEN_GRASP: Posture = posture(index=(0.035, 1.002, 0.355, 0.344),
                             middle=(-0.050, 1.002, 0.354, 0.343),
                             thumb=(2.001, 0.686, 0.041, -0.033))
PEN_TURN_POS: Posture = posture(index=(0.090, 1.017, 0.251, 0.271),
                                middle=(-0.027, 0.998, 0.452, 0.406),
                                thumb=(1.987, 0.720, 0.001, -0.083))
PEN_TURN_NEG: Posture = posture(index=(0.002, 0.998, 0.453, 0.407),
                                middle=(-0.099, 1.019, 0.246, 0.267),
                                thumb=(2.016, 0.699, 0.002, -0.002))
# Brush handle (25 mm across the grip) at BRUSH_CENTRE_P (x 60, y -14, z 78 mm), flat faces: at
# x 72 the fingers were nearly straight (PIP 0.1 rad), at x 60 they curl (PIP ~0.5 rad), so that
# the middle phalanges clear the handle's palm-side corners and the pads still reach it with the
# handle placed up to 10 mm off (the thumb's MCP is at its limit: the pads land within 1.5 mm of
# their points in GRASP, 3 mm in PRE and TURN_POS).
BRUSH_PRE: Posture = posture(index=(0.038, 1.062, 0.118, 0.176),
                             middle=(-0.043, 1.073, 0.090, 0.194),
                             thumb=(1.997, -0.528, 1.170, 0.578))
BRUSH_GRASP: Posture = posture(index=(0.030, 1.019, 0.485, 0.387),
                               middle=(-0.059, 1.024, 0.464, 0.421),
                               thumb=(1.997, -0.279, 1.170, 0.129))
BRUSH_TURN_POS: Posture = posture(index=(0.294, 1.007, 0.414, 0.349),
                                  middle=(0.213, 1.053, 0.555, 0.468),
                                  thumb=(1.893, -0.234, 1.170, 0.097))
# BRUSH_TURN_NEG: solved for completeness; brush() does not use it (turning past the grasp the
# other way drops the brush).
BRUSH_TURN_NEG: Posture = posture(index=(-0.254, 1.044, 0.567, 0.429),
                                  middle=(-0.310, 1.012, 0.379, 0.371),
                                  thumb=(2.092, -0.225, 1.076, 0.093))

# ----- object placements the IK postures were solved for (P, m) and the IK seeds ------------
PEN_CENTRE_P = (0.082, -0.014, 0.078)
BRUSH_CENTRE_P = (0.060, -0.014, 0.078)
WATER_CENTRE_XZ_P = (0.033, 0.047)
WATER_GRASP_CENTRE_XZ_P = (0.045, 0.045)
THUMB_WRAP_Y_P = -0.050
TRIPOD_SEED: Posture = posture(index=(-0.03, 1.0, 0.5, 0.3), middle=(-0.12, 1.1, 0.4, 0.3),
                               thumb=(1.95, 0.3, 0.3, 0.0))
THUMB_WRAP_SEED: Posture = posture(thumb=(1.3, 0.6, 0.5, 0.5))
