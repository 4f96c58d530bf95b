"""The client side of the two-namespace test (``tests/services/test_two_hosts.py``), as a process.

A Zenoh session belongs to the network namespace it was opened in, so the test runs its clients
with ``ip netns exec NS .venv/bin/python -m tests.two_hosts_client ...``; each prints one JSON
object on stdout (logs on stderr).

``play``: wait for the nodes' liveliness tokens, play a recording through the running pipeline
paced by the nodes' progress (:func:`graspstate.cli.demo_pipeline.play_recording`) and print
every mode's scores (full floats: ``to_json`` rounds to 4 places)::

    python -m tests.two_hosts_client play --connect tcp/127.0.0.1:7447 \\
        --launch launch/two-pcs.yaml --recording R.mcap --out DIR --wait-for kinematics ...

``latency``: joint_state -> estimate through the running pipeline, like a hand driver and a
controller on this side: a new run (a SceneInit with its own stamp), then the recording's joint
states published at RATE on the wall clock (re-stamped 1/RATE apart), timing each ``put`` to
the first estimate with that stamp, per mode (``time.perf_counter`` of this process both ends)::

    python -m tests.two_hosts_client latency --connect tcp/127.0.0.1:7447 \\
        --recording recordings/ketchup.mcap --rate 200 --rate 1000 --seconds 5

Per mode: median, p99 and max (ms) of all estimates, of the fusion steps (``fused``: those that
asked kinematics and torque) and of the predictions; ``--dump PREFIX`` writes each estimate's
latency. Connect to the router of the namespace the client runs in (its launcher's, as a driver
on that PC would). A client reaching the *other* PC's router must be ``--mode client``: a peer is
told the nodes' own (random-port) endpoints there and expects to reach them directly, so where
only the router's port is reachable (a firewall; the relay of ``tests/netns.py``) it receives
nothing.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import threading
import time
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import zenoh

from graspstate.common import messages, transport


def _session(connect: str, namespace: str, mode: str = "peer") -> zenoh.Session:
    return transport.open_session(transport.transport_args(connect=[connect], mode=mode,
                                                           namespace=namespace))


def _wait_tokens(session: zenoh.Session, namespace: str, names: list[str],
                 timeout_s: float) -> tuple[list[str], float]:
    t0 = time.monotonic()
    missing = transport.wait_for_tokens(
        session, [transport.health_key(namespace, n) for n in names], timeout_s)
    return [m.rsplit("/", 1)[-1] for m in missing], time.monotonic() - t0


def play(args: argparse.Namespace) -> dict[str, Any]:
    from graspstate.cli.demo_pipeline import paced_nodes, play_recording
    from graspstate.common.launch_graph import load_graph

    graph = load_graph(args.launch)
    session = _session(args.connect, graph.namespace, args.mode)
    try:
        missing, waited = _wait_tokens(session, graph.namespace, args.wait_for, args.timeout)
        out: dict[str, Any] = {"missing": missing, "wait_s": round(waited, 2)}
        if missing:
            return out
        t0 = time.perf_counter()
        result = play_recording(session, graph.namespace, Path(args.recording),
                                paced_nodes(graph), Path(args.out),
                                stall_timeout_s=args.timeout)
        out["play_s"] = round(time.perf_counter() - t0, 2)
        out["duration_s"] = result.duration_s
        out["results"] = {r.mode: {f.name: getattr(r, f.name) for f in dataclasses.fields(r)
                                   if f.name != "series"} for r in result.results}
        return out
    finally:
        session.close()


def latency(args: argparse.Namespace) -> dict[str, Any]:
    from graspstate.common.recording import RecordingReader

    with RecordingReader(args.recording) as reader:
        scene = reader.first("scene/init")
        jss = [r.message for r in reader.messages(keys=["hand/joint_state"])]
    if not isinstance(scene, messages.SceneInit) or not jss:
        raise SystemExit(f"{args.recording}: needs a SceneInit and joint states")
    session = _session(args.connect, args.namespace, args.mode)
    try:
        missing, _ = _wait_tokens(session, args.namespace, args.wait_for, args.timeout)
        if missing:
            return {"missing": missing}
        rows = [_one_rate(session, args.namespace, scene, jss, rate, args.seconds, args.run + i,
                          args.dump) for i, rate in enumerate(args.rate)]
        return {"connect": args.connect, "rows": rows}
    finally:
        session.close()


def _one_rate(session: zenoh.Session, ns: str, scene: messages.SceneInit, jss: list[Any],
              rate_hz: float, seconds: float, run: int, dump: str | None = None,
              ) -> dict[str, Any]:
    period_ns = round(1e9 / rate_hz)
    n = min(len(jss), int(seconds * rate_hz))
    t0_ns = scene.stamp_ns + run * 10**12  # a new run: a SceneInit with its own stamp
    stamps = [t0_ns + i * period_ns for i in range(n)]
    sent_at: dict[int, float] = {}
    got: dict[str, dict[int, tuple[float, bool]]] = {}
    lock = threading.Lock()

    def on_estimate(sample: zenoh.Sample) -> None:
        t = time.perf_counter()
        est = messages.decode(messages.GraspEstimate, sample.payload.to_bytes())
        with lock:
            got.setdefault(est.mode, {}).setdefault(est.stamp_ns, (t, "predicted" in est.flags))

    sub = session.declare_subscriber(f"{ns}/fusion/estimate", on_estimate)
    pub_scene = transport.declare_publisher(session, f"{ns}/scene/init", block=True)
    pub = transport.declare_publisher(session, f"{ns}/hand/joint_state", block=True)
    try:
        time.sleep(0.5)
        pub_scene.put(messages.encode(msgspec.structs.replace(scene, stamp_ns=t0_ns)))
        time.sleep(0.5)  # every fusion node starts its run
        payloads = [messages.encode(msgspec.structs.replace(js, stamp_ns=s))
                    for js, s in zip(jss, stamps, strict=False)]
        start = time.perf_counter() + 0.05
        for i, data in enumerate(payloads):
            due = start + i / rate_hz
            while (wait := due - time.perf_counter()) > 0:
                time.sleep(min(wait, 0.0005) if wait < 0.002 else wait - 0.001)
            sent_at[stamps[i]] = time.perf_counter()
            pub.put(data)
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline:
            with lock:
                if got and all(len(v) >= n for v in got.values()):
                    break
            time.sleep(0.05)
        time.sleep(0.2)
    finally:
        sub.undeclare()
        pub.undeclare()
        pub_scene.undeclare()
    modes: dict[str, Any] = {}
    with lock:
        for mode, by_stamp in sorted(got.items()):
            seen = [s for s in stamps if s in by_stamp]
            lat = np.array([by_stamp[s][0] - sent_at[s] for s in seen]) * 1e3
            fused = np.array([not by_stamp[s][1] for s in seen], dtype=bool)
            row: dict[str, Any] = {"received": len(lat), "fusion_steps": int(fused.sum())}
            row.update(_stats(lat))
            # the fusion steps (queries to kinematics and torque) and the predictions apart
            row["fused"] = _stats(lat[fused])
            row["predicted"] = _stats(lat[~fused])
            modes[mode] = row
            if dump is not None:  # (stamp offset s, latency ms, fused) per estimate
                with open(f"{dump}-{rate_hz:g}hz-{mode}.json", "w") as f:
                    json.dump([[(s - t0_ns) * 1e-9, float(x), bool(u)]
                               for s, x, u in zip(seen, lat, fused, strict=True)], f)
    return {"rate_hz": rate_hz, "sent": n, "modes": modes}


def _stats(lat_ms: np.ndarray) -> dict[str, float]:
    if not len(lat_ms):
        return {}
    return {"median_ms": round(float(np.median(lat_ms)), 3),
            "p99_ms": round(float(np.percentile(lat_ms, 99)), 3),
            "max_ms": round(float(lat_ms.max()), 3)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.two_hosts_client")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("play", help="wait for the nodes, play a recording, print the scores")
    p.add_argument("--connect", required=True)
    p.add_argument("--mode", choices=("peer", "client"), default="peer")
    p.add_argument("--launch", required=True, type=Path)
    p.add_argument("--recording", required=True, type=Path)
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--wait-for", nargs="*", default=[], metavar="NODE")
    p.add_argument("--timeout", type=float, default=60.0)
    q = sub.add_parser("latency", help="joint_state -> estimate latency at RATE")
    q.add_argument("--connect", required=True)
    q.add_argument("--mode", choices=("peer", "client"), default="peer",
                   help="Zenoh mode (a client reaches everything through the router it connects "
                        "to; a peer also connects to the peers the router names)")
    q.add_argument("--namespace", default=transport.DEFAULT_NAMESPACE)
    q.add_argument("--recording", required=True, type=Path)
    q.add_argument("--rate", type=float, action="append", default=None, metavar="HZ")
    q.add_argument("--seconds", type=float, default=5.0)
    q.add_argument("--run", type=int, default=None,
                   help="run number: the stamps are the recording's + RUN * 1000 s, a new run "
                        "per rate (default: from the clock, so each invocation is a new run)")
    q.add_argument("--wait-for", nargs="*", default=[], metavar="NODE")
    q.add_argument("--timeout", type=float, default=60.0)
    q.add_argument("--dump", default=None, metavar="PREFIX",
                   help="write each estimate's latency to PREFIX-<rate>hz-<mode>.json")
    args = parser.parse_args(argv)
    if args.command == "latency":
        args.rate = args.rate or [200.0]
        if args.run is None:
            args.run = 10 * (int(time.time()) % 86_400) + 1
        out = latency(args)
    else:
        out = play(args)
    print(json.dumps(out, allow_nan=True, default=lambda v: None if isinstance(v, float)
                     and math.isnan(v) else str(v)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
