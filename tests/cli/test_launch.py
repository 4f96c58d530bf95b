"""``graspstate launch`` and its Launcher: real processes and a real Zenoh router on loopback.

Each test writes a small launch file with a free port into tmp_path; the graphs use the
recorder (no --node: it holds NS/health/recorder) and, where present, the kinematics service (a
pipeline service: --node, ServiceStatus on NS/status/<node>).
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from graspstate.cli import launch as launch_module
from graspstate.cli.launch import (
    Launcher,
    NodeInfo,
    format_status,
    last_log_line,
    plain_status,
)
from graspstate.common import transport
from graspstate.common.launch_graph import NodePlan, NodeSpec, load_graph
from tests.helpers import (
    GRASPSTATE,
    GraspstateProcess,
    endpoint,
    free_port,
    wait_for_service,
    wait_until,
    zenoh_session,
)

REPO = Path(__file__).resolve().parents[2]
STARTED = re.compile(r"(\S+): started \(pid (\d+)\)")


def write_launch(tmp_path: Path, port: int, nodes: str, name: str = "small.yaml") -> Path:
    path = tmp_path / name
    path.write_text(f"hosts:\n  local:\n    listen: [tcp/127.0.0.1:{port}]\n"
                    f"external: [hand/joint_state]\nnodes:\n{nodes}")
    return path


def recorder_node(tmp_path: Path, extra: str = "") -> str:
    return (f"  - id: rec\n    service: recorder\n    args: [{tmp_path / 'rec.mcap'}]\n"
            f"    restart: always\n{extra}")


KINEMATICS = "  - id: kin\n    service: kinematics\n    outputs: {query: kinematics/query}\n"


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie is gone for our purposes
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


def launch(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(GRASPSTATE), "launch", *args], capture_output=True, text=True,
                          timeout=60)


def test_check_prints_the_plan(tmp_path: Path) -> None:
    port = free_port()
    nodes = recorder_node(tmp_path) + ("  - id: fox\n    service: foxglove\n"
                                       "    enabled: false\n")
    path = write_launch(tmp_path, port, nodes)
    out = launch(str(path), "--check")
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0] == f"{path}: namespace graspstate, 1 host(s), 1 of 2 nodes enabled; OK"
    assert lines[1] == (f"host local: router listen tcp/127.0.0.1:{port}; connect -; nodes "
                        f"connect to tcp/127.0.0.1:{port}")
    assert lines[2] == (f"  rec: graspstate service recorder {tmp_path / 'rec.mcap'} "
                        f"--namespace graspstate --connect tcp/127.0.0.1:{port}")
    assert lines[3] == "  fox: disabled (graspstate launch ... --enable fox)"
    assert not (tmp_path / "out").exists()


def test_a_bad_param_is_reported_before_anything_is_spawned(tmp_path: Path) -> None:
    path = write_launch(tmp_path, free_port(),
                        recorder_node(tmp_path, "    params: {compresion: lz4}\n"))
    out = subprocess.run([str(GRASPSTATE), "launch", str(path), "--log-dir",
                          str(tmp_path / "logs")], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert out.stderr.strip() == (
        f"graspstate launch: {path}: node rec: params.compresion: `--compresion` is not an "
        "option of service recorder (graspstate service recorder --help)")
    assert not (tmp_path / "logs").exists() and not (tmp_path / "rec.mcap").exists()
    # and a file whose input has no producer
    path = write_launch(tmp_path, free_port(), "  - id: rec\n    service: recorder\n"
                        "    args: [x.mcap]\n    inputs: {scene: scene/init}\n", "noprod.yaml")
    out = launch(str(path), "--check")
    assert out.returncode == 2
    assert out.stderr.strip().endswith("node rec: inputs.scene: key scene/init has no producer "
                                       "(no node outputs it and it is not in external)")


def test_launch_starts_shows_status_and_stops_on_sigint(tmp_path: Path) -> None:
    port = free_port()
    path = write_launch(tmp_path, port, recorder_node(tmp_path) + KINEMATICS)
    logs = tmp_path / "logs"
    with GraspstateProcess(["launch", str(path), "--log-dir", str(logs)], tmp_path) as proc:
        wait_until(lambda: "all up" in proc.stderr(), 60.0, "start-up", proc)
        assert "waiting for 2 node(s): rec, kin" in proc.stderr()
        # the node's own ServiceStatus in the status lines (plain lines: not a terminal)
        wait_until(lambda: re.search(r"status kin: host local, running, pid \d+, [\d.]+ Hz, "
                                     r"latency [\d.]+/[\d.]+ ms \(median/p99\), restarts 0",
                                     proc.stdout()), 30.0, "kin's status line", proc)
        assert re.search(r"status rec: host local, running, pid \d+, restarts 0", proc.stdout())
        with zenoh_session(connect=[endpoint(port)]) as client:  # clients use the router
            wait_for_service(client, "kin", proc)
            wait_for_service(client, "recorder", proc)
        pids = {m[0]: int(m[1]) for m in STARTED.findall(proc.stdout())}
        assert set(pids) == {"rec", "kin"}
        assert proc.stop(30.0, signal.SIGINT) == 0, proc.logs()
    assert "graspstate launch: stopped 2 node(s)" in proc.stdout()
    assert not any(alive(pid) for pid in pids.values())
    assert "closed" in (logs / "rec.log").read_text()  # the recorder closed its file
    assert (logs / "kin.log").read_text().startswith("--- graspstate launch: start 1 at ")


def test_a_killed_node_is_restarted_and_becomes_healthy_again(tmp_path: Path) -> None:
    port = free_port()
    graph = load_graph(write_launch(tmp_path, port, recorder_node(tmp_path) + KINEMATICS))
    events: list[str] = []
    with Launcher(graph, None, tmp_path / "logs", on_event=events.append) as launcher:
        assert launcher.endpoint == f"tcp/127.0.0.1:{port}"
        assert launcher.wait_ready(60.0) == [], events
        before = launcher.status()
        assert {i.state for i in before.values()} == {"running"}
        wait_until(lambda: launcher.status()["kin"].status is not None, 10.0, "kin's status")
        status = launcher.status()["kin"].status
        assert status is not None and (status.node, status.host) == ("kin", "local")
        assert status.pid == before["kin"].pid

        old = before["kin"].pid
        assert old is not None
        with zenoh_session(connect=[launcher.endpoint]) as client:
            token = transport.health_key("graspstate", "kin")
            assert transport.wait_for_tokens(client, [token], 10.0) == []
            os.kill(old, signal.SIGKILL)
            # the router drops the dead node's token (the restart comes 0.5 s later and takes
            # a second or more to come up)
            wait_until(lambda: transport.wait_for_tokens(client, [token], 0.1) == [token], 5.0,
                       "the killed node's token to go")
        wait_until(lambda: launcher.status()["kin"].restarts == 1, 10.0, "a restart")
        def healthy_again() -> NodeInfo | None:
            info = launcher.status()["kin"]
            return info if info.healthy else None

        again = wait_until(healthy_again, 60.0, "kin healthy again")
        assert again is not None and again.pid is not None
        info = again
        assert info.pid != old and info.state == "running" and info.exit_code == -9
        assert launcher.wait_ready(1.0) == []
        assert launcher.status()["rec"].restarts == 0
        lines = format_status(launcher.status())
        assert lines[0].split() == ["node", "host", "state", "pid", "rate_Hz", "lat_med_ms",
                                    "lat_p99_ms", "restarts"]
        assert lines[2].split()[-1] == "1"
        assert plain_status(info).startswith(f"status kin: host local, running, pid {info.pid}")
    assert any("kin: killed by SIGKILL" in e and "restart 1 in 0.5 s" in e for e in events), events
    assert (tmp_path / "logs" / "kin.log").read_text().count("--- graspstate launch: start") == 2
    assert {i.state for i in launcher.status().values()} == {"stopped"}
    assert info.pid is not None and not alive(info.pid)


def test_a_router_port_in_use_is_one_line_and_exit_2(tmp_path: Path) -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        path = write_launch(tmp_path, port, recorder_node(tmp_path))
        out = launch(str(path), "--log-dir", str(tmp_path / "logs"))
    assert out.returncode == 2
    assert out.stderr.startswith("graspstate launch: cannot open the Zenoh session (listen "
                                 f"tcp/127.0.0.1:{port}, connect -): ")
    assert "Address already in use" in out.stderr and len(out.stderr.splitlines()) == 1
    assert not (tmp_path / "logs").exists()


def test_a_node_failing_with_bad_configuration_stops_everything(tmp_path: Path) -> None:
    # --chunk-size 0 parses (an int) but the recorder refuses it: exit 2 before its token
    path = write_launch(tmp_path, free_port(),
                        recorder_node(tmp_path, "    params: {chunk_size: 0}\n"))
    logs = tmp_path / "logs"
    out = subprocess.run([str(GRASPSTATE), "launch", str(path), "--log-dir", str(logs)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 1, out
    last = out.stderr.strip().splitlines()[-1]
    assert last.startswith("graspstate launch: rec (recorder): exit code 2 (bad configuration) "
                           "before it came up: "), last
    assert "--chunk-size is 0, expected > 0" in last and str(logs / "rec.log") in last
    assert last_log_line(logs / "rec.log").endswith("--chunk-size is 0, expected > 0")
    assert (logs / "rec.log").read_text().count("--- graspstate launch: start") == 1


def test_the_nodes_do_not_outlive_a_killed_launcher(tmp_path: Path) -> None:
    from graspstate.cli.launch import _orphan_guard

    if not _orphan_guard():
        pytest.skip("no setpriv --pdeathsig here: nodes of a killed launcher keep running")
    path = write_launch(tmp_path, free_port(), recorder_node(tmp_path))
    with GraspstateProcess(["launch", str(path), "--log-dir", str(tmp_path / "logs")],
                           tmp_path) as proc:
        wait_until(lambda: "all up" in proc.stderr(), 60.0, "start-up", proc)
        pid = int(STARTED.findall(proc.stdout())[0][1])
        assert alive(pid)
        proc.send(signal.SIGKILL)
        proc.wait(10.0)
    wait_until(lambda: not alive(pid), 20.0, "the orphaned node to stop")


@pytest.mark.slow
def test_the_demo_launch_file_comes_up(tmp_path: Path) -> None:
    port = free_port()
    assert load_graph(REPO / "launch" / "demo.yaml").node("foxglove").enabled  # on by default
    # (off here: its WebSocket port is fixed in the file; `graspstate demo` leaves it off too)
    graph = load_graph(REPO / "launch" / "demo.yaml", disable=["foxglove"]).with_host(
        "local", listen=[endpoint(port)])
    t0 = time.monotonic()
    with Launcher(graph, "local", tmp_path / "logs") as launcher:
        assert launcher.wait_ready(120.0) == [], {
            n: last_log_line(i.log) for n, i in launcher.status().items()}
        up_s = time.monotonic() - t0
        infos = launcher.status()
        assert set(infos) == {"kinematics", "torque", "fusion-rigid", "fusion-joints",
                              "fusion-joints-torque", "fusion-apriltag", "vision-apriltag"}
        assert {i.state for i in infos.values()} == {"running"}
        with zenoh_session(connect=[launcher.endpoint]) as client:
            wait_for_service(client, "fusion-apriltag")
    assert {i.state for i in launcher.status().values()} == {"stopped"}
    assert up_s < 120.0


def test_restarts_back_off_and_follow_the_restart_policy(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # Fake nodes: `python -c ... CODE` exiting with CODE at once (never healthy).
    monkeypatch.setattr(launch_module, "BACKOFF_FIRST_S", 0.05)
    monkeypatch.setattr(launch_module, "BACKOFF_MAX_S", 0.2)
    graph = load_graph(write_launch(tmp_path, free_port(), recorder_node(tmp_path)))

    def plan(node_id: str, code: int, restart: str) -> NodePlan:
        spec = NodeSpec(id=node_id, service="fake", host="local", restart=restart)
        return NodePlan(spec, (str(code),), node_id, True)

    plans = [plan("crash", 1, "always"), plan("done", 0, "on-failure"),
             plan("once", 1, "never")]
    events: list[str] = []
    entry = [sys.executable, "-c", "import sys; sys.exit(int(sys.argv[1]))"]
    with Launcher(graph, "local", tmp_path / "logs", plans=plans, entry=entry,
                  on_event=events.append) as launcher:
        wait_until(lambda: launcher.status()["crash"].restarts >= 5, 20.0, "5 restarts")
        info = launcher.status()
        assert (info["done"].state, info["done"].exit_code, info["done"].restarts) == (
            "exited", 0, 0)
        assert (info["once"].state, info["once"].exit_code, info["once"].restarts) == (
            "exited", 1, 0)
        assert not launcher.finished()  # crash keeps coming back
        assert launcher.failure is None
    delays = [float(m) for m in re.findall(r"crash: exit code 1 after [\d.]+ s; restart \d+ "
                                            r"in ([\d.]+) s", "\n".join(events))]
    assert delays[:5] == [0.05, 0.1, 0.2, 0.2, 0.2]
    assert "done: exit code 0; not restarted (restart: on-failure)" in events
    assert "once: exit code 1; not restarted (restart: never)" in events
