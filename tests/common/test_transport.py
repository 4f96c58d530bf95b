"""The shared Zenoh helper: flags to config, keys, liveliness, pub/sub, shutdown on signals."""

from __future__ import annotations

import argparse
import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest
import zenoh

from graspstate.common import transport
from tests.helpers import GraspstateProcess, endpoint, free_port, wait_for_service, zenoh_session


def parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    transport.add_transport_arguments(parser)
    return parser.parse_args(list(argv))


def conf_value(conf: zenoh.Config, path: str) -> object:
    return json.loads(conf.get_json(path))


def test_defaults_are_peer_without_multicast_scouting() -> None:
    args = parse()
    assert (args.namespace, args.connect, args.listen, args.cfg) == ("graspstate", [], [], [])
    conf = transport.zenoh_config(args)
    assert conf_value(conf, "mode") == "peer"
    assert conf_value(conf, "scouting/multicast/enabled") is False
    assert conf_value(conf, "connect/endpoints") == []


def test_a_config_file_keeps_its_mode_unless_the_flag_says_otherwise(tmp_path: Path) -> None:
    file = tmp_path / "zenoh.json5"
    file.write_text('{ mode: "client", scouting: { multicast: { enabled: true } } }')
    conf = transport.zenoh_config(parse("--zenoh-config", str(file)))
    assert conf_value(conf, "mode") == "client"
    assert conf_value(conf, "scouting/multicast/enabled") is False  # off unless --cfg


def test_flags_set_mode_endpoints_and_cfg_in_order(tmp_path: Path) -> None:
    file = tmp_path / "zenoh.json5"
    # The file says client and max_links 4; the flags after it win.
    file.write_text('{ mode: "client", transport: { unicast: { max_links: 4 } } }')
    args = parse("--zenoh-config", str(file), "--mode", "router",
                 "--connect", "tcp/127.0.0.1:7001", "--connect", "tcp/127.0.0.1:7002",
                 "--listen", "tcp/127.0.0.1:7003", "--cfg", "transport/unicast/max_links:2",
                 "--cfg", "scouting/multicast/enabled:true", "--namespace", "lab/hand1")
    conf = transport.zenoh_config(args)
    assert conf_value(conf, "mode") == "router"
    assert conf_value(conf, "connect/endpoints") == ["tcp/127.0.0.1:7001", "tcp/127.0.0.1:7002"]
    assert conf_value(conf, "listen/endpoints") == ["tcp/127.0.0.1:7003"]
    assert conf_value(conf, "transport/unicast/max_links") == 2
    assert conf_value(conf, "scouting/multicast/enabled") is True  # --cfg comes last
    assert args.namespace == "lab/hand1"


@pytest.mark.parametrize(("cfg", "needle"), [
    ("no-colon", "KEY:VALUE"),
    ("not/a/config/key:1", "not/a/config/key"),
    ("mode:peerx", "mode"),
])
def test_bad_cfg_is_rejected_naming_it(cfg: str, needle: str) -> None:
    with pytest.raises(ValueError, match=needle):
        transport.zenoh_config(parse("--cfg", cfg))


def test_bad_mode_is_rejected_by_the_parser() -> None:
    with pytest.raises(SystemExit):
        parse("--mode", "broker")


def test_keys_join_namespace_and_suffix() -> None:
    assert transport.key("graspstate", "hand/joint_state") == "graspstate/hand/joint_state"
    assert transport.key("lab/hand1", "fusion/estimate") == "lab/hand1/fusion/estimate"
    assert transport.health_key("graspstate", "fusion") == "graspstate/health/fusion"


@pytest.mark.parametrize(("namespace", "suffix", "needle"), [
    ("graspstate", "", "chunk 1 is empty"),
    ("", "hand/joint_state", "chunk 0 is empty"),
    ("graspstate", "hand//joint_state", "chunk 2 is empty"),
    ("graspstate", "hand/joint_state/", "chunk 3 is empty"),
    ("graspstate", "hand/*", "wildcard"),
    ("graspstate", "**", "wildcard"),
    ("graspstate", "hand/joint*", "wildcard"),
    ("graspstate", "hand/$*", "wildcard"),
    ("graspstate", "hand?x=1", "wildcard"),
    ("gr#sp", "hand", "wildcard"),
])
def test_invalid_publishing_keys_raise_a_clear_error(namespace: str, suffix: str,
                                                     needle: str) -> None:
    with pytest.raises(transport.InvalidKeyError, match=needle):
        transport.key(namespace, suffix)


def test_key_patterns_allow_wildcards_and_keep_a_leading_namespace() -> None:
    assert transport.key_pattern("graspstate", "**") == "graspstate/**"
    assert transport.key_pattern("graspstate", "hand/*") == "graspstate/hand/*"
    assert transport.key_pattern("graspstate", "graspstate/sim/**") == "graspstate/sim/**"
    with pytest.raises(transport.InvalidKeyError, match="empty"):
        transport.key_pattern("graspstate", "hand//*")
    with pytest.raises(transport.InvalidKeyError):
        transport.key_pattern("graspstate", "**/**")  # not canonical for Zenoh


def test_pub_sub_round_trip_between_two_sessions() -> None:
    port = free_port()
    received: list[tuple[str, bytes, str]] = []
    done = threading.Event()
    payloads = [os.urandom(n) for n in (1, 7, 100, 5000, 200_000)] * 4

    def on_sample(sample: zenoh.Sample) -> None:
        received.append((str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding)))
        if len(received) == len(payloads):
            done.set()

    with zenoh_session(listen=[endpoint(port)]) as sub_session, \
            zenoh_session(connect=[endpoint(port)]) as pub_session:
        pub = transport.declare_publisher(
            pub_session, transport.key("graspstate", "hand/joint_state"), block=True)
        # As a service does: subscriber first, then the token; a peer that sees the token is
        # routed to the subscriber (matching_status alone can turn true a moment earlier).
        sub = sub_session.declare_subscriber("graspstate/**", on_sample)
        token = transport.declare_health(sub_session, "graspstate", "test_sub")
        assert transport.wait_for_tokens(pub_session, ["graspstate/health/test_sub"], 20.0) == []
        assert pub.matching_status
        for p in payloads:
            pub.put(p)
        assert done.wait(20.0), f"received {len(received)} of {len(payloads)}"
        sub.undeclare()
        token.undeclare()
    assert [r[1] for r in received] == payloads  # reliable and in order
    assert {r[0] for r in received} == {"graspstate/hand/joint_state"}
    assert {r[2] for r in received} == {transport.ENCODING}


def test_liveliness_tokens_are_seen_and_missing_ones_reported() -> None:
    port = free_port()
    with zenoh_session(listen=[endpoint(port)]) as a, zenoh_session(connect=[endpoint(port)]) as b:
        missing = transport.wait_for_tokens(b, ["graspstate/health/fusion"], 0.3)
        assert missing == ["graspstate/health/fusion"]
        token = transport.declare_health(a, "graspstate", "fusion")
        assert transport.wait_for_tokens(b, ["graspstate/health/fusion"], 20.0) == []
        both = ["graspstate/health/fusion", "graspstate/health/vision"]
        assert transport.wait_for_tokens(b, both, 0.3) == ["graspstate/health/vision"]
        token.undeclare()


def test_shutdown_flag_is_set_by_sigterm_in_process() -> None:
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        flag = transport.ShutdownFlag().install()
        assert not flag.wait(0.01)
        os.kill(os.getpid(), signal.SIGTERM)
        assert transport.wait_for_shutdown(flag, poll_s=0.01) is flag
        assert flag.is_set() and flag.signal == signal.SIGTERM
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_closes_a_service_process_within_2_s(tmp_path: Path, sig: int) -> None:
    port = free_port()
    args = ["service", "recorder", str(tmp_path / "out.mcap"), "--listen", endpoint(port)]
    with GraspstateProcess(args, tmp_path) as proc, \
            zenoh_session(connect=[endpoint(port)]) as session:
        wait_for_service(session, "recorder", proc)
        t0 = time.monotonic()
        proc.send(sig)
        rc = proc.wait(10.0)
        elapsed = time.monotonic() - t0
        assert rc == 0, proc.logs()
        assert elapsed < 2.0, f"took {elapsed:.2f} s to exit\n{proc.logs()}"
        # Its token is gone with its session.
        assert transport.wait_for_tokens(session, ["graspstate/health/recorder"], 0.3)
