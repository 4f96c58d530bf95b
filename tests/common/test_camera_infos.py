"""CameraInfos: the camera at a stamp, late and restarted clocks, a new run's start."""

from __future__ import annotations

import msgspec

from graspstate.common.messages import CameraInfo, example
from graspstate.common.vision.camera_infos import CameraInfos

CAM = "graspstate/camera"


def info(stamp_s: float, fx: float = 500.0) -> CameraInfo:
    base = example(CameraInfo)
    K = [fx, *base.K[1:]]
    return msgspec.structs.replace(base, stamp_ns=round(stamp_s * 1e9), K=K)


def test_the_camera_at_a_stamp_is_the_latest_info_at_or_before_it() -> None:
    infos = CameraInfos(history_s=2.0)
    assert infos.add(CAM, info(10.0, 500.0)) and infos.add(CAM, info(10.1, 510.0))
    cam = infos.camera(CAM, round(10.05e9))
    assert cam is not None and cam.K[0, 0] == 500.0
    assert infos.camera(CAM, round(9.9e9)) is None  # before every info
    assert infos.camera("", round(10.2e9)).K[0, 0] == 510.0  # type: ignore[union-attr]


def test_late_infos_are_rejected_but_a_restarted_clock_starts_again() -> None:
    infos = CameraInfos(history_s=2.0, restart_s=1.0)
    for t in (20.0, 20.1, 20.2):
        assert infos.add(CAM, info(t))
    assert not infos.add(CAM, info(20.15))  # a sample overtaken in transit: out of order
    assert not infos.add(CAM, info(20.2))  # a duplicate
    assert infos.add(CAM, info(1.0, 600.0))  # 19 s back: the next recording, a new clock
    assert infos.camera(CAM, round(20.1e9)).K[0, 0] == 600.0  # type: ignore[union-attr]
    assert infos.newest(CAM) == info(1.0, 600.0)


def test_history_is_bounded_and_a_new_run_keeps_only_its_own_infos() -> None:
    infos = CameraInfos(history_s=1.0)
    for i in range(50):
        infos.add(CAM, info(i * 0.1))
    assert infos.camera(CAM, round(3.0e9)) is None  # forgotten: older than the history
    assert infos.camera(CAM, round(4.0e9)) is not None
    infos.keep_since(round(4.5e9))
    assert infos.camera(CAM, round(4.45e9)) is None and infos.camera(CAM, round(4.9e9))
    infos.keep_since(round(10e9))
    assert len(infos) == 0
