"""``graspstate models [--json] [--hand URDF]``: load the hand and every object in both
pinocchio/coal (the estimator's view) and MuJoCo (the simulator's view), and summarise them.

A model that fails to load in either is reported with the reason and the command exits 1. Where
MuJoCo is not installed (a robot or vision PC: the ``sim`` extra), only the estimator's view is
checked and the report says so (``"mujoco": null``, MuJoCo fields null).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from graspstate.common.log import get_logger
from graspstate.common.models.hand import HandModel
from graspstate.common.models.objects import ObjectModel

log = get_logger("models")


def _mujoco() -> ModuleType | None:
    """The mujoco module, or None where the sim extra is not installed."""
    try:
        import mujoco
    except ModuleNotFoundError:
        return None
    return mujoco


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--hand", type=Path, default=None,
                        help="hand URDF (default: the project hand)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def hand_summary(urdf: Path) -> dict[str, Any]:
    """Hand facts from pinocchio/coal and, if installed, from MuJoCo (joints must agree)."""
    t0 = time.perf_counter()
    hand = HandModel.from_urdf(urdf)
    bodies: int | None = None
    geoms: int | None = None
    mujoco = _mujoco()
    if mujoco is not None:
        model = mujoco.MjSpec.from_file(str(urdf)).compile()
        mj_joints = [model.joint(i).name for i in range(model.njnt)
                     if model.jnt_type[i] != mujoco.mjtJoint.mjJNT_FREE]
        if sorted(mj_joints) != sorted(hand.joint_names):
            raise ValueError(f"{urdf}: MuJoCo joints {mj_joints} differ from pinocchio's "
                             f"{list(hand.joint_names)}")
        bodies, geoms = int(model.nbody - 1), int(model.ngeom)
    return {
        "urdf": str(urdf),
        "name": hand.name,
        "joints": list(hand.joint_names),
        "links": [link.name for link in hand.links],
        "convex_pieces": int(sum(len(link.shapes) for link in hand.links)),
        "mujoco_bodies": bodies,
        "mujoco_geoms": geoms,
        "load_s": round(time.perf_counter() - t0, 3),
    }


def _mujoco_geoms(mujoco: ModuleType, obj: ObjectModel) -> int:
    """Geoms of the object's convex pieces compiled by MuJoCo as mesh geoms on one free body."""
    spec = mujoco.MjSpec()
    body = spec.worldbody.add_body(name=obj.name)
    body.add_freejoint()
    for i, piece in enumerate(obj.pieces):
        name = f"{obj.name}_piece{i:02d}"
        spec.add_mesh(name=name, uservert=np.asarray(piece.vertices_O, float).ravel().tolist())
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name)
    return int(spec.compile().ngeom)


def object_summary(name: str) -> dict[str, Any]:
    """Object facts from the loader/coal and, if installed, from MuJoCo."""
    t0 = time.perf_counter()
    obj = ObjectModel.load(name)
    mujoco = _mujoco()
    geoms = None if mujoco is None else _mujoco_geoms(mujoco, obj)
    extent = np.ptp(np.asarray(obj.mesh_vertices), axis=0)
    return {
        "name": obj.name,
        "parts": [p.name for p in obj.parts],
        "convex_pieces": len(obj.pieces),
        "piece_vertices": int(sum(len(p.vertices_O) for p in obj.pieces)),
        "volume_cm3": round(obj.volume_m3 * 1e6, 1),
        "extent_mm": [round(float(v) * 1e3, 1) for v in extent],
        "mass_kg": obj.mass_kg,
        "tags": [{"family": t.family, "id": t.tag_id, "size_mm": round(t.size_m * 1e3, 1)}
                 for t in obj.tags],
        "mujoco_geoms": geoms,
        "load_s": round(time.perf_counter() - t0, 3),
    }


def run(args: argparse.Namespace) -> int:
    from graspstate.common.models.hand import DEFAULT_HAND_URDF
    from graspstate.common.models.objects import OBJECT_NAMES

    mujoco = _mujoco()
    report: dict[str, Any] = {"hand": None, "objects": [], "errors": [],
                              "mujoco": None if mujoco is None else mujoco.__version__}
    try:
        report["hand"] = hand_summary(args.hand or DEFAULT_HAND_URDF)
    except Exception as exc:  # report every model, whatever fails
        report["errors"].append(f"hand: {exc}")
    for name in OBJECT_NAMES:
        try:
            report["objects"].append(object_summary(name))
        except Exception as exc:
            report["errors"].append(f"object {name}: {exc}")
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        _print_table(report)
    return 1 if report["errors"] else 0


def _print_table(report: dict[str, Any]) -> None:
    hand = report["hand"]
    if hand:
        print(f"hand {hand['name']} ({hand['urdf']})")
        mj = ("MuJoCo not installed (the sim extra)" if report["mujoco"] is None else
              f"MuJoCo: {hand['mujoco_bodies']} bodies, {hand['mujoco_geoms']} geoms")
        print(f"  {len(hand['joints'])} joints, {len(hand['links'])} links with geometry, "
              f"{hand['convex_pieces']} convex pieces; {mj}")
        print(f"  joints: {', '.join(hand['joints'])}")
    print(f"{'object':<9} {'parts':<22} {'pieces':>6} {'volume cm3':>10} {'mass kg':>8} "
          f"{'extent mm':<20} tags")
    for o in report["objects"]:
        tags = ", ".join(f"{t['family']}#{t['id']} {t['size_mm']}mm" for t in o["tags"]) or "-"
        extent = "x".join(f"{v:.0f}" for v in o["extent_mm"])
        print(f"{o['name']:<9} {','.join(o['parts']):<22} {o['convex_pieces']:>6} "
              f"{o['volume_cm3']:>10.1f} {o['mass_kg']:>8.3f} {extent:<20} {tags}")
    for err in report["errors"]:
        print(f"error: {err}")
