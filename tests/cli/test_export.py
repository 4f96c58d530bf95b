"""``graspstate export --foxglove``: a short part of a shipped recording, read back with the
``mcap`` reader. Every channel has a Foxglove schema, every message decodes with it, and the
transforms form one tree rooted at the palm; the layout file names channels the export has."""

from __future__ import annotations

import json
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from graspstate.cli import main
from graspstate.services.foxglove.core import PALM, TOPIC_TF
from graspstate.services.foxglove.layout import layout_json
from graspstate.services.foxglove.protobuf import ProtoSchema
from tests.conftest import REPO

RECORDINGS = REPO / "recordings"
LAYOUT = REPO / "docs" / "foxglove" / "graspstate_layout.json"


def read_foxglove_mcap(path: Path) -> tuple[dict[str, str], dict[str, list[tuple[int, Any]]]]:
    """Topic -> schema name, and topic -> [(log time, decoded message)] of an exported file;
    asserts that every channel is protobuf with a Foxglove schema and every message decodes."""
    schemas: dict[str, str] = {}
    messages: dict[str, list[tuple[int, Any]]] = defaultdict(list)
    decoders: dict[int, ProtoSchema] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        for channel in summary.channels.values():
            schema = summary.schemas[channel.schema_id]
            assert schema.name.startswith("foxglove."), (channel.topic, schema.name)
            assert schema.encoding == "protobuf" and channel.message_encoding == "protobuf"
            schemas[channel.topic] = schema.name
        last = 0
        for maybe_schema, channel, message in reader.iter_messages(log_time_order=True):
            assert maybe_schema is not None
            schema = maybe_schema
            decoder = decoders.setdefault(schema.id, ProtoSchema(schema.data))
            messages[channel.topic].append((message.log_time,
                                            decoder.decode(schema.name, message.data)))
            assert message.log_time >= last
            last = message.log_time
    return schemas, dict(messages)


def check_tree(messages: dict[str, list[tuple[int, Any]]]) -> set[str]:
    """Every frame has one parent and its chain of parents ends at the palm: the frames."""
    parent: dict[str, str] = {}
    for _, msg in messages[TOPIC_TF]:
        for tf in msg["transforms"]:
            child, p = tf["child_frame_id"], tf["parent_frame_id"]
            assert child != PALM and parent.setdefault(child, p) == p, (child, p, parent)
    for frame in parent:
        seen = {frame}
        while frame != PALM:
            frame = parent[frame]
            assert frame not in seen, f"cycle through {frame}"
            seen.add(frame)
    return set(parent)


def stamp_ns(ts: dict[str, int]) -> int:
    return ts["seconds"] * 1_000_000_000 + ts["nanos"]


def test_export_has_foxglove_schemas_decodes_and_one_tree(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "ketchup_fox.mcap"
    assert main(["export", str(RECORDINGS / "ketchup.mcap"), "--foxglove", str(out),
                 "--duration", "2.5"]) == 0
    captured = capsys.readouterr()
    assert f"{out}: " in captured.out
    assert "export: 10/10" in captured.err  # not a terminal: plain progress lines

    schemas, messages = read_foxglove_mcap(out)
    modes = ("rigid", "joints", "joints_torque")
    expected = {TOPIC_TF: "foxglove.FrameTransforms", "/scene/hand": "foxglove.SceneUpdate",
                "/scene/object_truth": "foxglove.SceneUpdate",
                "/camera/main/image": "foxglove.CompressedImage",
                "/camera/main/calibration": "foxglove.CameraCalibration",
                "/camera/main/annotations": "foxglove.ImageAnnotations"}
    for m in modes:
        expected |= {f"/metrics/{m}": "foxglove.JointStates",
                     f"/scene/object_estimate/{m}": "foxglove.SceneUpdate",
                     f"/scene/contacts/{m}": "foxglove.SceneUpdate"}
    assert expected.items() <= schemas.items(), schemas

    frames = check_tree(messages)
    assert {"object_truth", "camera/main", *(f"object_estimate/{m}" for m in modes)} <= frames
    assert {"index_distal", "thumb_distal"} <= frames  # hand links by their URDF names
    # the first 2.5 s of joint states (200 Hz), at their stamps (log time = header stamp)
    metric_times = [t for t, _ in messages["/metrics/joints"]]
    assert len(metric_times) == 501 and (metric_times[-1] - metric_times[0]) == 2_500_000_000
    for t, msg in messages[TOPIC_TF][:50]:
        assert all(stamp_ns(tf["timestamp"]) == t for tf in msg["transforms"])
    # 26 images (10 Hz) with the recorded JPEG and the overlays of the estimates and truth
    assert len(messages["/camera/main/image"]) == 26
    _, ann = messages["/camera/main/annotations"][-1]
    assert {"truth", "rigid", "joints", "joints+torque"} <= {t["text"] for t in ann["texts"]}
    # errors and NEES against the truth on every estimate
    names = Counter(j["name"] for _, m in messages["/metrics/joints_torque"] for j in m["joints"])
    assert names["pos_err_mm"] == names["nees"] == names["health_level"] == 501

    # The layout file is the generator's, and its topics are in the export (or live-only).
    assert LAYOUT.read_text() == layout_json()
    layout = json.loads(LAYOUT.read_text())
    live_only = {"/scene/contacts/kinematics", "/scene/contacts/torque", "/camera/main/features"}
    three_d = layout["configById"]["3D!graspstate"]
    assert three_d["followTf"] == PALM
    assert set(three_d["topics"]) - live_only <= set(schemas)
    image = layout["configById"]["Image!graspstate"]["imageMode"]
    assert {image["imageTopic"], image["calibrationTopic"]} <= set(schemas)
    assert set(image["annotations"]) - live_only <= set(schemas)
    for plot in ("Plot!errors", "Plot!nees"):
        for series in layout["configById"][plot]["paths"]:
            assert series["value"].split(".joints[", 1)[0] in schemas, series


def test_export_of_several_recordings_and_of_recorded_estimates(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    est = tmp_path / "pen_est.mcap"
    assert main(["eval", str(RECORDINGS / "pen.mcap"), "--duration", "1", "--modes", "joints",
                 "--record", str(est)]) == 0
    # pen with the recorded estimates: no evaluation
    with_est = tmp_path / "pen_fox.mcap"
    assert main(["export", str(RECORDINGS / "pen.mcap"), "--foxglove", str(with_est),
                 "--estimates", str(est), "--duration", "1", "--no-tags"]) == 0
    pen_schemas, pen_messages = read_foxglove_mcap(with_est)
    assert "/metrics/joints" in pen_schemas and "/metrics/rigid" not in pen_schemas
    assert "/scene/hand" in pen_schemas and "/camera/main/image" in pen_schemas
    check_tree(pen_messages)
    capsys.readouterr()
    # two recordings evaluated: one file each
    out = tmp_path / "fox.mcap"
    assert main(["export", str(RECORDINGS / "pen.mcap"), str(RECORDINGS / "brush.mcap"),
                 "--foxglove", str(out), "--duration", "0.5", "--modes", "rigid",
                 "--no-tags"]) == 0
    captured = capsys.readouterr()
    assert "export: 20/20" in captured.err
    pen, brush = tmp_path / "fox-pen.mcap", tmp_path / "fox-brush.mcap"
    assert str(pen) in captured.out and str(brush) in captured.out
    for path in (pen, brush):
        schemas, messages = read_foxglove_mcap(path)
        assert "/metrics/rigid" in schemas and "/metrics/joints" not in schemas
        check_tree(messages)
        # no tag detection asked for: the annotations have the outlines only
        _, ann = messages["/camera/main/annotations"][-1]
        assert ann["texts"] and not any(t["text"].startswith("tag") for t in ann["texts"])

    # The eval --record output alone: estimates and truth, no scene, images or joints.
    alone = tmp_path / "alone.mcap"
    assert main(["export", str(est), "--foxglove", str(alone)]) == 0
    schemas, messages = read_foxglove_mcap(alone)
    assert {"/metrics/joints", TOPIC_TF} <= set(schemas)
    assert check_tree(messages) == {"object_estimate/joints", "object_truth"}


def test_export_errors_are_one_line_and_exit_2(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap")
    assert main(["export", str(bad), "--foxglove", str(tmp_path / "o.mcap")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("graspstate export: ") and "not an MCAP file" in err[-1]
    assert main(["export", str(RECORDINGS / "pen.mcap"), "--foxglove",
                 str(tmp_path / "no" / "o.mcap")]) == 2
    assert "no folder" in capsys.readouterr().err
    assert main(["export", str(RECORDINGS / "pen.mcap"), "--foxglove", str(tmp_path / "o.mcap"),
                 "--estimates", str(bad), "--estimates", str(bad)]) == 2
    assert "2 files for 1 recordings" in capsys.readouterr().err
