"""Two PCs, for real: ``launch/two-pcs.yaml`` across two network namespaces 2 ms apart.

Issue 11 item 4. ``tests/netns.py`` makes the robot and vision namespaces (the vision side
reaches the robot's router at ``tcp/10.23.0.1:7447``, the file's address) over a link delayed
2 ms each way: ``tc netem`` where the kernel has it, else a delaying TCP relay in a third
namespace (printed as the test's ``delay`` line). In them, the file's own commands::

    ip netns exec gs-robot-<tag>  graspstate launch launch/two-pcs.yaml --host robot
    ip netns exec gs-vision-<tag> graspstate launch launch/two-pcs.yaml --host vision

Then, from a client in the robot namespace (``tests/two_hosts_client.py play``): every node of both
hosts up (its token seen from the robot side), the first 5 s of ``recordings/ketchup.mcap``
played through the pipeline paced by the nodes' progress (images cross the link to vision, its
feature sets cross back to fusion-apriltag), scored; the scores equal the in-process
``evaluate_recording`` of the same 5 s: the joint modes within 1e-6 (mm, deg), the AprilTag mode
within 1 mm and 0.5 deg.

Latency, for the note (asserted only to be sane: every estimate back, the link's delay in it):
the robot launcher is restarted with the node set of ``bench_pipeline`` (kinematics, torque,
fusion-joints-torque: the other fusion nodes disabled), which also checks that the vision router
reconnects to a restarted robot router; then a client publishes joint states at 200 Hz and times
each estimate, once in the vision namespace (the far side: 4 ms round trip on the link) and once
in the robot namespace (the one-host reference, same processes). Printed (``pytest -s``) and
written to ``<tmp>/two-hosts.json``.

Skips, with the reason, only where namespaces cannot be created (not root, no ``ip``, not
permitted); everything is torn down whatever happens (launchers SIGINT then SIGKILL, namespaces
deleted).
"""

from __future__ import annotations

import json
import os
import secrets
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from graspstate.cli.service import SERVICES, build_service_parser
from graspstate.common.estimation.estimator import Mode
from graspstate.common.evaluation import RecordingResult, evaluate_recording, find_key
from graspstate.common.launch_graph import load_graph, plan_nodes
from graspstate.common.recording import RecordingReader, RecordingWriter
from tests import netns
from tests.conftest import REPO
from tests.helpers import GRASPSTATE

pytestmark = pytest.mark.slow

LAUNCH = REPO / "launch" / "two-pcs.yaml"
RECORDING = REPO / "recordings" / "ketchup.mcap"
SECONDS = 5.0  # of the recording played
DELAY_MS = 2.0  # each way
LATENCY_RATE_HZ = 200.0
LATENCY_SECONDS = 3.0
# the bench_pipeline node set, for the latency figures (as `graspstate launch` flags)
LATENCY_DISABLE = ("fusion-rigid", "fusion-joints", "fusion-apriltag")
JOINT_TOL = 1e-6  # mm, deg
VISION_TOL_MM, VISION_TOL_DEG = 1.0, 0.5


def cut_recording(src: Path, dst: Path, seconds: float) -> Path:
    """The messages of ``src`` up to ``seconds`` after its first joint state (by stamp, as
    ``evaluate_recording(duration_s=...)`` cuts), receive times kept."""
    with RecordingReader(src) as reader:
        keys = [c.key for c in reader.channels()]
        first = {c.key: c for c in reader.channels()}[find_key(keys, "hand/joint_state", src)]
        end_ns = first.first_ns + round(seconds * 1e9)
        with RecordingWriter(dst) as writer:
            for rec in reader.messages(end_ns=end_ns, decode=False):
                receive = rec.log_time_ns if rec.log_time_ns != rec.stamp_ns else None
                writer.write_raw(rec.key, rec.data, rec.stamp_ns, receive_ns=receive)
    return dst


def _client(net: netns.TwoHosts, ns: str, args: list[str], timeout_s: float,
            what: str) -> dict[str, Any]:
    """Run ``tests/two_hosts_client.py ARGS`` in ``ns``; its JSON (AssertionError with its
    output and the launchers' logs otherwise)."""
    out = net.run(ns, [sys.executable, "-m", "tests.two_hosts_client", *args], timeout_s,
                  cwd=REPO)
    try:
        assert out.returncode == 0
        result: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    except (AssertionError, ValueError, IndexError):
        raise AssertionError(f"{what}: exit {out.returncode}\n--- stdout\n{out.stdout}\n"
                             f"--- stderr\n{out.stderr[-4000:]}\n{_logs(net)}") from None
    assert not result.get("missing"), f"{what}: not up: {result['missing']}\n{_logs(net)}"
    return result


def _logs(net: netns.TwoHosts, tail: int = 3000) -> str:
    """The launchers' and the nodes' logs (tails), for assertion messages."""
    parts = []
    for path in sorted(net.log_dir.rglob("*.log")):
        parts.append(f"--- {path.relative_to(net.log_dir)}\n"
                     f"{path.read_text(errors='replace')[-tail:]}")
    return "\n".join(parts)


def _launch(net: netns.TwoHosts, host: str, *extra: str, run: int = 1) -> netns.Spawned:
    ns = net.robot_ns if host == "robot" else net.vision_ns
    return net.spawn(ns, [GRASPSTATE, "launch", LAUNCH, "--host", host, "--log-dir",
                          net.log_dir / f"{host}-{run}", *extra], f"launch-{host}-{run}",
                     cwd=REPO)


def _stop(launcher: netns.Spawned, net: netns.TwoHosts) -> None:
    code = launcher.stop(grace_s=20.0)
    out = launcher.output()
    assert code == 0, f"{launcher.name}: exit {code} after SIGINT\n{_logs(net)}"
    assert ": restarted (" not in out, f"{launcher.name}: a node was restarted\n{out}"


def _health_names() -> list[str]:
    graph = load_graph(LAUNCH)
    return [p.health_name for p in plan_nodes(graph, SERVICES, build_service_parser,
                                              strict_hosts=[])]


def _compare(pipeline: dict[str, dict[str, Any]], offline: RecordingResult) -> list[str]:
    """The differences beyond the tolerances (empty: agreement)."""
    problems = []
    for r in offline.results:
        got = pipeline.get(r.mode)
        if got is None:
            problems.append(f"{r.mode}: no estimates from the pipeline")
            continue
        vision = "apriltag" in r.mode
        tol = {"terminal_pos_err_mm": VISION_TOL_MM if vision else JOINT_TOL,
               "terminal_rot_err_deg": VISION_TOL_DEG if vision else JOINT_TOL}
        if not vision:
            tol.update(rms_pos_err_mm=JOINT_TOL, rms_rot_err_deg=JOINT_TOL)
        for name, t in tol.items():
            want, have = getattr(r, name), got[name]
            if have is None or abs(have - want) > t:
                problems.append(f"{r.mode}: {name} {have} (pipeline) vs {want} (in-process), "
                                f"tolerance {t}")
        if got["steps"] != r.steps:
            problems.append(f"{r.mode}: {got['steps']} estimates vs {r.steps} steps in-process")
    return problems


def _latency_row(result: dict[str, Any]) -> dict[str, Any]:
    (row,) = result["rows"]
    assert row["sent"] == round(LATENCY_RATE_HZ * LATENCY_SECONDS), row
    got = row["modes"].get(Mode.JOINTS_TORQUE.value)
    assert got is not None, f"no joints+torque estimates: {row}"
    assert got["received"] == row["sent"], f"estimates lost: {got}"
    return dict(got)


def test_two_pcs_across_namespaces(tmp_path: Path) -> None:
    reason = netns.unavailable_reason()
    if reason is not None:
        pytest.skip(reason)
    t_start = time.perf_counter()
    recording = cut_recording(RECORDING, tmp_path / f"{RECORDING.stem}-{SECONDS:g}s.mcap",
                              SECONDS)
    modes = [Mode(m) for m in _modes()]
    names = _health_names()
    report: dict[str, Any] = {}
    tag = f"{os.getpid()}-{secrets.token_hex(2)}"
    with netns.TwoHosts(tag, tmp_path / "logs", delay_ms=DELAY_MS) as net:
        report["delay"] = {"mode": net.mode, "note": net.note, "ms_each_way": DELAY_MS}
        print(f"\ndelay: {DELAY_MS:g} ms each way by {net.mode}"
              + (f" ({net.note})" if net.note else ""))
        robot = _launch(net, "robot")
        vision = _launch(net, "vision")
        played = _client(net, net.robot_ns, [
            "play", "--connect", "tcp/127.0.0.1:7447", "--launch", str(LAUNCH), "--recording",
            str(recording), "--out", str(tmp_path), "--timeout", "60", "--wait-for", *names],
            150.0, "play")
        report["startup_s"], report["play_s"] = played["wait_s"], played["play_s"]
        _stop(robot, net)

        # the latency: bench_pipeline's node set on the robot side, the vision side as it was
        robot = _launch(net, "robot", *(a for n in LATENCY_DISABLE for a in ("--disable", n)),
                        run=2)
        wanted = ["kinematics", "torque", "fusion-joints-torque", "vision-apriltag"]
        lat_args = ["latency", "--connect", "tcp/127.0.0.1:7447", "--recording",
                    str(recording), "--rate", f"{LATENCY_RATE_HZ:g}", "--seconds",
                    f"{LATENCY_SECONDS:g}", "--timeout", "60", "--wait-for", *wanted]
        far = _client(net, net.vision_ns, [*lat_args, "--run", "1"], 120.0, "latency (vision)")
        near = _client(net, net.robot_ns, [*lat_args, "--run", "2"], 60.0, "latency (robot)")
        _stop(robot, net)
        _stop(vision, net)
    relay = net.relay_report()
    offline = evaluate_recording(recording, modes)

    far_row, near_row = _latency_row(far), _latency_row(near)
    report.update(latency_hz=LATENCY_RATE_HZ, latency_vision_ns=far_row,
                  latency_robot_ns=near_row, relay=relay,
                  pipeline={m: {k: v[k] for k in ("terminal_pos_err_mm", "terminal_rot_err_deg",
                                                  "steps")}
                            for m, v in played["results"].items()},
                  wall_s=round(time.perf_counter() - t_start, 1))
    (tmp_path / "two-hosts.json").write_text(json.dumps(report, indent=2))
    print(f"up in {played['wait_s']:.1f} s; {SECONDS:g} s of {RECORDING.name} played in "
          f"{played['play_s']:.1f} s")
    for side, row in (("vision ns (2 ms each way)", far_row), ("robot ns (one host)", near_row)):
        print(f"joint_state -> estimate at {LATENCY_RATE_HZ:g} Hz from the {side}: median "
              f"{row['median_ms']:.2f} ms, p99 {row['p99_ms']:.2f} ms, max {row['max_ms']:.2f} "
              f"ms ({row['received']} estimates, {row['fusion_steps']} fusion steps)")
    if relay is not None:
        print(f"relay: {relay}")
    print(f"two-hosts test: {report['wall_s']} s; {tmp_path / 'two-hosts.json'}")

    problems = _compare(played["results"], offline)
    assert not problems, "pipeline across the namespaces vs in-process:\n" + "\n".join(problems)
    # the link's delay is in the far side's figures (a round trip: 2 x DELAY_MS)
    assert far_row["median_ms"] >= near_row["median_ms"] + 2 * DELAY_MS * 0.8, (far_row,
                                                                               near_row)


def _modes() -> list[str]:
    from graspstate.cli.demo_pipeline import fusion_modes

    return fusion_modes(load_graph(LAUNCH))
