"""``graspstate bench`` over Zenoh: joint_state -> estimate latency through the pipeline processes.

The bench process opens a Zenoh router on loopback and starts ``kinematics``, ``torque`` and
``fusion`` (``joints+torque``, contacts asked of the other two) as their own processes, connected
to it. It then publishes the joint states of a recording at a fixed rate on the wall clock, like a
hand driver, and takes the time from each ``put`` to the arrival of the estimate with the same
stamp (both clocks are the bench's ``time.perf_counter``): what a controller on the same host
waits. A rate other than the recording's gets the recorded motion at its own speed, resampled
(:func:`resampled`): a hand publishing at 1 kHz moves as fast as one publishing at 200 Hz, so
every rate plays the same seconds of the grasp and each fusion step (at the configured rate in
sensor time) sees the same motion. Until 2026-12-24 the 1 kHz row re-stamped the recorded
states 1 ms apart instead: the whole recording played five times as fast (docs/results.md).

Reported per rate: median, p99 and max latency (ms) to the first estimate of each stamp (for a
fusion step, the interim one the fusion service publishes at once:
:mod:`graspstate.common.estimation.interim`), to its final estimate (the fused one, or a
predicted one stepped after a fusion step), and to the final estimates of the fusion steps alone
(predict, contact queries, update: the IEKF iterations make their tail); the final estimates
received of those sent.
"""

from __future__ import annotations

import threading
import time
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import zenoh
from numpy.typing import NDArray

from graspstate.cli.launch import entry_point
from graspstate.common import messages, transport
from graspstate.common.log import get_logger
from graspstate.common.recording import RecordingReader
from graspstate.common.timing import latency_stats

log = get_logger("bench.pipeline")

NODES = (("kinematics", ["kinematics"]), ("torque", ["torque"]),
         ("fusion", ["fusion", "--estimator", "joints+torque"]))


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def resampled(jss: list[messages.JointState], rate_hz: float, n: int,
              t0_ns: int) -> list[messages.JointState]:
    """The first ``n`` joint states of the recorded ones resampled at ``rate_hz``
    (:func:`graspstate.cli.bench.upsampled`: positions and torques interpolated in the recorded
    time), numbered from 0 and stamped from ``t0_ns`` on."""
    from graspstate.cli.bench import upsampled

    out = upsampled(jss, rate_hz)[:n]
    if len(out) < n:
        raise ValueError(f"resampled: {n} states asked, the recording gives {len(out)} at "
                         f"{rate_hz:g} Hz")
    period_ns = round(1e9 / rate_hz)
    return [msgspec.structs.replace(js, stamp_ns=t0_ns + k * period_ns, seq=k)
            for k, js in enumerate(out)]


def pipeline_latency(recording: Path, rates_hz: tuple[float, ...] = (200.0, 1000.0),
                     seconds: float = 8.0, log_dir: Path | None = None,
                     fusion_args: tuple[str, ...] = ()) -> dict[str, Any]:
    """Latency rows (one per rate) of the joint modes' pipeline on ``recording``'s joint states;
    ``fusion_args``: more flags for the fusion service (e.g. ``--no-interim``)."""
    import subprocess
    import tempfile

    with RecordingReader(recording) as reader:
        scene = reader.first("graspstate/scene/init")
        jss = [r.message for r in reader.messages(keys=["graspstate/hand/joint_state"])]
    if not isinstance(scene, messages.SceneInit) or not jss:
        raise ValueError(f"{recording}: needs a SceneInit and joint states")
    ep = f"tcp/127.0.0.1:{_free_port()}"
    logs = Path(log_dir or tempfile.mkdtemp(prefix="graspstate-bench-"))
    rows: list[dict[str, Any]] = []
    with ExitStack() as stack:
        router = transport.open_session(transport.transport_args(listen=[ep], mode="router"))
        stack.callback(router.close)
        procs = []
        for node, argv in NODES:
            out = stack.enter_context(open(logs / f"{node}.log", "wb"))
            extra = list(fusion_args) if node == "fusion" else []
            procs.append(subprocess.Popen([*entry_point(), "service", *argv, *extra,
                                           "--connect", ep],
                                          stdout=out, stderr=subprocess.STDOUT))
        stack.callback(_stop, procs)
        missing = transport.wait_for_tokens(
            router, [transport.health_key("graspstate", n) for n, _ in NODES], 60.0)
        if missing:
            raise RuntimeError(f"pipeline did not start (no token on {missing}); logs in {logs}")
        for run, rate in enumerate(rates_hz):
            rows.append(_one_rate(router, scene, jss, rate, seconds, run))
    return {"recording": str(recording), "rows": rows, "log_dir": str(logs)}


def _stop(procs: list[Any]) -> None:
    for p in procs:
        p.terminate()
    for p in procs:
        try:
            p.wait(10)
        except Exception:
            p.kill()


def _one_rate(router: zenoh.Session, scene: messages.SceneInit, jss: list[Any], rate_hz: float,
              seconds: float, run: int) -> dict[str, Any]:
    period_ns = round(1e9 / rate_hz)
    # every state of the recording's span at this rate, or the first `seconds` of them
    span_ns = jss[-1].stamp_ns - jss[0].stamp_ns
    n = min(span_ns // period_ns + 1, round(seconds * rate_hz))
    t0_ns = scene.stamp_ns + run * 10**12  # a new run per rate: a SceneInit with its own stamp
    sent_at: dict[int, float] = {}
    first: dict[int, float] = {}  # stamp -> arrival of its first estimate (interim or final)
    final: dict[int, tuple[float, bool]] = {}  # stamp -> (arrival, predicted) of the final one
    lock = threading.Lock()
    done = threading.Event()

    def on_estimate(sample: zenoh.Sample) -> None:
        t = time.perf_counter()
        est = messages.decode(messages.GraspEstimate, sample.payload.to_bytes())
        with lock:
            first.setdefault(est.stamp_ns, t)
            if "interim" not in est.flags:
                final[est.stamp_ns] = (t, "predicted" in est.flags)
            if len(final) >= n:
                done.set()

    sub = router.declare_subscriber("graspstate/fusion/estimate", on_estimate)
    pub_scene = transport.declare_publisher(router, "graspstate/scene/init", block=True)
    pub = transport.declare_publisher(router, "graspstate/hand/joint_state", block=True)
    time.sleep(0.5)
    pub_scene.put(messages.encode(msgspec.structs.replace(scene, stamp_ns=t0_ns)))
    time.sleep(0.5)  # the models load on the first SceneInit
    payloads = [messages.encode(js) for js in resampled(jss, rate_hz, n, t0_ns)]
    start = time.perf_counter() + 0.05
    for i, data in enumerate(payloads):
        due = start + i / rate_hz
        while (wait := due - time.perf_counter()) > 0:
            time.sleep(min(wait, 0.0005) if wait < 0.002 else wait - 0.001)
        sent_at[t0_ns + i * period_ns] = time.perf_counter()
        pub.put(data)
    done.wait(30.0)
    sub.undeclare()
    pub.undeclare()
    pub_scene.undeclare()
    with lock:
        firsts = np.array([first[s] - t for s, t in sent_at.items() if s in first])
        finals = [(final[s][0] - t, final[s][1]) for s, t in sent_at.items() if s in final]
    lat = np.array([v for v, _ in finals])
    fused = np.array([v for v, was_predicted in finals if not was_predicted])

    def row(prefix: str, values: NDArray[np.float64]) -> dict[str, Any]:
        if not len(values):
            return {}
        stats = latency_stats(values.tolist(), unit="ms", digits=3)
        return {**{f"{prefix}_{k}": v for k, v in stats.items()},
                f"{prefix}_max_ms": round(float(values.max()) * 1e3, 3)}

    return {"rate_hz": rate_hz, "sent": n, "received": len(finals), "fusion_steps": len(fused),
            **row("latency", firsts), **row("final_latency", lat),
            **row("fused_latency", fused)}


def format_rows(result: dict[str, Any]) -> list[str]:
    """Report lines of :func:`pipeline_latency`."""
    lines = ["joint_state -> estimate over Zenoh (kinematics, torque, fusion as processes; "
             f"{Path(result['recording']).name}), median / p99 / max ms:"]
    nan = float("nan")

    def cell(r: dict[str, Any], prefix: str) -> str:
        return (f"{r.get(f'{prefix}_median_ms', nan):.2f} / {r.get(f'{prefix}_p99_ms', nan):.2f}"
                f" / {r.get(f'{prefix}_max_ms', nan):.2f}")

    for r in result["rows"]:
        lines.append(f"  {r['rate_hz']:6.0f} Hz: first estimate {cell(r, 'latency')}; final "
                     f"{cell(r, 'final_latency')}; fusion steps' final "
                     f"{cell(r, 'fused_latency')}; {r['received']}/{r['sent']} estimates, "
                     f"{r['fusion_steps']} fusion steps")
    return lines
