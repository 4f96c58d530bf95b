"""Views and camera pairing that do not depend on timing, in the fusion and vision cores (no
Zenoh) and in the shell's held queries (a real Zenoh session on loopback).

- ``FusionCore.view_ready``: a view query waits for the joint states to reach its stamp and for
  the feature sets it names to be handled;
- a feature set, and an image, that overtook its own CameraInfo (one info per image) waits for
  it, and ends as if the info had come first;
- ``ServiceShell.queryable(ready=...)``: a held query is answered once ready, or after its
  longest wait (counted).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import msgspec
import numpy as np
import pytest

from graspstate.common import messages, transport
from graspstate.common.estimation.estimator import Mode
from graspstate.common.evaluation import load_models
from graspstate.common.messages import CameraInfo, FeatureSet, FeatureSetRef, Image, JointState
from graspstate.common.recording import RecordingReader
from graspstate.common.vision.recorded_features import tag_feature_sets
from graspstate.services.fusion.core import FusionCore
from graspstate.services.shell import ServiceShell
from graspstate.services.vision.core import VisionCore
from tests.helpers import endpoint, free_port, wait_until

KETCHUP = Path(__file__).resolve().parents[2] / "recordings" / "ketchup.mcap"
CAM = "graspstate/camera"


class Stream:
    """The first 1.2 s of ketchup: scene, joint states, infos, images, and the tag sets."""

    def __init__(self) -> None:
        with RecordingReader(KETCHUP) as reader:
            scene = reader.first("graspstate/scene/init")
            assert isinstance(scene, messages.SceneInit)
            self.scene = scene
            first = next(iter(reader.messages(keys=["graspstate/hand/joint_state"]))).stamp_ns
            self.end = first + round(1.2e9)
            msgs = [r.message for r in reader.messages(
                keys=["graspstate/hand/joint_state", "graspstate/camera/info",
                      "graspstate/camera/image"], end_ns=self.end)]
        self.joints = [m for m in msgs if isinstance(m, JointState)]
        self.infos = [m for m in msgs if isinstance(m, CameraInfo)]
        self.images = [m for m in msgs if isinstance(m, Image)]
        _, obj = load_models(self.scene)
        self.sets = [msgspec.structs.replace(s.features, camera=CAM)
                     for s in tag_feature_sets(KETCHUP, obj, 0, end_ns=self.end).sets]
        assert len(self.sets) >= 8


@pytest.fixture(scope="module")
def stream() -> Stream:
    return Stream()


def ref(fs: FeatureSet) -> FeatureSetRef:
    return FeatureSetRef(fs.source, fs.camera, fs.stamp_ns)


def feed_until(core: FusionCore, s: Stream, stamp_ns: int, *, skip_info: int | None = None,
               done: set[int] | None = None) -> None:
    """Joint states and infos up to ``stamp_ns`` (each once, ``done`` remembers), in stamp
    order; ``skip_info``: the stamp of an info held back."""
    done = set() if done is None else done
    items: list[JointState | CameraInfo] = [*s.joints, *s.infos]
    for m in sorted(items, key=lambda m: (m.stamp_ns, isinstance(m, JointState))):
        if m.stamp_ns > stamp_ns or id(m) in done or (m.stamp_ns == skip_info and isinstance(
                m, CameraInfo)):
            continue
        done.add(id(m))
        if isinstance(m, JointState):
            assert core.on_joint_state(m).rejected is None
        else:
            core.on_camera_info(CAM, m)


def test_a_view_waits_for_the_joints_and_the_sets_it_names(stream: Stream) -> None:
    core = FusionCore(Mode.JOINTS_TORQUE_APRILTAG)
    assert core.on_scene(stream.scene).rejected is None
    done: set[int] = set()
    s1, s2 = stream.sets[3], stream.sets[4]
    feed_until(core, stream, s1.stamp_ns, done=done)
    assert not core.on_features(s1).rejected
    query = messages.ViewQuery(stamp_ns=s2.stamp_ns, after=[ref(s1)])
    assert not core.view_ready(query)  # the joints are not at the image yet
    feed_until(core, stream, s2.stamp_ns, done=done)
    assert core.view_ready(query)
    later = messages.ViewQuery(stamp_ns=s2.stamp_ns, after=[ref(s2)])
    assert not core.view_ready(later)  # s2 is not here yet
    # a source this mode does not fuse does not hold the view
    other = FeatureSetRef("extracted", CAM, s2.stamp_ns)
    assert core.view_ready(messages.ViewQuery(stamp_ns=s2.stamp_ns, after=[ref(s1), other]))
    assert not core.on_features(s2).rejected
    assert core.view_ready(later)
    view = core.view(later)
    assert view.found and np.isfinite(view.X_PO).all()


def test_a_set_that_overtook_its_own_info_waits_and_ends_as_if_in_order(stream: Stream) -> None:
    """One info per image (ketchup's camera moves): a set stamped t whose info t is late is
    fused once the info comes, with that info; the estimates equal those of the in-order run."""
    ordered, late = FusionCore(Mode.JOINTS_TORQUE_APRILTAG), FusionCore(Mode.JOINTS_TORQUE_APRILTAG)
    for core in (ordered, late):
        core.on_scene(stream.scene)
    sets = stream.sets[:6]
    held = sets[4]
    done_o: set[int] = set()
    done_l: set[int] = set()
    for fs in sets:
        feed_until(ordered, stream, fs.stamp_ns, done=done_o)
        ordered.on_features(fs)
        if fs is not held:
            feed_until(late, stream, fs.stamp_ns, done=done_l)
            late.on_features(fs)
            continue
        feed_until(late, stream, fs.stamp_ns, done=done_l, skip_info=fs.stamp_ns)
        out = late.on_features(fs)  # its info is late: it waits
        assert out.rejected is None and not out.estimates and late.pending == 1
        assert not late.view_ready(messages.ViewQuery(stamp_ns=fs.stamp_ns + 1,
                                                      after=[ref(fs)]))
        info = next(i for i in stream.infos if i.stamp_ns == fs.stamp_ns)
        out = late.on_camera_info(CAM, info)  # its own info, late
        assert out.rejected is None and late.pending == 0 and out.estimates is not None
        assert late.view_ready(messages.ViewQuery(stamp_ns=fs.stamp_ns, after=[ref(fs)]))
        done_l.add(id(info))
    end = stream.joints[-1].stamp_ns
    feed_until(ordered, stream, end, done=done_o)
    feed_until(late, stream, end, done=done_l)
    a, b = ordered.run, late.run
    assert a is not None and b is not None
    sa, sb = a.filter.state, b.filter.state
    assert sa is not None and sb is not None
    assert np.array_equal(sa.X_PO, sb.X_PO) and np.array_equal(sa.P, sb.P)


def test_an_image_that_overtook_its_own_info_waits_for_it(stream: Stream) -> None:
    """Vision pairs each image with the info of its stamp once infos come one per image: an
    image ahead of its info gives its sets only when the info comes, and the same sets as in
    order."""
    ordered, late = VisionCore(("apriltag",)), VisionCore(("apriltag",))
    for core in (ordered, late):
        assert core.on_scene(stream.scene) is None
    infos = {i.stamp_ns: i for i in stream.infos}
    images = stream.images[:5]
    for image in images:
        assert list(ordered.on_camera_info(CAM, infos[image.stamp_ns])) == []
        want, _ = ordered.on_image(CAM, image)
        if image is images[3]:
            got, reason = late.on_image(CAM, image)  # its info is late
            assert got == [] and reason is None
            got = list(late.on_camera_info(CAM, infos[image.stamp_ns]))
        else:
            assert list(late.on_camera_info(CAM, infos[image.stamp_ns])) == []
            got, _ = late.on_image(CAM, image)
        assert [(f.stamp_ns, f.pixels_px, f.points_O) for f in got] == [
            (f.stamp_ns, f.pixels_px, f.points_O) for f in want]
    for core in (ordered, late):
        core.close()


def test_a_held_query_is_answered_when_ready_or_after_its_longest_wait() -> None:
    ep = endpoint(free_port())
    args = transport.transport_args(listen=[ep])
    args.node, args.status_period = "held-test", 1.0
    ready = {"go": False}
    with ServiceShell(argparse.Namespace(**vars(args)), "test") as shell:
        shell.queryable("q/ready", lambda p: b"answer:" + p, ready=lambda _p: ready["go"],
                        max_wait_s=5.0)
        shell.queryable("q/late", lambda p: b"late:" + p, ready=lambda _p: False,
                        max_wait_s=0.3)
        client = transport.open_session(transport.transport_args(connect=[ep]))
        try:
            time.sleep(0.5)  # the client's routes
            replies: list[str] = []

            def on_reply(r: object) -> None:
                ok, err = getattr(r, "ok", None), getattr(r, "err", None)
                replies.append(ok.payload.to_string() if ok is not None else
                               "error: " + err.payload.to_string())  # type: ignore[union-attr]

            client.get(f"{args.namespace}/q/ready", on_reply, payload=b"1", timeout=10.0)
            wait_until(lambda: shell.held_queries == 1, 5.0, "the query held")
            shell.answer_held()
            assert replies == [] and shell.held_queries == 1  # not ready: still held
            ready["go"] = True
            shell.answer_held()
            wait_until(lambda: replies, 5.0, "the reply")
            assert replies == ["answer:1"] and shell.held_queries == 0
            t0 = time.perf_counter()
            got = client.get(f"{args.namespace}/q/late", payload=b"2", timeout=10.0)
            wait_until(lambda: shell.held_queries == 1, 5.0, "the query held")
            while shell.held_queries and time.perf_counter() - t0 < 5.0:
                shell.answer_held()
                time.sleep(0.02)
            late = [r.ok.payload.to_bytes() for r in got if r.ok is not None]
            assert late == [b"late:2"] and time.perf_counter() - t0 >= 0.3
            assert shell.counters.snapshot()[2].get("query_not_ready") == 1
            # held when the service stops: an error reply, not the querier's timeout
            shell.queryable("q/never", lambda p: p, ready=lambda _p: False, max_wait_s=60.0)
            time.sleep(0.3)  # the client's route to it
            replies.clear()
            client.get(f"{args.namespace}/q/never", on_reply, payload=b"3", timeout=30.0)
            wait_until(lambda: shell.held_queries == 1, 5.0, "the query held")
            shell.__exit__(None, None, None)
            wait_until(lambda: replies, 5.0, "the error reply")
            assert replies == ["error: the service is stopping"]
        finally:
            client.close()
