"""The demo's pipeline run: launch the graph, play recordings through it, collect and score.

:func:`run_pipeline` starts the nodes of a launch file (:class:`~graspstate.cli.launch.Launcher`,
one process per node, a Zenoh router on the host's endpoint), then for each recording:

1. publishes its sensor keys (``scene/init``, ``hand/joint_state``, ``camera/info``,
   ``camera/image``: what a driver publishes; never the truth) in stamp order, the camera's
   ``window + CAMERA_LEAD_S`` early, paced by the nodes'
   progress (:class:`~graspstate.services.player.core.ProgressPacer`: no node falls more
   than the window behind, nothing is dropped, as fast as the pipeline goes);
2. collects every ``fusion/estimate`` (one stream per fusion node, told apart by ``mode``), keeps
   for each stamp the last one published (a ``corrected`` estimate replaces the one first
   published after a late feature set), and writes them all to ``OUT/<stem>-pipeline.mcap``;
3. scores them against the recording's ground truth exactly as offline evaluation does
   (:func:`graspstate.common.evaluation.score`).

The nodes stay up across recordings; each recording's SceneInit starts a new run in them.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import zenoh

from graspstate.common import messages, transport
from graspstate.common.evaluation import RecordingResult, Track, find_key, score
from graspstate.common.launch_graph import LaunchGraph
from graspstate.common.log import get_logger
from graspstate.common.messages import GraspEstimate, GroundTruth, SceneInit
from graspstate.common.recording import RecordingError, RecordingReader, RecordingWriter
from graspstate.services.player.core import PaceError, ProgressPacer

log = get_logger("demo.pipeline")

SENSOR_KEYS = ("scene/init", "hand/joint_state", "camera/info", "camera/image")
PACE_WINDOW_S = 0.25  # recorded seconds a node may lag behind the replay
PACED_SERVICES = ("fusion", "vision")
# Camera messages go out this much (beyond the window) ahead of the joint states of their time:
# vision's sets then reach fusion before fusion passes their capture time, so no rollback is
# needed (results do not depend on it: sets are fused at their capture time either way).
CAMERA_LEAD_S = 0.05


class _ScoredEstimate(msgspec.Struct, tag="GraspEstimate"):
    """The fields of a GraspEstimate that scoring reads (decoding only these is ~10x faster)."""

    stamp_ns: int
    mode: str
    X_PO: messages.Pose
    pose_covariance: list[float]
    flags: list[str] = []
    feature_sets_fused: int = 0


_score_view = msgspec.msgpack.Decoder(_ScoredEstimate)


@dataclass
class _Collected:
    """The estimates of one recording, per mode: the last one published for each stamp."""

    by_mode: dict[str, dict[int, _ScoredEstimate]] = field(default_factory=dict)
    count: int = 0
    corrected: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock)

    def add(self, est: _ScoredEstimate) -> None:
        with self.lock:
            self.by_mode.setdefault(est.mode, {})[est.stamp_ns] = est
            self.count += 1
            self.corrected += "corrected" in est.flags


def fusion_modes(graph: LaunchGraph) -> list[str]:
    """The ``--estimator`` of each enabled fusion node, in file order."""
    return [str(n.params.get("estimator", "joints+torque")) for n in graph.nodes
            if n.enabled and n.service == "fusion"]


def renders_views(graph: LaunchGraph) -> bool:
    """Whether an enabled vision node extracts features (renders fusion's estimate)."""
    return any("extracted" in str(n.params.get("sources", "apriltag"))
               for n in graph.nodes if n.enabled and n.service == "vision")


def paced_nodes(graph: LaunchGraph) -> list[str]:
    """The enabled nodes whose progress paces the replay (fusion and vision)."""
    return [n.id for n in graph.nodes if n.enabled and n.service in PACED_SERVICES]


def play_recording(session: zenoh.Session, namespace: str, path: Path, nodes: list[str],
                   out_dir: Path, *, window_s: float = PACE_WINDOW_S,
                   modes: list[str] | None = None, duration_s: float | None = None,
                   camera_lead_s: float | None = CAMERA_LEAD_S,
                   stall_timeout_s: float = 60.0,
                   on_progress: Callable[[float], None] | None = None) -> RecordingResult:
    """Play ``path`` (its first ``duration_s`` seconds of joint states, if given) through the
    running pipeline and score what fusion published. ``camera_lead_s``: the camera's messages
    go ``window + camera_lead_s`` early (None: in stamp order, as extracted features need: they
    render the estimate at the image's capture time, which fusion must have reached)."""
    reader = RecordingReader(path)
    keys = [c.key for c in reader.channels()]
    scene_key = find_key(keys, "scene/init", path)
    gt_key = find_key(keys, "ground_truth", path)
    sensor = [k for k in keys if any(k == s or k.endswith("/" + s) for s in SENSOR_KEYS)]
    scene = reader.first(scene_key)
    if not isinstance(scene, SceneInit):
        raise RecordingError(f"{path}: `{scene_key}` holds no SceneInit")
    pacer = ProgressPacer(nodes, window_s)
    collected = _Collected()
    out_path = out_dir / f"{path.stem}-pipeline.mcap"
    writer = RecordingWriter(out_path)
    write_lock = threading.Lock()

    def on_estimate(sample: zenoh.Sample) -> None:
        # Only what scoring reads, without the full message's checks (the file keeps the bytes
        # as published; `graspstate info` / eval decode them in full).
        data = sample.payload.to_bytes()
        est = _score_view.decode(data)
        collected.add(est)
        with write_lock:
            writer.write_raw(f"{namespace}/eval/{est.mode}/estimate", data, est.stamp_ns,
                             GraspEstimate)

    def on_node_progress(node: str) -> Callable[[zenoh.Sample], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            pacer.on_progress(messages.decode(messages.Progress, sample.payload.to_bytes()), node)
        return on_sample

    declared: list[Any] = [session.declare_subscriber(f"{namespace}/fusion/estimate",
                                                      on_estimate)]
    declared += [session.declare_subscriber(f"{namespace}/progress/{n}", on_node_progress(n))
                 for n in nodes]
    targets = {k: f"{namespace}/{_suffix(k)}" for k in sensor}
    pubs = {k: transport.declare_publisher(session, t, block=True) for k, t in targets.items()}
    declared += list(pubs.values())
    truth = Track()
    t_start = time.perf_counter()
    try:
        unmatched = transport.wait_matched(pubs.values(), 10.0)
        if unmatched:
            log.warning("some sensor keys have no subscriber: %s", ", ".join(unmatched))
        first = last = None
        free_until, window_ns = -1, round(window_s * 1e9)  # times up to free_until go unchecked
        js_info = {c.key: c for c in reader.channels()}[find_key(keys, "hand/joint_state", path)]
        end_ns = None if duration_s is None else js_info.first_ns + round(duration_s * 1e9)
        span = max(1, (js_info.last_ns if end_ns is None else min(end_ns, js_info.last_ns))
                   - js_info.first_ns)
        lead_ns = 0 if camera_lead_s is None else window_ns + round(camera_lead_s * 1e9)
        queue = []  # (emission time, file order, message): camera keys lead_ns early
        for i, rec in enumerate(reader.messages(keys=[*sensor, gt_key], end_ns=end_ns,
                                                decode=False)):
            if rec.key == gt_key:
                gt = messages.decode(GroundTruth, rec.data)
                truth.append(gt.stamp_ns, gt.X_PO.matrix())
                continue
            camera = rec.key.endswith(("camera/image", "camera/info"))
            queue.append((rec.stamp_ns - (lead_ns if camera else 0), i, rec))
        queue.sort(key=lambda item: item[:2])
        for t, _, rec in queue:
            if t > free_until:
                pacer.wait(t, first_timeout_s=60.0, stall_timeout_s=stall_timeout_s)
                # Up to here later messages need no check: what was published is handled far
                # enough (clear_until), and what comes next is stamped at or after t.
                bound = pacer.clear_until()
                free_until = min(t + window_ns - 1, bound if bound is not None else t + window_ns)
            pacer.published(targets[rec.key], t)
            pubs[rec.key].put(rec.data)
            if rec.key == scene_key:
                # A barrier: samples of different keys may be delivered in another order than
                # they were put, and a joint state before its run's SceneInit is rejected.
                pacer.wait(None, first_timeout_s=60.0, stall_timeout_s=stall_timeout_s)
                free_until = -1
            first = rec.stamp_ns if first is None else min(first, rec.stamp_ns)
            last = rec.stamp_ns if last is None else max(last, rec.stamp_ns)
            if on_progress is not None:
                on_progress(min(1.0, max(0.0, (t - js_info.first_ns) / span)))
        pacer.wait(None, first_timeout_s=60.0, stall_timeout_s=stall_timeout_s)
        time.sleep(0.05)  # the last estimates travel beside the last progress
    finally:
        for d in declared:
            d.undeclare()
        with write_lock:
            writer.close()
    wall = time.perf_counter() - t_start
    results = []
    for mode, stamped in collected.by_mode.items():
        track = Track()
        for stamp in sorted(stamped):
            est = stamped[stamp]
            track.append(stamp, est.X_PO.matrix(),
                         np.asarray(est.pose_covariance, dtype=float).reshape(6, 6))
        res = score(mode, track, truth, len(stamped), wall, start_ns=first)
        # the count the last estimate carries (a set fused after the last joint state is not in
        # it; eval counts it)
        results.append(replace(res, feature_sets=max(
            (e.feature_sets_fused for e in stamped.values()), default=0)))
    log.info("%s: %d estimates (%d corrected) in %.1f s", path.name, collected.count,
             collected.corrected, wall)
    duration = 0.0 if first is None or last is None else (last - first) * 1e-9
    if modes is not None:  # the launch file's order, not the order the first estimates came in
        results.sort(key=lambda r: modes.index(r.mode) if r.mode in modes else len(modes))
    return RecordingResult(str(path), scene.scenario, duration, tuple(results))


def _suffix(recorded_key: str) -> str:
    for s in SENSOR_KEYS:
        if recorded_key == s or recorded_key.endswith("/" + s):
            return s
    raise ValueError(recorded_key)


class PipelineError(RuntimeError):
    """The pipeline did not start or did not keep up; one line saying which node and why."""


def _cpu_seconds(pid: int | None) -> float | None:
    """User + system CPU time (s) of process ``pid`` so far, from /proc (None elsewhere)."""
    if pid is None:
        return None
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    import os

    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run_pipeline(launch_file: Path, paths: list[Path], out_dir: Path, *,
                 port: int | None = None, host: str | None = None,
                 on_result: Callable[[RecordingResult], None] | None = None,
                 disable: tuple[str, ...] = (),
                 ) -> tuple[list[RecordingResult], dict[str, Any]]:
    """Launch ``launch_file``'s host (default: its only one), play every recording through it,
    stop it; the results and the ``pipeline`` object of the demo's JSON. ``on_result`` gets
    each recording's result as soon as it is scored; ``disable``: node ids to leave off (those
    the file does not have are ignored)."""
    from graspstate.cli.launch import Launcher, LaunchStartError
    from graspstate.common.launch_graph import LaunchError, load_graph
    from graspstate.common.progress import Progress

    try:
        graph = load_graph(launch_file)
        present = {n.id for n in graph.nodes}
        graph = load_graph(launch_file, disable=[d for d in disable if d in present])
        host = host or graph.default_host()
        if port is not None:
            graph = graph.with_host(host, listen=[f"tcp/127.0.0.1:{port}"])
    except LaunchError as exc:
        raise PipelineError(str(exc)) from None
    nodes = paced_nodes(graph)
    if not fusion_modes(graph):
        raise PipelineError(f"{launch_file}: no enabled fusion node: nothing to score")
    results: list[RecordingResult] = []
    t0 = time.perf_counter()
    try:
        launcher = Launcher(graph, host, out_dir / "logs")
        launcher.start()
    except LaunchStartError as exc:
        raise PipelineError(f"{exc} (is another pipeline running? --port N picks another "
                            "port)") from None
    except LaunchError as exc:
        raise PipelineError(str(exc)) from None
    try:
        with Progress("starting the pipeline", total=len(launcher.node_ids)) as bar:
            def on_up(missing: list[str]) -> None:
                up = len(launcher.node_ids) - len(missing)
                if up > bar.done:
                    bar.advance(up - bar.done,
                                detail=("waiting for " + ", ".join(missing)) if missing else "")
            missing = launcher.wait_ready(180.0, on_up)
        if missing:
            raise PipelineError(launcher.failure or "nodes did not come up: "
                                + ", ".join(missing) + f" (logs in {launcher.log_dir})")
        cpu0 = {i: _cpu_seconds(info.pid) for i, info in launcher.status().items()}
        own0 = time.process_time()
        t_play = time.perf_counter()
        session = transport.open_session(transport.transport_args(
            connect=[launcher.endpoint], namespace=graph.namespace))
        seen: dict[str, list[messages.ServiceStatus]] = {}

        def on_status(sample: zenoh.Sample) -> None:
            st = messages.decode(messages.ServiceStatus, sample.payload.to_bytes())
            if st.rate_hz > 0:  # a second in which it handled something
                seen.setdefault(st.node, []).append(st)

        status_sub = session.declare_subscriber(f"{graph.namespace}/status/*", on_status)
        try:
            for path in paths:
                with Progress(f"pipeline {path.name}", total=10) as bar:
                    def on_progress(share: float, bar: Progress = bar) -> None:
                        tenths = int(10 * share)
                        if tenths > bar.done:
                            bar.advance(tenths - bar.done)
                    try:
                        results.append(play_recording(
                            session, graph.namespace, path, nodes, out_dir,
                            on_progress=on_progress, modes=fusion_modes(graph),
                            camera_lead_s=None if renders_views(graph) else CAMERA_LEAD_S))
                        if on_result is not None:
                            on_result(results[-1])
                    except PaceError as exc:
                        raise PipelineError(f"{path.name}: {exc} (logs in "
                                            f"{launcher.log_dir})") from None
        finally:
            status_sub.undeclare()
            session.close()
        play_s = time.perf_counter() - t_play
        own_share = (time.process_time() - own0) / play_s if play_s > 0 else None
        time.sleep(1.1)  # one more status from every node, with the last counts
        info = _pipeline_info(launcher, cpu0, play_s, seen)
    finally:
        launcher.stop()
    info.update({"launch": str(launch_file), "host": host, "wall_s": time.perf_counter() - t0,
                 "play_s": play_s, "player_cpu_share": own_share})
    return results, info


def _pipeline_info(launcher: Any, cpu0: dict[str, float | None], play_s: float,
                   seen: dict[str, list[messages.ServiceStatus]]) -> dict[str, Any]:
    """Each node's counts (its last status), latency over the play (the median of its
    per-second medians, the largest of its per-second p99s: ms, receipt to output) and CPU
    share (CPU seconds over the play's wall seconds)."""
    nodes = []
    for node_id, info in launcher.status().items():
        st = info.status
        cpu1 = _cpu_seconds(info.pid)
        c0 = cpu0.get(node_id)
        busy = seen.get(node_id, [])
        nodes.append({
            "id": node_id, "service": info.service, "host": info.host, "pid": info.pid,
            "state": info.state, "restarts": info.restarts,
            "received": sum(st.received.values()) if st else 0,
            "sent": sum(st.sent.values()) if st else 0,
            "rejected": dict(st.rejected) if st else {},
            "latency_median_ms": float(np.median([x.latency_median_ms for x in busy]))
            if busy else 0.0,
            "latency_p99_ms": max((x.latency_p99_ms for x in busy), default=0.0),
            "cpu_share": (None if cpu1 is None or c0 is None or play_s <= 0
                          else round((cpu1 - c0) / play_s, 3)),
        })
    return {"nodes": nodes}
