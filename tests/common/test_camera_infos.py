"""CameraInfos: the camera at a stamp, late and restarted clocks, a new run's start; InfoPairing."""

from __future__ import annotations

import msgspec

from graspstate.common.messages import CameraInfo, example
from graspstate.common.vision.camera_infos import CameraInfos, InfoPairing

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


def ns(t_s: float) -> int:
    return round(t_s * 1e9)


def test_pairing_waits_for_an_items_own_info_only_while_infos_come_per_image() -> None:
    """A driver publishing one info per image at its stamp: an image that overtook its info
    waits for it (and then finds it); one publishing the info once: images never wait."""
    infos, pairing = CameraInfos(), InfoPairing(max_wait_s=0.5)
    infos.add(CAM, info(1.0))
    assert not pairing.wait(infos, CAM, ns(1.0), ns(1.0))  # the first item does not wait
    pairing.used(infos, CAM, ns(1.0))  # and found an info at its very stamp
    assert pairing.wait(infos, CAM, ns(1.1), ns(1.1))  # its info is on its way
    infos.add(CAM, info(1.1, 510.0))
    assert not pairing.wait(infos, CAM, ns(1.1), ns(1.1))
    assert infos.camera(CAM, ns(1.1)).K[0, 0] == 510.0  # type: ignore[union-attr]
    pairing.used(infos, CAM, ns(1.1))
    static, once = CameraInfos(), InfoPairing()  # a fixed camera: one info at the start
    static.add(CAM, info(0.5))
    for t in (1.0, 1.1, 1.2):
        assert not once.wait(static, CAM, ns(t), ns(t))
        once.used(static, CAM, ns(t))
    # an info lost in transit: the item goes on once a later info has come
    infos.add(CAM, info(1.3))
    assert not pairing.wait(infos, CAM, ns(1.2), ns(1.3))
    pairing.used(infos, CAM, ns(1.2))  # no info at 1.2: not paired any more
    assert not pairing.wait(infos, CAM, ns(1.4), ns(1.4))


def test_pairing_is_learned_from_a_late_info_and_its_wait_is_bounded() -> None:
    """A driver that sends each image before its info: the first image goes on with no info
    of its own, the info stamped as that image makes the camera paired; infos that stop cost one
    wait of at most ``max_wait_s`` of the consumer's clock, then items go on."""
    infos, pairing = CameraInfos(), InfoPairing(max_wait_s=0.5)
    infos.add(CAM, info(0.9))
    assert not pairing.wait(infos, CAM, ns(1.0), ns(1.0))  # nothing learned yet
    pairing.used(infos, CAM, ns(1.0))
    infos.add(CAM, info(1.0))
    pairing.info(CAM, ns(1.0))  # stamped as the image just seen: one info per image
    assert pairing.wait(infos, CAM, ns(1.1), ns(1.1))
    # the infos stop: 1.1 waits while the consumer's clock is within 0.5 s of it
    assert pairing.wait(infos, CAM, ns(1.1), ns(1.5))
    assert not pairing.wait(infos, CAM, ns(1.1), ns(1.6))
    pairing.used(infos, CAM, ns(1.1))  # went on with the info of 1.0: unpaired
    assert not pairing.wait(infos, CAM, ns(1.2), ns(1.6))
    pairing.reset()
    pairing.info(CAM, ns(1.2))  # a new run: the old items are forgotten
    assert not pairing.wait(infos, CAM, ns(1.3), ns(1.3))
