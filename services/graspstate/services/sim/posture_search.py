"""Offline inverse kinematics of the finger pads: the tool that wrote the grasp postures.

``python -m graspstate.services.sim.posture_search`` solves every grasp posture the scenarios use
and prints them as :mod:`graspstate.services.sim.postures` data lines, so a reader can re-run and
compare. Nothing here runs during a simulation (the postures are plain data there).

Method: ``scipy.optimize.least_squares`` over the joints of the digits involved, with the
project hand's forward kinematics (:class:`~graspstate.common.models.hand.HandModel`, pinocchio),
within the joint limits (less a small margin). Each :class:`Contact` names a hand link, a point on
the object's surface and the surface's outward normal there, all in the palm frame P (m):

- a distal link touches with its domed tip (a sphere of radius r at the dome centre): the dome
  centre goes to ``point + (r - depth) * normal``, i.e. the sphere ``depth`` inside the object,
  and the pad direction (-normal in the link frame) must lie on the pad side of the dome (at most
  ``MAX_PAD_TILT_RAD`` from the link's +z towards its tip);
- any other link (middle or proximal phalanx, metacarpal) touches with the centre line of its
  inner (+z) face, at a free point along the link: that point goes ``depth`` inside, the face
  normal against the surface normal.

``depth`` > 0 puts the targets inside the object, so that the force-limited position actuators
squeeze; ``depth`` < 0 gives a pre-grasp that far outside. A small pull towards a seed posture
chooses among the redundant solutions.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from graspstate.common.frames import matrix_from_rpy
from graspstate.common.models.hand import DEFAULT_HAND_URDF, HandModel
from graspstate.services.sim import postures as pz

F64 = NDArray[np.float64]
DIGIT_JOINTS = {"index": ("abd", "mcp", "pip", "dip"), "middle": ("abd", "mcp", "pip", "dip"),
                "ring": ("abd", "mcp", "pip", "dip"),
                "thumb": ("cmc_rot", "cmc_flex", "mcp", "ip")}
MAX_PAD_TILT_RAD = np.radians(60.0)  # dome contacts from the pad (0) towards the tip (90 deg)
LIMIT_MARGIN_RAD = 0.03
SEED_WEIGHT = 0.002  # m of residual per rad away from the seed


@dataclass(frozen=True)
class Contact:
    """A pad of hand link ``link`` on the object: surface point and outward normal in P (m)."""

    link: str
    point_P: tuple[float, float, float]
    normal_P: tuple[float, float, float]


def _digit(link: str) -> str:
    return link.split("_")[0]


class PadSolver:
    """IK of pads on contact points for one hand (see the module docstring)."""

    def __init__(self, hand: HandModel) -> None:
        self.hand = hand
        self.ws = hand.new_workspace()

    def _pad_geometry(self, link: str) -> tuple[int, F64, float, float]:
        """(link index, dome centre in F (m), dome radius or half thickness (m), length (m))."""
        i = self.hand.link_index(link)
        v = self.hand.links[i].vertices_F[0]
        half = float(v[:, 2].max())
        return i, np.array([v[:, 0].max() - half, 0.0, 0.0]), half, float(v[:, 0].max())

    def residual(self, q: F64, contacts: Sequence[Contact], depth_m: float) -> F64:
        """Pad errors (m, and unitless normal errors scaled by 10 mm) at joint vector ``q``."""
        X = self.hand.link_poses(q, self.ws)
        out: list[float] = []
        for c in contacts:
            i, centre_F, r, length = self._pad_geometry(c.link)
            p, n = np.asarray(c.point_P, float), np.asarray(c.normal_P, float)
            R, t = X[i, :3, :3], X[i, :3, 3]
            if c.link.endswith("_distal"):
                target = p + (r - depth_m) * n
                out += list(R @ centre_F + t - target)
                d_F = -R.T @ n  # pad direction in the link frame
                tilt = float(np.arctan2(d_F[0], d_F[2]))
                out += [0.01 * max(0.0, tilt - MAX_PAD_TILT_RAD), 0.01 * max(0.0, -tilt - 0.2),
                        0.01 * d_F[1]]
            else:
                target = p - depth_m * n
                z = R[:, 2]
                face0 = R @ np.array([0.0, 0.0, r]) + t  # inner face, at the joint end
                s = float(np.clip((target - face0) @ R[:, 0], 0.3 * length, 0.8 * length))
                out += list(face0 + s * R[:, 0] - target)
                out += list(0.01 * (z + n))
        return np.asarray(out)

    def solve(self, contacts: Sequence[Contact], depth_m: float, seed: Mapping[str, float],
              fixed: Mapping[str, float] | None = None) -> dict[str, float]:
        """Joint targets (rad) of the digits carrying ``contacts``; ``fixed`` joints stay put."""
        hand = self.hand
        digits = sorted({_digit(c.link) for c in contacts})
        names = [f"{d}_{j}" for d in digits for j in DIGIT_JOINTS[d]]
        fixed = dict(fixed or {})
        free = [n for n in names if n not in fixed]
        idx = [hand.joint_names.index(n) for n in free]
        lo = hand.q_lower[idx] + LIMIT_MARGIN_RAD
        hi = hand.q_upper[idx] - LIMIT_MARGIN_RAD
        q0 = np.zeros(hand.nq)
        for n, v in {**seed, **fixed}.items():
            q0[hand.joint_names.index(n)] = v
        s0 = np.clip(q0[idx], lo, hi)

        def f(s: F64) -> F64:
            q = q0.copy()
            q[idx] = s
            return np.r_[self.residual(q, contacts, depth_m), SEED_WEIGHT * (s - s0)]

        best = least_squares(f, s0, bounds=(lo, hi), x_scale=0.1)
        return {n: float(v) for n, v in zip(free, best.x, strict=True)} | {
            n: float(fixed[n]) for n in names if n in fixed}

    def error_m(self, posture: Mapping[str, float], contacts: Sequence[Contact],
                depth_m: float) -> float:
        """Largest pad position error (m) of ``posture`` for ``contacts``."""
        q = np.array([posture.get(n, 0.0) for n in self.hand.joint_names])
        r = self.residual(q, contacts, depth_m)
        return max(float(np.linalg.norm(r[6 * k:6 * k + 3])) for k in range(len(contacts)))


# ---------------------------------------------------------------------------------------------
# The contact sets of the scenarios (object poses from postures.py, in P)
# ---------------------------------------------------------------------------------------------

def _turned(contacts: Sequence[Contact], centre: F64, angle_rad: float) -> list[Contact]:
    """``contacts`` turned by ``angle_rad`` about the axis z_P through ``centre`` (P, m)."""
    R = matrix_from_rpy([0.0, 0.0, angle_rad])
    return [Contact(c.link, tuple(R @ (np.asarray(c.point_P) - centre) + centre),
                    tuple(R @ np.asarray(c.normal_P))) for c in contacts]


def bar_tripod(centre: tuple[float, float, float], half_width_m: float,
               elevation_rad: float = 0.0) -> list[Contact]:
    """Thumb pad on the -x side, index and middle pads on the +x side of a bar along y_P through
    ``centre`` (P, m); contacts raised by ``elevation_rad`` towards the palm (-z_P) from the
    bar's equator (round bars), at the digits' y: index -12 mm, middle +12 mm from the centre."""
    c = np.asarray(centre, float)
    ce, se = np.cos(elevation_rad), np.sin(elevation_rad)
    out = []
    for link, side, dy in (("thumb_distal", -1.0, 0.0), ("index_distal", 1.0, -0.012),
                           ("middle_distal", 1.0, 0.012)):
        n = np.array([side * ce, 0.0, -se])
        out.append(Contact(link, tuple(c + half_width_m * n + [0.0, dy, 0.0]), tuple(n)))
    return out


def cylinder_wrap(centre_xz: tuple[float, float], radius_m: float,
                  links_angles: Sequence[tuple[str, float, float]]) -> list[Contact]:
    """Contacts round a cylinder whose axis runs along y_P through ``(x, z)`` (P, m): for each
    ``(link, angle, y)``, the surface point at ``angle`` (rad, from +x_P towards +z_P) and height
    ``y`` (m)."""
    out = []
    for link, a, y in links_angles:
        n = np.array([np.cos(a), 0.0, np.sin(a)])
        out.append(Contact(link, (centre_xz[0] + radius_m * n[0], y,
                                  centre_xz[1] + radius_m * n[2]), tuple(n)))
    return out


PEN_RADIUS_M = 0.0055
BRUSH_HALF_WIDTH_M = 0.0125
WATER_RADIUS_M = 0.0325
TURN_RAD = {"brush": np.radians(25.0), "pen": np.radians(20.0)}
# Pen: contacts 10 deg above the equator (the lowest that keeps the domes off the table at
# the pick; higher ones squeeze the pen out of the grasp), 12 mm inside (both fingers
# press even with the pen placed 10 mm off and turned 15 deg on the table).
PEN_ELEVATION_RAD = np.radians(10.0)
GRASP_DEPTH_M = {"brush": 0.004, "pen": 0.012}


def solve_all(hand: HandModel | None = None) -> dict[str, dict[str, float]]:
    """Every posture :mod:`postures` holds that was found by IK, by its name there."""
    solver = PadSolver(hand or HandModel.from_urdf(DEFAULT_HAND_URDF))
    out: dict[str, dict[str, float]] = {}
    seed = pz.TRIPOD_SEED
    for name, centre, half, elev in (("PEN", pz.PEN_CENTRE_P, PEN_RADIUS_M, PEN_ELEVATION_RAD),
                                     ("BRUSH", pz.BRUSH_CENTRE_P, BRUSH_HALF_WIDTH_M, 0.0)):
        grip = bar_tripod(centre, half, elev)
        depth = GRASP_DEPTH_M[name.lower()]
        out[f"{name}_PRE"] = solver.solve(grip, -0.010, seed)
        out[f"{name}_GRASP"] = solver.solve(grip, depth, out[f"{name}_PRE"])
        turn = TURN_RAD[name.lower()]
        for sign, tag in ((1.0, "POS"), (-1.0, "NEG")):
            out[f"{name}_TURN_{tag}"] = solver.solve(
                _turned(grip, np.asarray(centre), sign * turn), depth, out[f"{name}_GRASP"])
    # Power grasps: the thumb's proximal link on the wrist side of a bottle standing against
    # the palm (axis along y_P, centre x, z from postures.py) and its distal link over the
    # bottle's wrist-side top quadrant, opposing the fingers.
    wx, wz = pz.WATER_CENTRE_XZ_P
    y = pz.THUMB_WRAP_Y_P
    thumb = cylinder_wrap((wx, wz), WATER_RADIUS_M, (("thumb_proximal", np.radians(150.0), y),
                                                     ("thumb_distal", np.radians(90.0), y)))
    out["THUMB_WRAP"] = solver.solve(thumb, 0.006, pz.THUMB_WRAP_SEED)
    # The same contacts for the water bottle as water() grasps it (further out from the wrist).
    thumb = cylinder_wrap(pz.WATER_GRASP_CENTRE_XZ_P, WATER_RADIUS_M,
                          (("thumb_proximal", np.radians(150.0), y),
                           ("thumb_distal", np.radians(90.0), y)))
    out["THUMB_WATER"] = solver.solve(thumb, 0.006, pz.THUMB_WRAP_SEED)
    return out


def format_posture(name: str, p: Mapping[str, float]) -> str:
    """``postures.py`` lines: ``NAME: Posture = posture(index=(...), ...)``, a digit a line."""
    digits = sorted({k.split("_")[0] for k in p}, key=list(DIGIT_JOINTS).index)
    parts = []
    for d in digits:
        vals = ", ".join(f"{p.get(f'{d}_{j}', 0.0):.3f}" for j in DIGIT_JOINTS[d])
        parts.append(f"{d}=({vals})")
    head = f"{name}: Posture = posture("
    pad = " " * len(head)
    return head + f",\n{pad}".join(parts) + ")"


def main() -> int:
    hand = HandModel.from_urdf(DEFAULT_HAND_URDF)
    for name, p in solve_all(hand).items():
        print(format_posture(name, p))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
