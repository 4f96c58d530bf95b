"""The Foxglove service as a real process: a WebSocket client on loopback reads the advertised
channels and schemas, subscribes, decodes every kind of message with the schema the server sent
(no google.protobuf: :mod:`graspstate.services.foxglove.protobuf`), and checks a palm -> link
transform against the hand's forward kinematics of the bias-corrected joints."""

from __future__ import annotations

import asyncio
import base64
import json
import re
import signal
import socket
import struct
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
import websockets
from websockets.typing import Subprotocol

from graspstate.common import frames as fr
from graspstate.common.evaluation import DEFAULT_MODES, load_models
from graspstate.common.messages import (
    ContactSet,
    FeatureSet,
    GraspEstimate,
    JointState,
    SceneInit,
    TorqueContacts,
    example,
)
from graspstate.common.recording import RecordingReader, RecordingWriter
from graspstate.services.foxglove import offline
from graspstate.services.foxglove.core import Bridge
from graspstate.services.foxglove.protobuf import ProtoError, ProtoSchema
from graspstate.services.foxglove.scene import ARROW_M_PER_N, ARROW_MIN_M, TORQUE_CONTACT_RGBA
from tests.conftest import REPO
from tests.helpers import GraspstateProcess, endpoint, free_port, wait_for_service
from tests.helpers import zenoh_session as session_on

KETCHUP = REPO / "recordings" / "ketchup.mcap"
SUBPROTOCOL = Subprotocol("foxglove.sdk.v1")  # what the SDK 0.30 server accepts
KINDS = {"foxglove.FrameTransforms", "foxglove.SceneUpdate", "foxglove.CompressedImage",
         "foxglove.CameraCalibration", "foxglove.ImageAnnotations", "foxglove.JointStates"}
BIAS_MODE = "joints"  # the Bridge corrects the links with the first mode that is not rigid


def short_recording(path: Path, start_s: float = 2.5, end_s: float = 3.5) -> tuple[
        list[JointState], dict[int, GraspEstimate], SceneInit]:
    """Seconds ``start_s``..``end_s`` of ketchup (the grasp closing: contacts, joint biases
    estimated; the thumb's, which the links check reads, from about 2.3 s on with the default
    configuration) with every mode's estimates (as eval --record keys) and the truth, in one file,
    the SceneInit re-stamped to the start; the joint states, the bias mode's estimates by stamp
    and the scene."""
    ests = offline.run_estimates(KETCHUP, DEFAULT_MODES, duration_s=end_s)
    reader = RecordingReader(KETCHUP)
    end = offline.end_ns(reader, end_s)
    assert end is not None
    start = end - round((end_s - start_s) * 1e9)
    joints: list[JointState] = []
    bias: dict[int, GraspEstimate] = {}
    scene = reader.first(next(c.key for c in reader.channels() if c.key.endswith("scene/init")))
    assert isinstance(scene, SceneInit)
    with RecordingWriter(path) as w:
        w.write("graspstate/scene/init", msgspec.structs.replace(scene, stamp_ns=start))
        for item in offline.merged(KETCHUP, ests, end):
            if item.stamp_ns < start or isinstance(item.message, SceneInit):
                continue
            w.write(item.key, item.message)
            if isinstance(item.message, JointState):
                joints.append(item.message)
            elif isinstance(item.message, GraspEstimate) and item.message.mode == BIAS_MODE:
                bias[item.stamp_ns] = item.message
    return joints, bias, scene


class Client:
    """A minimal Foxglove WebSocket client: subscribes to every channel it is advertised, keeps
    the message frames (up to ``KEEP`` per topic) and decodes them with their channel's schema
    afterwards (pure-Python decoding of meshes is too slow to keep up with a live stream)."""

    KEEP = 200

    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self.server_info: dict[str, Any] | None = None
        self.channels: dict[int, dict[str, Any]] = {}  # channel id -> advertised channel
        self.schemas: dict[int, ProtoSchema] = {}
        self.subs: dict[int, int] = {}  # subscription id -> channel id
        self.frames: dict[str, list[tuple[int, bytes]]] = defaultdict(list)  # topic -> frames
        self.nees_seen = False
        self.resubscribed = 0

    async def pump(self, done: Any, timeout_s: float) -> None:
        """Handle frames until ``done(self)`` or the timeout."""
        deadline = time.monotonic() + timeout_s
        while not done(self):
            left = deadline - time.monotonic()
            if left <= 0:
                return
            try:
                frame = await asyncio.wait_for(self.ws.recv(), min(left, 1.0))
            except TimeoutError:
                continue
            if isinstance(frame, str):
                await self._on_text(json.loads(frame))
            else:
                self._on_binary(frame)

    async def _on_text(self, msg: dict[str, Any]) -> None:
        if msg["op"] == "serverInfo":
            self.server_info = msg
        elif msg["op"] == "advertise":
            new = []
            for ch in msg["channels"]:
                assert ch["encoding"] == "protobuf" and ch["schemaEncoding"] == "protobuf", ch
                self.channels[ch["id"]] = ch
                self.schemas[ch["id"]] = ProtoSchema(base64.b64decode(ch["schema"]))
                sub_id = len(self.subs) + 1
                self.subs[sub_id] = ch["id"]
                new.append({"id": sub_id, "channelId": ch["id"]})
            await self.ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
        elif msg["op"] == "status":
            # foxglove-sdk 0.30 can see a subscription to a channel it has just advertised
            # before it has registered the channel for this client ("unknown channel: N"):
            # subscribe again, as the same subscription id
            found = re.search(r"unknown channel: (\d+)", msg.get("message", ""))
            if found:
                channel_id = int(found.group(1))
                sub_id = next(s for s, c in self.subs.items() if c == channel_id)
                await asyncio.sleep(0.05)
                self.resubscribed += 1
                await self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                    {"id": sub_id, "channelId": channel_id}]}))

    def _on_binary(self, frame: bytes) -> None:
        if frame[0] != 0x01:  # messageData; other binary ops are not used here
            return
        sub_id, _log_time = struct.unpack_from("<IQ", frame, 1)
        channel_id = self.subs[sub_id]
        topic = self.channels[channel_id]["topic"]
        kept = self.frames[topic]
        if len(kept) < self.KEEP:
            kept.append((channel_id, frame[13:]))
        if not self.nees_seen and topic.startswith("/metrics/"):
            self.nees_seen = metric(self.decode(channel_id, frame[13:]), "nees") is not None

    def decode(self, channel_id: int, payload: bytes) -> dict[str, Any]:
        ch = self.channels[channel_id]
        return self.schemas[channel_id].decode(ch["schemaName"], payload)

    def messages(self, topic: str) -> list[dict[str, Any]]:
        """The kept messages of ``topic``, decoded with the schema the server advertised."""
        return [self.decode(cid, payload) for cid, payload in self.frames.get(topic, [])]

    def kinds(self) -> set[str]:
        by_topic = {ch["topic"]: ch["schemaName"] for ch in self.channels.values()}
        return {by_topic[t] for t, frames in self.frames.items() if frames}


def metric(joint_states: dict[str, Any], name: str) -> float | None:
    return next((j["position"] for j in joint_states["joints"] if j["name"] == name), None)


def enough(c: Client) -> bool:
    """Every kind of message seen, an estimate's metrics with NEES, enough transforms."""
    needed = ("/scene/hand", f"/scene/object_estimate/{BIAS_MODE}", "/scene/object_truth",
              "/camera/main/annotations", f"/scene/contacts/{BIAS_MODE}")
    return (KINDS <= c.kinds() and c.nees_seen and all(c.frames.get(t) for t in needed)
            and len(c.frames["/tf"]) >= c.KEEP)


def matrix(tf: dict[str, Any]) -> np.ndarray:
    t, q = tf["translation"], tf["rotation"]
    R = fr.matrix_from_quat_wxyz(np.array([q["w"], q["x"], q["y"], q["z"]]))
    return fr.pose(R, np.array([t["x"], t["y"], t["z"]]))


@pytest.mark.slow
def test_live_service_serves_every_kind_and_links_follow_forward_kinematics(
        tmp_path: Path) -> None:
    rec = tmp_path / "short.mcap"
    joints, bias, scene = short_recording(rec)
    ws_port, z_port = free_port(), free_port()
    args = ["service", "foxglove", "--port", str(ws_port), "--listen", endpoint(z_port),
            "--with-ground-truth"]
    with GraspstateProcess(args, tmp_path, name="foxglove") as svc, \
            session_on(connect=[endpoint(z_port)]) as session:
        wait_for_service(session, "foxglove", svc)

        async def watch() -> Client:
            url = f"ws://127.0.0.1:{ws_port}"
            async with websockets.connect(url, subprotocols=[SUBPROTOCOL],
                                          max_size=None) as ws:
                assert ws.subprotocol == SUBPROTOCOL
                client = Client(ws)
                await client.pump(lambda c: c.server_info is not None, 5.0)
                assert client.server_info is not None
                assert client.server_info["name"] == "graspstate"
                # the replay loops until the client has seen enough (channels are advertised
                # when their first message is logged: the first pass may go by unsubscribed)
                with GraspstateProcess(["service", "player", str(rec), "--loop", "--speed", "1",
                                        "--with-ground-truth", "--connect", endpoint(z_port),
                                        "--wait-for", "foxglove"], tmp_path) as player:
                    await client.pump(enough, 25.0)
                    assert player.running(), player.logs()
                return client

        client = asyncio.run(watch())
        assert enough(client), (client.kinds(), {t: len(m) for t, m in client.frames.items()},
                                svc.logs())
        assert svc.stop(sig=signal.SIGTERM) == 0, svc.logs()
    assert "stopped:" in svc.stderr() and "0 invalid" in svc.stderr(), svc.logs()

    # Every advertised channel has a Foxglove schema; the topics are the documented ones.
    names = {ch["topic"]: ch["schemaName"] for ch in client.channels.values()}
    assert all(n.startswith("foxglove.") for n in names.values()), names
    assert names["/tf"] == "foxglove.FrameTransforms"
    assert names["/camera/main/image"] == "foxglove.CompressedImage"
    assert names["/camera/main/calibration"] == "foxglove.CameraCalibration"
    assert names[f"/metrics/{BIAS_MODE}"] == "foxglove.JointStates"

    # Image: the recorded JPEG bytes; calibration: the recorded intrinsics in frame camera/main.
    img = client.messages("/camera/main/image")[0]
    assert img["format"] == "jpeg" and img["data"][:2] == b"\xff\xd8"
    assert img["frame_id"] == "camera/main"
    cal = client.messages("/camera/main/calibration")[0]
    assert (cal["width"], cal["height"]) == (640, 480) and cal["K"][8] == 1.0

    # Meshes: the hand links in their own frames, the object at an estimate and at the truth.
    hand_scene = client.messages("/scene/hand")[-1]
    frames_of_entities = {e["frame_id"] for e in hand_scene["entities"]}
    hand, _ = load_models(scene)
    assert {lk.name for lk in hand.links} <= frames_of_entities
    est_scene = client.messages(f"/scene/object_estimate/{BIAS_MODE}")[-1]
    entity = est_scene["entities"][0]
    assert entity["frame_id"] == f"object_estimate/{BIAS_MODE}" and entity["triangles"]
    truth_scene = client.messages("/scene/object_truth")[-1]
    color = truth_scene["entities"][0]["triangles"][0]["color"]
    assert 0.0 < color["a"] < 1.0  # translucent

    # Metrics: errors in mm and deg, NEES, health level 0 (ok) for a consistent estimate.
    values = [m for m in client.messages(f"/metrics/{BIAS_MODE}")
              if metric(m, "pos_err_mm") is not None]
    assert values and all(0.0 <= metric(m, "pos_err_mm") < 100.0 for m in values)  # type: ignore
    assert all(metric(m, "health_level") in (0.0, 1.0, 2.0) for m in values)

    # Annotations: the outlines of the estimates and the truth on the image.
    ann = client.messages("/camera/main/annotations")[-1]
    labels = {t["text"] for t in ann["texts"]}
    assert {"truth", BIAS_MODE} <= labels and len(ann["points"]) >= 2

    # Transforms: one tree rooted at the palm; a link's pose is the forward kinematics of the
    # joints corrected by the bias mode's estimate at the same stamp (q = q_meas - b).
    js_by_stamp = {js.stamp_ns: js for js in joints}
    first_est = min(bias)
    ws = hand.new_workspace()
    link = hand.links[-1]
    checked = corrected = 0
    for msg in client.messages("/tf"):
        for tf in msg["transforms"]:
            assert tf["parent_frame_id"] == "palm", tf
            stamp = tf["timestamp"]["seconds"] * 1_000_000_000 + tf["timestamp"]["nanos"]
            if tf["child_frame_id"] != link.name or stamp <= first_est or stamp not in bias:
                continue
            q = np.asarray(js_by_stamp[stamp].q_rad) - np.asarray(bias[stamp].bias_rad)
            X_expected = hand.link_poses(q, ws)[hand.link_index(link.name)]
            np.testing.assert_allclose(matrix(tf), X_expected, atol=1e-9)
            X_raw = hand.link_poses(np.asarray(js_by_stamp[stamp].q_rad), ws)[
                hand.link_index(link.name)]
            corrected += bool(np.abs(X_raw - X_expected).max() > 1e-4)  # the bias shows
            checked += 1
    assert checked > 10 and corrected > 10, (checked, corrected)

    # Contacts: arrows in the palm frame, at the estimate's contacts.
    contacts = client.messages(f"/scene/contacts/{BIAS_MODE}")
    assert any(e["arrows"] for m in contacts for e in m["entities"])
    assert all(e["frame_id"] == "palm" for m in contacts for e in m["entities"])


def test_port_in_use_is_one_error_line_and_exit_2(tmp_path: Path) -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        args = ["service", "foxglove", "--port", str(port), "--listen", endpoint(free_port())]
        with GraspstateProcess(args, tmp_path, name="busy") as svc:
            assert svc.wait(30.0) == 2, svc.logs()
    errors = [line for line in svc.stderr().splitlines() if "ERROR" in line]
    assert len(errors) == 1 and "Address already in use" in errors[0], svc.logs()
    assert "Traceback" not in svc.stderr()


def test_bridge_messages_decode_with_the_sdk_schemas() -> None:
    """Each message the Bridge makes decodes with the schema its SDK class publishes, and a
    message of another type does not (the decoder checks, not guesses)."""
    ests = offline.run_estimates(KETCHUP, DEFAULT_MODES, duration_s=0.3)
    bridge = Bridge()
    seen: dict[str, int] = defaultdict(int)
    for item in offline.merged(KETCHUP, ests, min(e.stamp_ns for _, e in ests) + 300_000_000):
        for _topic, message in bridge.on_message(item.key, item.message):
            schema = message.get_schema()
            decoded = ProtoSchema(schema.data).decode(schema.name, message.encode())
            assert isinstance(decoded, dict)
            seen[schema.name] += 1
    assert KINDS <= set(seen), seen
    from foxglove.messages import CameraCalibration, SceneUpdate

    with pytest.raises(ProtoError):
        ProtoSchema(SceneUpdate.get_schema().data).decode(
            "foxglove.SceneUpdate", CameraCalibration(width=3, height=4,
                                                      distortion_model="plumb_bob").encode())


def test_bridge_draws_the_services_contacts_and_features() -> None:
    """The kinematics and torque services' contact sets become arrows in the palm frame (the
    torque ones magenta, 2 mm per newton); the vision service's features points on the image."""
    bridge = Bridge()
    out = dict(bridge.on_message("graspstate/torque/contacts", example(TorqueContacts)))
    out |= dict(bridge.on_message("graspstate/kinematics/contacts", example(ContactSet)))
    out |= dict(bridge.on_message("graspstate/vision/features", example(FeatureSet)))
    decoded = {topic: ProtoSchema(msg.get_schema().data).decode(msg.get_schema().name,
                                                                msg.encode())
               for topic, msg in out.items()}
    (torque_entity,) = decoded["/scene/contacts/torque"]["entities"]
    (arrow,) = torque_entity["arrows"]
    assert torque_entity["frame_id"] == "palm"
    assert arrow["color"]["r"] == pytest.approx(TORQUE_CONTACT_RGBA[0])
    # 2 N: 2 mm per newton, at least ARROW_MIN_M
    assert arrow["shaft_length"] + arrow["head_length"] == pytest.approx(
        max(ARROW_MIN_M, ARROW_M_PER_N * 2.0))
    assert decoded["/scene/contacts/kinematics"]["entities"][0]["arrows"]
    (points,) = decoded["/camera/main/features"]["points"]
    assert [(p["x"], p["y"]) for p in points["points"]] == [(320.5, 240.25)]


def _latest_state(bridge: Bridge) -> tuple[Any, ...]:
    """What the snapshot draws from: each mode's estimate (in the Bridge's order), the truth, the
    cameras and the object."""
    return (list(bridge.estimates.items()), bridge.truth, dict(bridge.cameras),
            None if bridge.obj is None else bridge.obj.name)


def test_the_last_message_of_each_key_leaves_the_bridge_as_the_whole_stream(
        tmp_path: Path) -> None:
    """The snapshot feeds a Bridge only the last message of each key (and of each mode's
    estimates, several modes on one key as a live pipeline records them): the latest state it
    draws from equals that of the Bridge fed the whole stream, and the file scan decodes the
    same estimates as the full read."""
    ests = offline.run_estimates(KETCHUP, DEFAULT_MODES, duration_s=1.5)
    end = offline.end_ns(RecordingReader(KETCHUP), 1.2)
    assert end is not None
    whole = Bridge()
    for item in offline.merged(KETCHUP, ests, end):
        whole.on_message(item.key, item.message)
    last = Bridge()
    for item in [*offline.latest_recorded(KETCHUP, end),
                 *(offline.Item(e.stamp_ns, k, e) for k, e in offline.latest_estimates(
                     (k, e) for k, e in ests if e.stamp_ns <= end))]:
        last.on_message(item.key, item.message)
    assert len(whole.estimates) == len(DEFAULT_MODES) and whole.truth is not None
    assert whole.cameras
    assert _latest_state(last) == _latest_state(whole)
    path = tmp_path / "live.mcap"  # every mode on one key, as a recorded pipeline has them
    with RecordingWriter(path) as w:
        for _, est in ests:
            w.write("graspstate/fusion/estimate", est)
    full = offline.latest_estimates(offline.read_estimates(path, end))
    assert offline.read_latest_estimates(path, end) == full
    newest = {e.mode: e.stamp_ns for _, e in ests if e.stamp_ns <= end}
    assert {e.mode: e.stamp_ns for _, e in full} == newest and len(newest) == len(DEFAULT_MODES)
