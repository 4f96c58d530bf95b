"""``graspstate bench [--json] [--steps N] [--object NAME] [--hand URDF] [--recording R.mcap]
[--apriltag-recording R.mcap] [--recordings DIR]``.

Times, in one run (compare the ratios; the machine is shared):

- one fusion step (``GraspEKF.step``, ``joints+torque``, every joint state fused) of the hand on
  an object (default: the shampoo, the most convex pieces) at the synthetic palm grasp of
  :func:`~graspstate.common.grasp_synthesis.palm_grasp`, and its parts: contacts (GJK with the
  forward kinematics and Jacobians inside), of which forward kinematics + Jacobians, the torque
  stage, and the EKF linear algebra (predict + update);
- the offline replay speed (x real time) of ``joints+torque`` on a recording (``--recording``,
  default the first in the recordings folder, else a synthetic one);
- the AprilTag feature path per camera image (decoding, detection, matching to the model's tags;
  ``--apriltag-recording``, default ``ketchup.mcap`` in the recordings folder; skipped without
  OpenCV, the vision extra);
- on the same recording, extracted features per image (``--apriltag-recording``'s images):
  rendering the virtual view and matching it, at the true pose moved by 5 mm / 3 deg;
- on the same recording, fusing a feature set that arrives ``LATE_MS`` (300 ms) after its
  capture: ``GraspEKF.fuse_features`` in ``joints+torque+apriltag``, the rollback and the re-run
  of every later joint state included (median, p99, and the events re-run per set), with the
  joint states as recorded and resampled at 1 kHz (:func:`upsampled`);
- on the same recording, joint_state -> estimate over Zenoh with kinematics, torque and fusion
  as their own processes, at 200 Hz and 1 kHz (``--pipeline-seconds`` each; 0 skips it):
  :mod:`graspstate.cli.bench_pipeline`.

The recordings folder: ``--recordings``, else ``$GRASPSTATE_RECORDINGS``, else ``./recordings``.
Statistics are medians and p99 (:func:`graspstate.common.timing.latency_stats`). Targets
(reported, not enforced): step p99 <= 1 ms, replay >= 20x real time, AprilTag <= 15 ms per
640x480 image.
"""

from __future__ import annotations

import argparse
import importlib.util
import itertools
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspstate.common import realtime
from graspstate.common.estimation import ekf
from graspstate.common.estimation.config import EkfConfig
from graspstate.common.estimation.contacts import broad_phase, contacts_from_gjk
from graspstate.common.estimation.estimator import GraspEKF, Mode
from graspstate.common.evaluation import evaluate_recording
from graspstate.common.grasp_synthesis import (
    GraspFixture,
    grid_touching_state,
    joint_stream,
    palm_grasp,
    scene_init,
    write_synthetic_recording,
)
from graspstate.common.messages import Image, JointState, SceneInit
from graspstate.common.models.hand import DEFAULT_HAND_URDF, HandModel, resolve_hand_urdf
from graspstate.common.models.objects import ObjectModel
from graspstate.common.recording import RecordingError, RecordingReader
from graspstate.common.resources import recordings_dir
from graspstate.common.timing import latency_stats


def _scene(hand: HandModel, obj: ObjectModel, X_PO_init: NDArray[np.float64]) -> SceneInit:
    return scene_init(hand.urdf_path, obj.directory, list(hand.joint_names), X_PO_init,
                      scenario="bench")


def time_fusion_steps(hand: HandModel, obj: ObjectModel, fx: GraspFixture, steps: int = 2000,
                      rate_hz: float = 1000.0, config: EkfConfig | None = None) -> dict[str, Any]:
    """Median and p99 (us) of one fusion step and of its parts (see the module docstring);
    every joint state is fused (``update_rate_hz`` None), one update iteration unless
    ``config`` says otherwise."""
    cfg = (config or EkfConfig(iterations=1)).replace(update_rate_hz=None)
    stream = joint_stream(hand, fx, steps + 1, rate_hz)
    f = GraspEKF(hand, obj, _scene(hand, obj, fx.X_PO), Mode.JOINTS_TORQUE, cfg,
                 contact_messages=False)
    f.step(stream[0])
    realtime.freeze_heap()  # as the services do once loaded (graspstate.common.realtime)
    total, contacts, kin, torque, linalg, n_used = [], [], [], [], [], []
    ws = hand.new_workspace()
    clock = time.perf_counter
    for prev, js in itertools.pairwise(stream):
        state = f.state
        assert state is not None
        q = np.asarray(js.q_rad) - state.bias_rad
        tau = np.asarray(js.tau_Nm)
        t0 = clock()
        cands = contacts_from_gjk(hand, ws, obj, state.X_PO, q, max_distance_m=cfg.max_distance_m)
        t1 = clock()
        hand.link_poses(q, ws)
        hand.point_jacobians(ws, cands.link_index, cands.c_f_P)  # as contacts_from_gjk does
        t2 = clock()
        used, _ = f.select_contacts(cands, tau)
        t3 = clock()
        dt = (js.stamp_ns - prev.stamp_ns) * 1e-9
        q_dot = (np.asarray(js.q_rad) - np.asarray(prev.q_rad)) / dt
        prior = ekf.predict(state, q_dot, dt, used, cfg)
        ekf.update(prior, used, cfg, at=state.with_covariance_of(prior))
        t4 = clock()
        f.step(js)
        t5 = clock()
        contacts.append(t1 - t0)
        kin.append(t2 - t1)
        torque.append(t3 - t2)
        linalg.append(t4 - t3)
        total.append(t5 - t4)
        n_used.append(len(used))
    return {"step": latency_stats(total), "contacts": latency_stats(contacts),
            "kinematics_jacobians": latency_stats(kin), "torque": latency_stats(torque),
            "ekf_linalg": latency_stats(linalg), "steps": steps, "iterations": cfg.iterations,
            "candidates": len(fx.cands), "contacts_used_mean": round(float(np.mean(n_used)), 2),
            "fusion_rate": f.stats.fused}


def time_apriltag_detection(path: Path, max_images: int = 250) -> dict[str, Any]:
    """Median and p99 (ms) per camera image of the recording ``path`` (up to ``max_images``) of
    the AprilTag feature path: JPEG decoding, detection (``TagFeatureConfig``: tag36h11, quads on
    the image decimated by 1.5) and matching to the object's tags
    (:class:`~graspstate.common.vision.tag_features.TagFeatureExtractor`), with the image size
    and the mean number of tags that gave features."""
    from graspstate.common.evaluation import load_models
    from graspstate.common.recording import read_scene_init
    from graspstate.common.vision.tag_features import TagFeatureExtractor  # the vision extra

    _, obj = load_models(read_scene_init(path))
    images = []
    with RecordingReader(path) as reader:
        for rec in reader.messages(["camera/image"]):
            if isinstance(rec.message, Image) and rec.message.encoding in ("jpeg", "png"):
                images.append(rec.message)
            if len(images) >= max_images:
                break
    if not images:
        raise ValueError(f"{path}: no JPEG or PNG camera images")
    times, tags = [], []
    extractor = TagFeatureExtractor(obj)
    try:
        extractor.features(images[0])  # the first call builds the decode tables: not timed
        for image in images:
            t0 = time.perf_counter()
            found = extractor.features(image)
            times.append(time.perf_counter() - t0)
            tags.append(len(set(found.tag_ids.tolist())))
    finally:
        extractor.close()
    return {"recording": str(path), "images": len(images), "width": images[0].width,
            "height": images[0].height, **latency_stats(times, "ms", digits=2),
            "tags_mean": round(float(np.mean(tags)), 2)}


def replay_speed(path: Path, mode: Mode = Mode.JOINTS_TORQUE, config: EkfConfig | None = None,
                 models: tuple[HandModel, ObjectModel] | None = None) -> dict[str, Any]:
    """Offline evaluation speed of ``mode`` on ``path``: recorded duration over wall time, for
    the estimator alone and for the whole pass (reading and decoding included). ``models``:
    (hand, object) instead of those the recording names."""
    t0 = time.perf_counter()
    res = evaluate_recording(path, (mode,), config, models=models)
    wall = time.perf_counter() - t0
    r = res.results[0]
    return {"recording": str(path), "mode": mode.value, "duration_s": round(res.duration_s, 3),
            "estimator_wall_s": round(r.wall_s, 3), "total_wall_s": round(wall, 3),
            "x_real_time_estimator": round(res.duration_s / max(r.wall_s, 1e-9), 1),
            "x_real_time_total": round(res.duration_s / max(wall, 1e-9), 1),
            "terminal_pos_err_mm": round(r.terminal_pos_err_mm, 2)}


def bench_contacts(hand: HandModel, obj: ObjectModel, n: int = 2000, *,
                   q_rad: ArrayLike | None = None, X_PO: ArrayLike | None = None,
                   max_distance_m: float = 0.01) -> dict[str, Any]:
    """Median and p99 (us) of :func:`contacts_from_gjk` over ``n`` calls at a grasp-like state
    (:func:`~graspstate.common.grasp_synthesis.grid_touching_state` unless ``q_rad`` and ``X_PO``
    are given), and, for comparison, with
    the object 1 m away (no near pair: the cost of the kinematics and the broad phase alone)."""
    if q_rad is None or X_PO is None:
        q, X = grid_touching_state(hand, obj, max_distance_m=max_distance_m)
    else:
        q, X = np.asarray(q_rad, dtype=float), np.asarray(X_PO, dtype=float)
    ws = hand.new_workspace()
    X_far = X.copy()
    X_far[:3, 3] += [1.0, 0.0, 0.0]
    out: dict[str, Any] = {"hand": hand.name, "object": obj.name,
                                         "pieces": len(obj.pieces), "links": len(hand.links),
                                         "all_pairs": sum(len(lk.shapes) for lk in hand.links)
                                         * len(obj.pieces), "nq": hand.nq, "calls": n}
    for label, pose in (("", X), ("far_", X_far)):
        cands = contacts_from_gjk(hand, ws, obj, pose, q, max_distance_m=max_distance_m)
        pairs, _, _ = broad_phase(hand, obj, hand.link_poses(q, ws), pose, max_distance_m)
        samples = []
        for _ in range(n):
            t0 = time.perf_counter()
            contacts_from_gjk(hand, ws, obj, pose, q, max_distance_m=max_distance_m)
            samples.append(time.perf_counter() - t0)
        stats = latency_stats(samples)
        out |= {f"{label}median_us": stats["median_us"], f"{label}p99_us": stats["p99_us"],
                f"{label}near_pairs": int(pairs.size), f"{label}candidates": len(cands),
                f"{label}contacts": int(np.sum(cands.distance_m < 0.0))}
    return out


LATE_MS = 300.0


def time_feature_extraction(path: Path, max_images: int = 25) -> dict[str, Any]:
    """Median and p99 (ms) per image of rendering the virtual view and of extracting features
    against it (``path``'s first ``max_images`` images, the view at the truth moved by 5 mm and
    3 deg), with the mean number of features."""
    from graspstate.common import frames as fr
    from graspstate.common.evaluation import load_models
    from graspstate.common.messages import GroundTruth
    from graspstate.common.recording import read_scene_init
    from graspstate.common.vision.contour_features import extract_features
    from graspstate.common.vision.recorded_features import recorded_images
    from graspstate.common.vision.render import SceneRenderer

    scene = read_scene_init(path)
    hand, obj = load_models(scene)
    images = recorded_images(path, 0)[:max_images]
    if not images:
        raise ValueError(f"{path}: no camera images")
    truth: dict[int, NDArray[np.float64]] = {}
    joints: dict[int, NDArray[np.float64]] = {}
    with RecordingReader(path) as reader:
        keys = [c.key for c in reader.channels()
                if c.key.endswith(("ground_truth", "hand/joint_state"))]
        for rec in reader.messages(keys=keys, end_ns=images[-1].stamp_ns):
            if isinstance(rec.message, GroundTruth):
                truth[rec.message.stamp_ns] = rec.message.X_PO.matrix()
            elif isinstance(rec.message, JointState):
                joints[rec.message.stamp_ns] = np.asarray(rec.message.q_rad)
    offset = np.concatenate([np.full(3, 0.005 / np.sqrt(3)), np.full(3, np.radians(3) / 3**0.5)])
    render_s, extract_s, counts = [], [], []
    with SceneRenderer(hand, obj, images[0].camera.width, images[0].camera.height) as r:
        for item in images:
            X = fr.retract(truth[max(t for t in truth if t <= item.stamp_ns)], offset)
            q = joints[max(t for t in joints if t <= item.stamp_ns)]
            t0 = time.perf_counter()
            view = r.render(item.camera, X, q)
            t1 = time.perf_counter()
            found = extract_features(item.gray, view, item.camera, X, obj=obj)
            render_s.append(t1 - t0)
            extract_s.append(time.perf_counter() - t1)
            counts.append(len(found))
    rs, es = latency_stats(render_s), latency_stats(extract_s)
    total = latency_stats([a + b for a, b in zip(render_s, extract_s, strict=True)])
    return {"recording": str(path), "images": len(images),
            "features_mean": round(float(np.mean(counts)), 1),
            "render_median_ms": round(rs["median_us"] / 1e3, 1),
            "render_p99_ms": round(rs["p99_us"] / 1e3, 1),
            "extract_median_ms": round(es["median_us"] / 1e3, 1),
            "extract_p99_ms": round(es["p99_us"] / 1e3, 1),
            "median_ms": round(total["median_us"] / 1e3, 1),
            "p99_ms": round(total["p99_us"] / 1e3, 1)}


def upsampled(joints: list[JointState], rate_hz: float) -> list[JointState]:
    """``joints`` resampled at ``rate_hz`` over the same span: positions and torques linearly
    interpolated between the recorded states (the recorded motion at a finer joint rate)."""
    t = np.array([j.stamp_ns for j in joints], dtype=np.int64)
    q = np.array([j.q_rad for j in joints], dtype=float)
    has_tau = all(j.tau_Nm is not None for j in joints)
    tau = np.array([j.tau_Nm for j in joints], dtype=float) if has_tau else None
    stamps = np.arange(t[0], t[-1] + 1, round(1e9 / rate_hz), dtype=np.int64)

    def columns(v: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.stack([np.interp(stamps, t, v[:, i]) for i in range(v.shape[1])], axis=1)

    qs = columns(q)
    taus = None if tau is None else columns(tau)
    return [JointState(stamp_ns=int(s), names=list(joints[0].names), q_rad=qs[k].tolist(),
                       tau_Nm=None if taus is None else taus[k].tolist())
            for k, s in enumerate(stamps)]


def time_late_feature_fusion(path: Path, latency_ms: float = LATE_MS, seconds: float = 10.0,
                             rate_hz: float | None = None) -> dict[str, Any]:
    """Median and p99 (ms) of fusing one AprilTag feature set ``latency_ms`` late (rollback and
    re-run included) over the first ``seconds`` of ``path``; ``rate_hz``: the joint states
    resampled at that rate (:func:`upsampled`), else as recorded."""
    from graspstate.common.evaluation import load_models
    from graspstate.common.recording import read_scene_init
    from graspstate.common.vision.recorded_features import tag_feature_sets

    scene = read_scene_init(path)
    hand, obj = load_models(scene)
    with RecordingReader(path) as reader:
        key = next(c.key for c in reader.channels() if c.key.endswith("hand/joint_state"))
        joints = [r.message for r in reader.messages(keys=[key])
                  if isinstance(r.message, JointState)]
    end = joints[0].stamp_ns + round(seconds * 1e9)
    joints = [j for j in joints if j.stamp_ns <= end]
    recorded_hz = (len(joints) - 1) / ((joints[-1].stamp_ns - joints[0].stamp_ns) * 1e-9)
    if rate_hz is not None:
        joints = upsampled(joints, rate_hz)
    sets = tag_feature_sets(path, obj, round(latency_ms * 1e6), end_ns=end).sets
    f = GraspEKF(hand, obj, scene, Mode.JOINTS_TORQUE_APRILTAG, contact_messages=False)
    samples, replayed, k = [], [], 0
    for js in joints:
        f.advance(js)
        while k < len(sets) and sets[k].arrival_ns <= js.stamp_ns:
            t0 = time.perf_counter()
            out = f.fuse_features(sets[k].camera, sets[k].features)
            samples.append(time.perf_counter() - t0)
            replayed.append(out.replayed)
            k += 1
    if not samples:
        raise ValueError(f"{path}: no AprilTag feature sets in the first {seconds:g} s")
    stats = latency_stats(samples)
    return {"recording": str(path), "latency_ms": latency_ms, "sets": len(samples),
            "joint_rate_hz": round(rate_hz or recorded_hz),
            "replayed_mean": round(float(np.mean(replayed)), 1),
            "median_ms": round(stats["median_us"] / 1e3, 2),
            "p99_ms": round(stats["p99_us"] / 1e3, 2)}


def run_bench(hand: HandModel, obj: ObjectModel, steps: int, recording: Path | None = None,
              apriltag_recording: Path | None = None,
              recordings: Path | None = None, pipeline_seconds: float = 0.0) -> dict[str, Any]:
    """Everything ``graspstate bench`` reports, as one JSON-ready dict. Defaults come from the
    recordings folder (:func:`~graspstate.common.resources.recordings_dir` of ``recordings``):
    the replay times its first recording (a synthetic one when there is none), the AprilTag row
    the camera images of ``apriltag_recording`` or its ``ketchup.mcap`` (no row when that does
    not exist or OpenCV is not installed). ``pipeline_seconds`` > 0 adds the joint_state ->
    estimate latency over Zenoh on the same recording (:mod:`graspstate.cli.bench_pipeline`),
    that long at each joint rate."""
    fx = palm_grasp(hand, obj)
    out: dict[str, Any] = {"hand": hand.name, "nq": hand.nq, "object": obj.name,
                           "pieces": len(obj.pieces),
                           "fusion_step": time_fusion_steps(hand, obj, fx, steps)}
    if EkfConfig().iterations > 1:  # the default re-runs the contacts per IEKF iteration
        default = time_fusion_steps(hand, obj, fx, max(10, steps // 4), config=EkfConfig())
        out["fusion_step_default_config"] = {"iterations": default["iterations"],
                                             **default["step"]}
    shipped_dir = recordings_dir(recordings)
    if recording is None:
        shipped = sorted(shipped_dir.glob("*.mcap"))
        recording = shipped[0] if shipped else None
    if recording is not None:
        out["replay"] = replay_speed(recording)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            path = write_synthetic_recording(Path(tmp) / "synthetic.mcap", hand, obj, fx)
            out["replay"] = {**replay_speed(path, models=(hand, obj)),
                             "recording": "synthetic (5 s, 200 Hz)"}
    tag_recording = shipped_dir / "ketchup.mcap"
    if apriltag_recording is not None:
        tag_recording = apriltag_recording
    if tag_recording.exists() and importlib.util.find_spec("cv2") is not None:
        out["apriltag"] = time_apriltag_detection(tag_recording)
        out["late_features"] = time_late_feature_fusion(tag_recording)
        out["late_features_1khz"] = time_late_feature_fusion(tag_recording, rate_hz=1000.0)
        if importlib.util.find_spec("mujoco") is not None:
            out["extracted_features"] = time_feature_extraction(tag_recording)
    if pipeline_seconds > 0 and tag_recording.exists():
        from graspstate.cli.bench_pipeline import pipeline_latency

        out["pipeline"] = pipeline_latency(tag_recording, seconds=pipeline_seconds)
    out["targets"] = {"step_p99_us": 1000.0, "replay_x_real_time": 20.0, "apriltag_ms": 15.0,
                      "pipeline_p99_ms": 3.0}
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--steps", type=int, default=2000, help="fusion steps to time")
    parser.add_argument("--object", default="shampoo", help="object model (default: shampoo)")
    parser.add_argument("--hand", default=None, metavar="URDF|NAME",
                        help="hand URDF or shipped hand name (default: the project hand)")
    parser.add_argument("--recording", type=Path, default=None,
                        help="recording for the replay speed "
                             "(default: the first in the recordings folder)")
    parser.add_argument("--apriltag-recording", type=Path, default=None,
                        help="recording whose camera images time the AprilTag detector "
                             "(default: ketchup.mcap in the recordings folder)")
    parser.add_argument("--recordings", type=Path, default=None,
                        help="folder of default recordings (default: $GRASPSTATE_RECORDINGS, "
                             "else ./recordings)")
    parser.add_argument("--pipeline-seconds", type=float, default=8.0, metavar="S",
                        help="seconds of joint states at each rate (200 Hz, 1 kHz) for the "
                             "latency over Zenoh through kinematics, torque and fusion as "
                             "processes; 0 skips it (default: %(default)s)")


def format_report(r: dict[str, Any]) -> str:
    fs = r["fusion_step"]
    lines = [f"fusion step: {r['hand']} ({r['nq']} joints), {r['object']} ({r['pieces']} pieces),"
             f" {fs['candidates']} candidates, {fs['contacts_used_mean']} contacts used, "
             f"{fs['steps']} steps",
             f"{'':<28}{'median [us]':>12}{'p99 [us]':>12}"]
    for label, key in (("step (GraspEKF.step)", "step"), ("  contacts (GJK + FK + J)", "contacts"),
                       ("    of which FK + Jacobians", "kinematics_jacobians"),
                       ("  torque stage + selection", "torque"),
                       ("  EKF predict + update", "ekf_linalg")):
        lines.append(f"{label:<28}{fs[key]['median_us']:>12.1f}{fs[key]['p99_us']:>12.1f}")
    dc = r.get("fusion_step_default_config")
    if dc is not None:
        lines.append(f"{'step, default config':<28}{dc['median_us']:>12.1f}"
                     f"{dc['p99_us']:>12.1f}  ({dc['iterations']} update iterations)")
    rp = r["replay"]
    lines.append(f"replay {rp['mode']} on {rp['recording']} ({rp['duration_s']:.1f} s): "
                 f"{rp['x_real_time_total']:.1f}x real time "
                 f"({rp['x_real_time_estimator']:.1f}x estimator only)")
    at = r.get("apriltag")
    if at is not None:
        lines.append(f"AprilTag path ({at['width']}x{at['height']}, {at['images']} images "
                     f"of {Path(at['recording']).name}, {at['tags_mean']} tags): median "
                     f"{at['median_ms']:.2f} ms, p99 {at['p99_ms']:.2f} ms")
    ef = r.get("extracted_features")
    if ef is not None:
        lines.append(f"extracted features ({ef['images']} images, {ef['features_mean']} "
                     f"features each): render median {ef['render_median_ms']:.1f} ms, extract "
                     f"median {ef['extract_median_ms']:.1f} ms; per image median "
                     f"{ef['median_ms']:.1f} ms, p99 {ef['p99_ms']:.1f} ms")
    for lf in (r.get("late_features"), r.get("late_features_1khz")):
        if lf is not None:
            lines.append(f"late feature set ({lf['latency_ms']:.0f} ms, joints at "
                         f"{lf.get('joint_rate_hz', 200)} Hz, {lf['sets']} sets, "
                         f"{lf['replayed_mean']} events re-run each): median "
                         f"{lf['median_ms']:.2f} ms, p99 {lf['p99_ms']:.2f} ms")
    pl = r.get("pipeline")
    if pl is not None:
        from graspstate.cli.bench_pipeline import format_rows

        lines += format_rows(pl)
    t = r["targets"]
    lines.append(f"targets: step p99 <= {t['step_p99_us']:.0f} us, replay >= "
                 f"{t['replay_x_real_time']:.0f}x real time, AprilTag <= "
                 f"{t.get('apriltag_ms', 15.0):.0f} ms per image, joint_state -> estimate "
                 f"over Zenoh p99 <= {t.get('pipeline_p99_ms', 3.0):.0f} ms")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    if args.steps < 10:
        print("graspstate bench: --steps must be >= 10", file=sys.stderr)
        return 2
    try:
        hand = HandModel.from_urdf(DEFAULT_HAND_URDF if args.hand is None
                                   else resolve_hand_urdf(args.hand, files_first=True))
        obj = ObjectModel.load(args.object)
        report = run_bench(hand, obj, args.steps, args.recording, args.apriltag_recording,
                           args.recordings, args.pipeline_seconds)
    except (RecordingError, ValueError, OSError) as exc:
        print(f"graspstate bench: {exc}".replace("\n", " "), file=sys.stderr)
        return 2
    print(json.dumps(report) if args.json else format_report(report))
    return 0
