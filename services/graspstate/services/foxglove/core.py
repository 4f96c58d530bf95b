"""graspstate messages -> Foxglove messages (the pure core of the foxglove service and of
``graspstate export --foxglove``): no Zenoh, no server, no file.

:class:`Bridge` keeps what a conversion needs from earlier messages (models from SceneInit, the
latest joint state, estimates, truth and camera info) and turns each graspstate message into a
list of ``(topic, Foxglove message)`` (:data:`Output`), all with the SDK's own schemas
(``foxglove.messages``, protobuf). The shells log each pair on a channel of that topic with the
source message's ``stamp_ns`` as log time (:class:`ChannelSet`).

Frames (Foxglove ``frame_id``; every transform's parent is ``palm``, so they form one tree):

=============================  ===========================================================
``palm``                       P, the URDF's root link (palm); the display frame
``<link>``                     each other hand link F (URDF link name), from forward
                               kinematics of the bias-corrected joints ``q_meas - b``
``object_estimate/<mode>``     O as estimated by one estimator mode (``GraspEstimate.mode``,
                               written by :func:`mode_name`: ``joints_torque``)
``object_truth``               O in the simulator (``GroundTruth.X_PO``)
``camera/<id>``                C (OpenCV axes) from ``CameraInfo.X_PC``; ``<id>`` is ``main``
                               for ``NS/camera/...`` (the key's extra chunks otherwise)
=============================  ===========================================================

Only links with collision geometry (``HandModel.links``) get a frame and a mesh: they are what
the estimator's contacts see. Units: metres, unit quaternions, pixels (OpenCV convention).

Topics and schemas: :data:`TOPICS` below, also listed in ``docs/foxglove/README.md``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from typing import Any

import foxglove
import foxglove.channels
import numpy as np
import pinocchio as pin
from foxglove.messages import (
    CameraCalibration,
    CompressedImage,
    FrameTransform,
    FrameTransforms,
    JointStates,
    Quaternion,
    RawImage,
    Vector3,
)
from foxglove.messages import JointState as FoxJointState
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from graspstate.common import frames as fr
from graspstate.common.evaluation import load_models, pose_nees
from graspstate.common.log import get_logger
from graspstate.common.messages import (
    HEALTH_STATES,
    CameraInfo,
    Contact,
    ContactSet,
    FeatureSet,
    GraspEstimate,
    GroundTruth,
    Image,
    JointState,
    Message,
    MessageError,
    Pose,
    SceneInit,
    TorqueContacts,
    type_for_key,
)
from graspstate.common.models.hand import DEFAULT_HAND_URDF, HandModel
from graspstate.common.models.objects import ObjectModel
from graspstate.common.vision.apriltag import TagDetection
from graspstate.services.foxglove import scene as sc

F64 = NDArray[np.float64]
Output = list[tuple[str, Any]]  # (topic, a foxglove.messages instance)
TagDetector = Callable[[Image], list[TagDetection]]
log = get_logger("foxglove")

PALM = "palm"
TRUTH_FRAME = "object_truth"
TOPIC_TF = "/tf"
# topic pattern -> schema; <mode> is a GraspEstimate.mode as mode_name() writes it (joints_torque),
# <id> a camera id
TOPICS: dict[str, str] = {
    TOPIC_TF: "foxglove.FrameTransforms",
    "/scene/hand": "foxglove.SceneUpdate",
    "/scene/object_estimate/<mode>": "foxglove.SceneUpdate",
    "/scene/object_truth": "foxglove.SceneUpdate",
    "/scene/contacts/<mode>": "foxglove.SceneUpdate",
    "/scene/contacts/kinematics": "foxglove.SceneUpdate",
    "/scene/contacts/torque": "foxglove.SceneUpdate",
    "/camera/<id>/image": "foxglove.CompressedImage",
    "/camera/<id>/image_raw": "foxglove.RawImage",
    "/camera/<id>/calibration": "foxglove.CameraCalibration",
    "/camera/<id>/annotations": "foxglove.ImageAnnotations",
    "/camera/<id>/features": "foxglove.ImageAnnotations",
    "/metrics/<mode>": "foxglove.JointStates",
}
# Entries of /metrics/<mode> (a JointStates message used as named scalars: ``position`` holds
# the value). Errors and NEES need the truth (``truth/NS/ground_truth``) within TRUTH_MAX_AGE.
METRICS = ("pos_err_mm", "rot_err_deg", "nees", "health_level", "nis_ratio", "nis_bound",
           "pos_sigma_mm")
TRUTH_MAX_AGE_NS = 20_000_000  # truth comes at 100 Hz, estimates at the joint rate
BIAS_MAX_AGE_NS = 200_000_000  # older bias estimates: links from the raw joints again


def mode_name(mode: str) -> str:
    """``mode`` as it appears in topics and frame ids: characters other than letters, digits and
    ``_`` become ``_`` (``joints+torque`` -> ``joints_torque``), so Foxglove message paths such
    as ``/metrics/joints_torque.joints[:]`` need no quoting."""
    return re.sub(r"[^A-Za-z0-9_]", "_", mode)


def estimate_frame(mode: str) -> str:
    """The frame id of the object as estimated by ``mode``: ``object_estimate/<mode_name>``."""
    return f"object_estimate/{mode_name(mode)}"


def camera_frame(camera_id: str) -> str:
    """The frame id of camera ``camera_id`` (C, OpenCV axes): ``camera/<id>``."""
    return f"camera/{camera_id}"


def camera_id(key: str, namespace: str) -> str:
    """``main`` for ``NS/camera/image``; the chunks between the namespace and ``camera/`` (joined
    by ``_``) for keys such as ``NS/left/camera/image``; features (``NS/vision/features``,
    ``NS/left/vision/features``) alike, with ``vision/`` for ``camera/``."""
    body = key[len(namespace) + 1:] if key.startswith(namespace + "/") else key
    marker = "vision/" if "/vision/" in f"/{body}" and "camera/" not in body else "camera/"
    head = body.rsplit(marker, 1)[0].strip("/")
    return head.replace("/", "_") or "main"


def root_link(hand: HandModel) -> str:
    """The URDF's root link (frame P): the first body frame attached to pinocchio's universe."""
    return next(f.name for f in hand.pin_model.frames
                if f.type == pin.FrameType.BODY and f.parentJoint == 0)


def message_type(key: str) -> type[Message] | None:
    """The graspstate type on ``key`` (``messages.KEYS``, truth keys, and evaluation estimates
    ``NS/eval/<mode>/estimate``), or None for keys of no known type."""
    try:
        return type_for_key(key)
    except MessageError:
        parts = key.split("/")
        if len(parts) >= 3 and parts[-1] == "estimate" and parts[-3] == "eval":
            return GraspEstimate
        return None


def frame_transform(stamp_ns: int, parent: str, child: str, X: F64) -> FrameTransform:
    """The pose ``X`` (4, 4) of frame ``child`` in ``parent`` (metres)."""
    t, q = sc.translation_rotation(X)
    return FrameTransform(timestamp=sc.timestamp(stamp_ns), parent_frame_id=parent,
                          child_frame_id=child, translation=t, rotation=q)


def pose_transform(stamp_ns: int, parent: str, child: str, pose: Pose) -> FrameTransform:
    """The pose of frame ``child`` in ``parent`` from a message's Pose (metres, unit
    quaternion ``(w, x, y, z)``), without a round trip through a matrix."""
    (x, y, z), (qw, qx, qy, qz) = pose.p_m, pose.quat_wxyz
    return FrameTransform(timestamp=sc.timestamp(stamp_ns), parent_frame_id=parent,
                          child_frame_id=child, translation=Vector3(x=x, y=y, z=z),
                          rotation=Quaternion(x=qx, y=qy, z=qz, w=qw))


def hand_transforms(stamp_ns: int, hand: HandModel, ws: Any, q_rad: F64,
                    frame_of_link: dict[str, str]) -> FrameTransforms:
    """``palm -> link`` for every link but the root, at joints ``q_rad`` (nq,) rad: forward
    kinematics, the rotations converted to quaternions in one batch."""
    X_PF = hand.link_poses(q_rad, ws)
    quats = Rotation.from_matrix(X_PF[:, :3, :3]).as_quat()  # (x, y, z, w)
    ts = sc.timestamp(stamp_ns)
    return FrameTransforms(transforms=[
        FrameTransform(timestamp=ts, parent_frame_id=PALM, child_frame_id=frame_of_link[lk.name],
                       translation=Vector3(x=p[0], y=p[1], z=p[2]),
                       rotation=Quaternion(x=qu[0], y=qu[1], z=qu[2], w=qu[3]))
        for lk, p, qu in zip(hand.links, X_PF[:, :3, 3].tolist(), quats.tolist(), strict=True)
        if frame_of_link[lk.name] != PALM])


def metrics(est: GraspEstimate, truth: GroundTruth | None) -> JointStates:
    """The plottable scalars of an estimate (:data:`METRICS`): health (0 ok, 1 degraded, 2 lost)
    and NIS figures always; with the truth, the position (mm) and rotation (deg) errors and the
    NEES of the 6-D pose covariance (EKF convention, ``graspstate.common.evaluation``)."""
    P = np.asarray(est.pose_covariance, dtype=float).reshape(6, 6)
    values: dict[str, float] = {
        "health_level": float(HEALTH_STATES.index(est.health)),
        "nis_ratio": est.nis_ratio, "nis_bound": est.nis_bound,
        "pos_sigma_mm": 1e3 * math.sqrt(max(0.0, float(np.trace(P[:3, :3])))),
    }
    if truth is not None:
        X_true, X_est = truth.X_PO.matrix(), est.X_PO.matrix()
        dp, dth = fr.pose_error(X_true, X_est)
        values["pos_err_mm"], values["rot_err_deg"] = 1e3 * dp, math.degrees(dth)
        try:
            values["nees"] = float(pose_nees(X_true[None], X_est[None], P[None])[0])
        except np.linalg.LinAlgError:
            pass
    return JointStates(timestamp=sc.timestamp(est.stamp_ns), joints=[
        FoxJointState(name=k, position=values[k]) for k in METRICS if k in values])


def calibration(info: CameraInfo, frame: str) -> CameraCalibration:
    """Intrinsics of ``info``: ``K``, ``P = [K | 0]``, ``R = I``, plumb-bob distortion."""
    K = [float(v) for v in info.K]
    d = list(info.distortion) or [0.0] * 5
    return CameraCalibration(
        timestamp=sc.timestamp(info.stamp_ns), frame_id=frame, width=info.width,
        height=info.height, distortion_model="rational_polynomial" if len(d) == 8 else "plumb_bob",
        D=[float(v) for v in d], K=K, R=[1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
        P=[K[0], K[1], K[2], 0.0, K[3], K[4], K[5], 0.0, K[6], K[7], K[8], 0.0])


def image(img: Image, frame: str) -> CompressedImage | RawImage:
    """jpeg/png as CompressedImage, rgb8/mono8 as RawImage (the bytes unchanged)."""
    ts = sc.timestamp(img.stamp_ns)
    if img.encoding in ("jpeg", "png"):
        return CompressedImage(timestamp=ts, frame_id=frame, data=img.data, format=img.encoding)
    channels = 3 if img.encoding == "rgb8" else 1
    return RawImage(timestamp=ts, frame_id=frame, width=img.width, height=img.height,
                    encoding=img.encoding, step=channels * img.width, data=img.data)


class Bridge:
    """Turns graspstate messages, in time order, into Foxglove messages (module docstring).

    ``hand``: the hand model until a SceneInit names one (default: the project hand).
    ``with_truth``: convert GroundTruth (frames, mesh, errors); otherwise it is ignored.
    ``hand_bias_mode``: the estimate stream whose biases correct the joints of the link frames
    (default: the first mode seen that estimates biases, i.e. not ``rigid``; ``rigid`` only when
    it is the only one). ``tag_detector``: finds AprilTags in an Image (None: no tag
    overlay). ``scene_period_s``: the static meshes are sent again this often (stamp time), so
    a viewer that connects late, or seeks, gets them (and at once when the stamps go back).
    """

    def __init__(self, namespace: str = "graspstate", *, hand: HandModel | None = None,
                 with_truth: bool = True, hand_bias_mode: str | None = None,
                 tag_detector: TagDetector | None = None, scene_period_s: float = 1.0) -> None:
        self.namespace = namespace
        self.with_truth = with_truth
        self.hand_bias_mode = hand_bias_mode
        self.tag_detector = tag_detector
        self.scene_period_ns = round(scene_period_s * 1e9)
        self.obj: ObjectModel | None = None
        self.joints: JointState | None = None
        self.estimates: dict[str, GraspEstimate] = {}
        self.truth: GroundTruth | None = None
        self.cameras: dict[str, CameraInfo] = {}
        self.features: dict[str, FeatureSet] = {}
        self._scene_ns: int | None = None
        self._contacts_empty: dict[str, bool] = {}  # topic -> the last contact scene was empty
        self._set_hand(hand or HandModel.from_urdf(DEFAULT_HAND_URDF))

    def _set_hand(self, hand: HandModel) -> None:
        self.hand = hand
        self._ws = hand.new_workspace()
        root = root_link(hand)
        self.frame_of_link = {lk.name: PALM if lk.name == root else lk.name for lk in hand.links}

    # ------------------------------------------------------------------------------ dispatch
    def on_message(self, key: str, msg: Message) -> Output:
        """The Foxglove messages for ``msg`` received on ``key`` (plus the periodic meshes)."""
        out: Output = []
        if isinstance(msg, JointState):
            out += self._on_joints(msg)
        elif isinstance(msg, GraspEstimate):
            out += self._on_estimate(msg)
        elif isinstance(msg, GroundTruth):
            out += self._on_truth(msg) if self.with_truth else []
        elif isinstance(msg, CameraInfo):
            cam = camera_id(key, self.namespace)
            self.cameras[cam] = msg
            out.append((TOPIC_TF, FrameTransforms(transforms=[pose_transform(
                msg.stamp_ns, PALM, camera_frame(cam), msg.X_PC)])))
            out.append((f"/camera/{cam}/calibration", calibration(msg, camera_frame(cam))))
        elif isinstance(msg, Image):
            out += self._on_image(camera_id(key, self.namespace), msg)
        elif isinstance(msg, SceneInit):
            hand, self.obj = load_models(msg)
            if hand.urdf_path != self.hand.urdf_path:
                self._set_hand(hand)
            self._scene_ns = None  # send the meshes now
        elif isinstance(msg, ContactSet):
            out += self._contacts("/scene/contacts/kinematics", msg.stamp_ns, "contacts/kinematics",
                                  msg.contacts, sc.SEEN_CONTACT_RGBA)
        elif isinstance(msg, TorqueContacts):
            out += self._contacts("/scene/contacts/torque", msg.stamp_ns, "contacts/torque",
                                  msg.contacts, sc.TORQUE_CONTACT_RGBA)
        elif isinstance(msg, FeatureSet):
            out += self._on_features(camera_id(key, self.namespace), msg)
        # the meshes again after a period, and at once when time goes back (a looped replay)
        if self._scene_ns is None or not 0 <= msg.stamp_ns - self._scene_ns < self.scene_period_ns:
            out += self.static_scene(msg.stamp_ns)
        return out

    def static_scene(self, stamp_ns: int) -> Output:
        """The meshes (frame-locked to their frames): hand links, the object at every estimate
        stream seen so far (its parts' colours) and at the truth (translucent green)."""
        self._scene_ns = stamp_ns
        out: Output = [("/scene/hand", sc.scene(
            sc.hand_entities(stamp_ns, self.hand, self.frame_of_link)))]
        if self.obj is not None:
            for mode in self.estimates:
                out.append((f"/scene/object_estimate/{mode_name(mode)}", sc.scene(
                    [sc.object_entity(stamp_ns, self.obj, estimate_frame(mode))])))
            if self.truth is not None:
                out.append(("/scene/object_truth", sc.scene(
                    [sc.object_entity(stamp_ns, self.obj, TRUTH_FRAME, sc.TRUTH_RGBA)])))
        return out

    # ------------------------------------------------------------------------------ per type
    def _q_rad(self, js: JointState) -> F64:
        """Joint positions in the hand's order (by name when the names differ)."""
        if tuple(js.names) == self.hand.joint_names:
            return np.asarray(js.q_rad, dtype=float)
        index = {n: i for i, n in enumerate(js.names)}
        return np.array([js.q_rad[index[n]] for n in self.hand.joint_names])

    def _bias_estimate(self) -> GraspEstimate | None:
        if self.hand_bias_mode is not None:
            return self.estimates.get(self.hand_bias_mode)
        modes = [m for m in self.estimates if m != "rigid"] or list(self.estimates)
        return self.estimates[modes[0]] if modes else None

    def _contacts(self, topic: str, stamp_ns: int, entity_id: str, contacts: Sequence[Contact],
                  rgba: sc.RGBA | None) -> Output:
        """A contact scene on ``topic`` (arrows in P, see :func:`scene.contacts_entity`); an empty
        one only once after a non-empty one (``rigid`` has none, at every step)."""
        empty = not contacts
        if empty and self._contacts_empty.get(topic, False):
            return []
        self._contacts_empty[topic] = empty
        return [(topic, sc.scene([sc.contacts_entity(stamp_ns, entity_id, contacts, rgba)]))]

    def _links(self, stamp_ns: int, bias_rad: Sequence[float] | None) -> Output:
        if self.joints is None:
            return []
        try:
            q = self._q_rad(self.joints)
        except KeyError:
            log.warning("joint state names %s do not match the hand's", self.joints.names)
            return []
        if bias_rad is not None and len(bias_rad) == len(q):
            q = q - np.asarray(bias_rad, dtype=float)  # q = q_meas - b (the estimator's sign)
        return [(TOPIC_TF, hand_transforms(stamp_ns, self.hand, self._ws, q, self.frame_of_link))]

    def _on_joints(self, js: JointState) -> Output:
        """Link frames from the raw joints while no bias estimate is fresh; otherwise they come
        with the bias mode's estimates (same stamp as the joint state they were made from)."""
        self.joints = js
        est = self._bias_estimate()
        if est is not None and js.stamp_ns - est.stamp_ns <= BIAS_MAX_AGE_NS:
            return []
        return self._links(js.stamp_ns, None)

    def _on_estimate(self, est: GraspEstimate) -> Output:
        new_mode = est.mode not in self.estimates
        name = mode_name(est.mode)
        self.estimates[est.mode] = est
        truth = self.truth
        if truth is not None and abs(truth.stamp_ns - est.stamp_ns) > TRUTH_MAX_AGE_NS:
            truth = None
        out: Output = [
            (TOPIC_TF, FrameTransforms(transforms=[pose_transform(
                est.stamp_ns, PALM, estimate_frame(est.mode), est.X_PO)])),
            (f"/metrics/{name}", metrics(est, truth)),
        ]
        if "predicted" not in est.flags:  # predicted steps repeat the last fusion's contacts
            out += self._contacts(f"/scene/contacts/{name}", est.stamp_ns,
                                  f"contacts/{name}", est.contacts, None)
        if est is self._bias_estimate():
            out += self._links(est.stamp_ns, est.bias_rad)
        if new_mode and self.obj is not None:
            out.append((f"/scene/object_estimate/{name}", sc.scene(
                [sc.object_entity(est.stamp_ns, self.obj, estimate_frame(est.mode))])))
        return out

    def _on_truth(self, gt: GroundTruth) -> Output:
        first = self.truth is None
        self.truth = gt
        out: Output = [(TOPIC_TF, FrameTransforms(transforms=[pose_transform(
            gt.stamp_ns, PALM, TRUTH_FRAME, gt.X_PO)]))]
        if first and self.obj is not None:
            out.append(("/scene/object_truth", sc.scene(
                [sc.object_entity(gt.stamp_ns, self.obj, TRUTH_FRAME, sc.TRUTH_RGBA)])))
        return out

    def overlay(self, cam: str, img: Image) -> tuple[list[sc.Outline], list[TagDetection]]:
        """What is drawn on an image of camera ``cam``: the convex outline of the object at each
        estimate and at the truth (latest before the image), and the detected AprilTags."""
        outlines: list[sc.Outline] = []
        info = self.cameras.get(cam)
        if info is not None and self.obj is not None:
            for mode, est in self.estimates.items():
                outlines.append(sc.Outline(mode, sc.outline_px(info, self.obj, est.X_PO.matrix()),
                                           sc.mode_rgba(mode)))
            if self.truth is not None:
                outlines.append(sc.Outline("truth", sc.outline_px(
                    info, self.obj, self.truth.X_PO.matrix()), (*sc.TRUTH_RGBA[:3], 1.0)))
        tags: list[TagDetection] = []
        if self.tag_detector is not None:
            try:
                tags = self.tag_detector(img)
            except (ValueError, OSError) as exc:  # an undecodable image: no tags, no crash
                log.warning("tag detection failed at %d ns: %s", img.stamp_ns, exc)
        return outlines, tags

    def _on_features(self, cam: str, fs: FeatureSet) -> Output:
        """The image features of one image (``vision/features``, stamped at the image's capture)
        as points on ``/camera/<id>/features``: AprilTag corners yellow, extracted features cyan.

        Hook: the FeatureSet does not say yet which features the fusion used and which it gated
        out; when the fusion publishes that (e.g. a per-feature flag), draw the two in
        different colours here (:func:`scene.feature_points`)."""
        self.features[cam] = fs
        uv = np.asarray(fs.pixels_px, dtype=float).reshape(-1, 2)
        rgba = sc.TAG_RGBA if fs.source == "apriltag" else sc.FEATURE_RGBA
        return [(f"/camera/{cam}/features", sc.feature_points(fs.stamp_ns, uv, rgba))]

    def _on_image(self, cam: str, img: Image) -> Output:
        frame = camera_frame(cam)
        kind = "image" if img.encoding in ("jpeg", "png") else "image_raw"
        outlines, tags = self.overlay(cam, img)
        return [(f"/camera/{cam}/{kind}", image(img, frame)),
                (f"/camera/{cam}/annotations", sc.image_annotations(img.stamp_ns, outlines, tags))]


class ChannelSet:
    """One SDK channel per topic, made on first use with the schema of its first message
    (``foxglove.channels.<Type>Channel``), all in one ``foxglove.Context``."""

    def __init__(self, context: foxglove.Context) -> None:
        self.context = context
        self.channels: dict[str, Any] = {}

    def declare(self, topic: str, message_type: type) -> Any:
        """The channel of ``topic`` for messages of ``message_type`` (a ``foxglove.messages``
        class), made now if it does not exist yet."""
        channel = self.channels.get(topic)
        if channel is None:
            kind = getattr(foxglove.channels, f"{message_type.__name__}Channel")
            channel = self.channels[topic] = kind(topic, context=self.context)
        return channel

    def log(self, outputs: Output, log_time_ns: int) -> None:
        """Log each ``(topic, message)`` at ``log_time_ns`` (ns, the source message's stamp)."""
        for topic, message in outputs:
            channel = self.channels.get(topic) or self.declare(topic, type(message))
            channel.log(message, log_time=log_time_ns)

    def close(self) -> None:
        for channel in self.channels.values():
            channel.close()
        self.channels.clear()


__all__ = ["METRICS", "PALM", "TOPICS", "TOPIC_TF", "TRUTH_FRAME", "Bridge", "ChannelSet",
           "Output", "TagDetector", "calibration", "camera_frame", "camera_id",
           "estimate_frame", "frame_transform", "hand_transforms", "image", "message_type",
           "metrics", "mode_name", "pose_transform", "root_link"]
