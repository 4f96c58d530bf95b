"""``graspstate models [--json] [--hand URDF] [--object NAME|DIR ...]``: load the hand and every
object in both pinocchio/coal (the estimator's view) and MuJoCo (the simulator's view), and
summarise them.

A model that fails to load in either is reported with the reason and the command exits 1. Where
MuJoCo is not installed (a robot or vision PC: the ``sim`` extra), only the estimator's view is
checked and the report says so (``"mujoco": null``, MuJoCo fields null).

``graspstate models add-object NAME --mesh FILE [--scale S] [--tags FILE.yaml] [--out DIR]
[--coacd KEY=VALUE ...]``: check a mesh, decompose it and write an object folder
(:mod:`graspstate.common.models.object_import`; ``docs/own_object.md``). Progress of its three
steps on stderr; a summary (or ``--json``) on stdout; an unusable input exits 2 with one line
``error: ...`` naming the problem.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from graspstate.common.log import get_logger
from graspstate.common.models.hand import HandModel, resolve_hand_urdf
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
    parser.add_argument("--hand", default=None, metavar="URDF|NAME",
                        help="hand URDF or shipped hand name (default: the project hand)")
    parser.add_argument("--object", action="append", default=None, metavar="NAME|DIR",
                        help="summarise this object (a shipped name, an object folder or an "
                             "added object's name; repeatable) instead of the shipped ones")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    sub = parser.add_subparsers(dest="action", metavar="ACTION")
    add = sub.add_parser(
        "add-object", help="check a mesh, decompose it (coacd, cached), write an object folder",
        description="Check a triangle mesh (watertight, consistent winding, plausible size), "
        "put it into the object frame O, decompose it into convex pieces with coacd (cached) and "
        "write the object folder the loaders read (docs/own_object.md).")
    add.add_argument("name", metavar="NAME", help="the object's name (letters, digits, _ . -)")
    add.add_argument("--mesh", type=Path, required=True, metavar="FILE",
                     help="the mesh: .obj, .stl or .ply")
    add.add_argument("--scale", type=float, default=1.0, metavar="S",
                     help="metres per file unit (0.001 for a mesh in mm; default 1)")
    add.add_argument("--tags", type=Path, default=None, metavar="FILE.yaml",
                     help="AprilTags on the object (docs/own_object.md for the format)")
    add.add_argument("--out", type=Path, default=None, metavar="DIR",
                     help="the object folder to write (default: the user data dir, "
                          "$GRASPSTATE_DATA/objects/NAME)")
    add.add_argument("--coacd", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
                     help="coacd parameters, e.g. threshold=0.02 (default: the project's)")
    add.add_argument("--mass", type=float, default=None, metavar="KG",
                     help="mass (default: the volume at 1000 kg/m^3)")
    add.add_argument("--friction", type=float, default=None, metavar="MU",
                     help="friction coefficient (default 0.5)")
    add.add_argument("--axes", choices=("principal", "mesh"), default="principal",
                     help="O's axes: the solid's principal axes (default) or the mesh's own, "
                          "each ordered by extent (z the longest)")
    add.add_argument("--cache", type=Path, default=None, metavar="DIR",
                     help="the convex-piece cache (default $XDG_CACHE_HOME/graspstate/coacd)")
    add.add_argument("--force", action="store_true", help="replace an existing object folder")
    add.add_argument("--json", action="store_true", default=argparse.SUPPRESS,
                     help="print one JSON object (what was written)")


def hand_summary(urdf: Path) -> dict[str, Any]:
    """Hand facts from pinocchio/coal and, if installed, from MuJoCo (joints must agree)."""
    t0 = time.perf_counter()
    hand = HandModel.from_urdf(urdf)
    bodies: int | None = None
    geoms: int | None = None
    mujoco = _mujoco()
    if mujoco is not None:
        from graspstate.services.sim.scene import hand_spec  # any URDF, as the simulator reads it

        model = hand_spec(hand).compile()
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
    if getattr(args, "action", None) == "add-object":
        return run_add_object(args)
    from graspstate.common.models.hand import DEFAULT_HAND_URDF
    from graspstate.common.models.objects import OBJECT_NAMES

    mujoco = _mujoco()
    report: dict[str, Any] = {"hand": None, "objects": [], "errors": [],
                              "mujoco": None if mujoco is None else mujoco.__version__}
    try:
        report["hand"] = hand_summary(DEFAULT_HAND_URDF if args.hand is None
                                      else resolve_hand_urdf(args.hand, files_first=True))
    except Exception as exc:  # report every model, whatever fails
        report["errors"].append(f"hand: {exc}")
    for name in args.object or OBJECT_NAMES:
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


def run_add_object(args: argparse.Namespace) -> int:
    """``graspstate models add-object``: 0 on success, 2 (one ``error:`` line) when an input is
    unusable or a package of the ``models`` extra is missing."""
    from graspstate.common.progress import Progress

    try:
        from graspstate.common.models import object_import as oi
    except ModuleNotFoundError as exc:  # coacd, manifold3d or trimesh: the models extra
        print(f"error: graspstate models add-object needs `{exc.name}`, which is not installed "
              "(pip install 'graspstate[models]')", file=sys.stderr)
        return 2
    try:
        coacd = oi.parse_coacd_options(args.coacd)
        with Progress(f"add-object {args.name}", total=3) as bar:
            added = oi.add_object(
                args.name, args.mesh, scale=args.scale, tags=args.tags, out=args.out,
                mass_kg=args.mass, friction=oi.DEFAULT_FRICTION if args.friction is None
                else args.friction, axes=args.axes, coacd=coacd, force=args.force,
                cache_dir=args.cache, step=lambda detail: bar.advance(detail=detail))
    except oi.ObjectImportError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as exc:  # trimesh for .stl/.ply
        print(f"error: reading {args.mesh.suffix} meshes needs `{exc.name}`, which is not "
              "installed (pip install 'graspstate[models]')", file=sys.stderr)
        return 2
    summary = {
        "name": added.name, "directory": str(added.directory), "pieces": added.pieces,
        "volume_cm3": round(added.volume_m3 * 1e6, 2),
        "pieces_volume_cm3": round(added.pieces_volume_m3 * 1e6, 2),
        "extent_mm": [round(float(e) * 1e3, 1) for e in added.extent_O_m],
        "mass_kg": added.mass_kg, "friction": added.friction, "tags": added.tags,
        "cache_hit": added.cache_hit, "cache_file": str(added.cache_file),
        "decompose_s": round(added.decompose_s, 2), "X_MO": np.round(added.X_MO, 9).tolist(),
        "warnings": list(added.warnings),
    }
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    extent = " x ".join(f"{e:.1f}" for e in summary["extent_mm"])
    print(f"object {added.name}: {added.directory}")
    print(f"  {extent} mm, {summary['volume_cm3']:.1f} cm3, {added.mass_kg:g} kg, "
          f"friction {added.friction:g}, {added.tags} tags")
    print(f"  {added.pieces} convex piece{'' if added.pieces == 1 else 's'} "
          f"({summary['pieces_volume_cm3']:.1f} cm3; "
          + ("from the cache" if added.cache_hit else f"coacd {added.decompose_s:.1f} s")
          + f"; {added.cache_file})")
    if not np.allclose(added.X_MO, np.eye(4)):
        print("  frame O differs from the mesh file's (X_MO in object.json, source)")
    use = added.name if added.directory == oi.default_out(added.name) else str(added.directory)
    print(f"  use it: --object {use}")
    return 0
