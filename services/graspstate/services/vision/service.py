"""``graspstate service vision``: feature sets from camera images, published stamped at capture.

Reads (``--input-*``, below the namespace): ``camera/image`` (Image), ``camera/info``
(CameraInfo), ``scene/init`` (SceneInit: the object whose tags and model to look for). Asks
(``extracted`` only): ``fusion/view`` for the estimate at each image's capture time, to render
the virtual view it matches against (naming the last set it published of each source, which
fusion waits for: the view then does not depend on timing). Writes: ``vision/features``
(FeatureSet, ``camera`` = the image key without its last chunk), one per source that found
features in an image, stamped with the image's capture time; fusion fuses them there, however
late they arrive.

Images are handled in arrival order; when more than ``--max-queue`` wait (extraction slower than
the camera), the oldest are dropped and counted (``rejected: stale``), so a live pipeline keeps
up. A paced replay never lets the queue grow that far. Status, progress and liveliness as every
pipeline service (:mod:`graspstate.services.shell`). The sources' parameters come from the
``features`` section of ``--config FILE`` (:mod:`graspstate.common.vision.feature_config`).
"""

from __future__ import annotations

import argparse

import numpy as np

from graspstate.common import messages
from graspstate.common.log import get_logger
from graspstate.common.vision.feature_config import FeatureConfigs
from graspstate.services.shell import (
    ServiceShell,
    ShellError,
    add_key_arguments,
    add_node_arguments,
)
from graspstate.services.vision.core import F64, VisionCore, parse_sources

log = get_logger("vision")

INPUTS = {"image": "camera/image", "camera_info": "camera/info", "scene": "scene/init",
          "view": "fusion/view"}
OUTPUTS = {"features": "vision/features"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_node_arguments(parser, "vision")
    parser.add_argument("--sources", default="apriltag",
                        help="comma-separated: apriltag, extracted (default: %(default)s)")
    parser.add_argument("--max-queue", type=int, default=30, metavar="N",
                        help="images waiting beyond this are dropped, oldest first "
                             "(default: %(default)s)")
    parser.add_argument("--query-timeout", type=float, default=2.0, metavar="S",
                        help="how long the view query may take (default: %(default)s s)")
    add_key_arguments(parser, INPUTS, OUTPUTS)


def run(args: argparse.Namespace) -> int:
    try:
        sources = parse_sources(args.sources)
        if args.max_queue < 1:
            raise ValueError(f"--max-queue is {args.max_queue}, expected >= 1")
        with ServiceShell(args, "vision") as shell:
            return _serve(args, shell, sources)
    except (ValueError, ShellError) as exc:
        log.error("%s", exc)
        return 2


def _serve(args: argparse.Namespace, shell: ServiceShell, sources: tuple[str, ...]) -> int:
    view_key = shell.key(args.input_view)
    querier = shell.session.declare_querier(view_key, timeout=args.query_timeout)

    def view(stamp_ns: int, after: list[messages.FeatureSetRef]) -> tuple[F64, F64] | None:
        request = messages.encode(messages.ViewQuery(stamp_ns=stamp_ns, after=after))
        for reply in querier.get(payload=request):
            if reply.ok is None:
                return None
            got = messages.decode(messages.EstimateView, reply.ok.payload.to_bytes())
            if not got.found:
                return None
            return np.asarray(got.X_PO).reshape(4, 4), np.asarray(got.q_rad)
        return None

    feats: FeatureConfigs = args.features_config or FeatureConfigs()
    core = VisionCore(sources, view if "extracted" in sources else None,
                      tag_config=feats.apriltag, contour_config=feats.extracted)
    image_key = shell.key(args.input_image)
    info_key, scene_key = shell.key(args.input_camera_info), shell.key(args.input_scene)
    features = shell.publisher(args.output_features, block=True)
    for key in (scene_key, info_key, image_key):
        shell.subscribe(key)
    try:
        for item in shell.inputs():
            stamp, rejected = 0, None
            try:
                if item.key == image_key:
                    if shell.queue_depth() >= args.max_queue:
                        shell.handled(item, 0, rejected="stale")
                        continue
                    image = messages.decode(messages.Image, item.data)
                    stamp = image.stamp_ns
                    camera_id = item.key.rsplit("/", 1)[0]
                    core.saw_image(camera_id, stamp)  # images waiting for their info go first
                    for fs in core.retry():
                        shell.publish(features, fs)
                    sets, rejected = core.on_image(camera_id, image)
                    for fs in sets:
                        shell.publish(features, fs)
                elif item.key == info_key:
                    info = messages.decode(messages.CameraInfo, item.data)
                    stamp = info.stamp_ns
                    for fs in core.on_camera_info(item.key.rsplit("/", 1)[0], info):
                        shell.publish(features, fs)
                else:
                    scene = messages.decode(messages.SceneInit, item.data)
                    stamp = scene.stamp_ns
                    rejected = core.on_scene(scene)
                    for fs in core.retry():
                        shell.publish(features, fs)
            except (messages.MessageError, ValueError) as exc:
                rejected = "bad_message"
                log.warning("%s: %s", item.key, exc)
            if rejected is not None and rejected != "stale":
                log.debug("%s at %d rejected: %s", item.key, stamp, rejected)
            shell.handled(item, stamp, rejected=rejected)
    finally:
        core.close()
    return 0
