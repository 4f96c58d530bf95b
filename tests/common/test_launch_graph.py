"""Launch files as data: every check fails with one line naming file, node and field; the
command lines the launcher would run; the shipped launch files are valid for this build."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

import pytest
import yaml

from graspstate.cli.service import SERVICES, build_service_parser
from graspstate.common.launch_graph import (
    LaunchError,
    LaunchGraph,
    graph_from_mapping,
    load_graph,
    local_endpoint,
    node_argv,
    param_flags,
    plan_nodes,
)

REPO = Path(__file__).resolve().parents[2]
HOSTS = {"local": {"listen": ["tcp/127.0.0.1:7447"]}}


def fake_parser(service: str) -> argparse.ArgumentParser:
    """A pipeline-like service: node flags, one input, one output, a few params."""
    p = argparse.ArgumentParser(prog=f"graspstate service {service}")
    for flag in ("--namespace", "--connect", "--config", "--node", "--host-name"):
        p.add_argument(flag)
    p.add_argument("--input-joint-state")
    p.add_argument("--output-estimate")
    p.add_argument("--estimator", choices=("rigid", "joints"))
    p.add_argument("--rate", type=float)
    p.add_argument("--verbose-stats", action="store_true")
    p.add_argument("--source", action="append")
    return p


def fake_tool(service: str) -> argparse.ArgumentParser:
    """A recorder-like service: a positional, no node flags."""
    p = argparse.ArgumentParser(prog=f"graspstate service {service}")
    for flag in ("--namespace", "--connect", "--config"):
        p.add_argument(flag)
    p.add_argument("output")
    return p


FAKES: dict[str, Callable[[str], argparse.ArgumentParser]] = {"est": fake_parser,
                                                             "tool": fake_tool}


def fakes(service: str) -> argparse.ArgumentParser:
    return FAKES[service](service)


def graph(nodes: list[dict[str, object]], **top: object) -> LaunchGraph:
    data = {"hosts": HOSTS, "external": ["hand/joint_state"], "nodes": nodes, **top}
    return graph_from_mapping(data, "t.yaml")


def error_of(fn: Callable[[], object]) -> str:
    with pytest.raises(LaunchError) as info:
        fn()
    text = str(info.value)
    assert "\n" not in text and text.startswith("t.yaml: "), text
    return text


EST: dict[str, object] = {"id": "est", "service": "est",
                          "inputs": {"joint_state": "hand/joint_state"},
                          "outputs": {"estimate": "fusion/estimate"}}


# ------------------------------------------------------------------------- structural checks
@pytest.mark.parametrize(("data", "expected"), [
    ({"hosts": HOSTS, "nodes": [EST], "extra": 1}, "top level: extra: unknown field"),
    ({"hosts": HOSTS, "nodes": [{**EST, "inptus": {}}]}, "node est: inptus: unknown field"),
    ({"hosts": {"local": {"listen": ["tcp/127.0.0.1:1"], "port": 1}}, "nodes": [EST]},
     "hosts.local: port: unknown field"),
    ({"hosts": HOSTS, "nodes": [EST, EST]}, "node est: id: duplicate"),
    ({"hosts": HOSTS, "nodes": [{**EST, "host": "vision"}]},
     "node est: host: `vision` is not in hosts (local)"),
    ({"hosts": HOSTS, "nodes": [EST]},
     "node est: inputs.joint_state: key hand/joint_state has no producer (no node outputs it "
     "and it is not in external)"),
    ({"hosts": HOSTS, "nodes": [{"service": "est"}]}, "nodes[0]: id: missing"),
    ({"hosts": HOSTS, "nodes": [{"id": "a/b", "service": "est"}]}, "node a/b: id: not valid"),
    ({"hosts": HOSTS, "nodes": [{"id": "a"}]}, "node a: service: missing"),
    ({"hosts": {}, "nodes": [EST]}, "hosts: at least one host"),
    ({"hosts": {"local": {}}, "nodes": [EST]}, "hosts.local.listen: empty"),
    ({"hosts": {"local": {"listen": ["127.0.0.1:7447"]}}, "nodes": [EST]},
     "hosts.local.listen[0]: `127.0.0.1:7447` is not a Zenoh endpoint"),
    ({"hosts": {"a": {"listen": ["tcp/127.0.0.1:1"]}, "b": {"listen": ["tcp/127.0.0.1:2"]}},
      "nodes": [EST]}, "node est: host: missing (the file has several hosts: a, b)"),
    ({"hosts": HOSTS, "external": ["hand/*"], "nodes": [EST]},
     "external[0]: key `hand/*`: chunk `*` has a wildcard"),
    ({"hosts": HOSTS, "external": ["hand/joint_state"],
      "nodes": [{**EST, "outputs": {"estimate": "/fusion/estimate"}}]},
     "node est: outputs.estimate: key `/fusion/estimate`: chunk 0 is empty"),
    ({"hosts": HOSTS, "external": ["hand/joint_state"],
      "nodes": [{**EST, "inputs": {"Joint-State": "hand/joint_state"}}]},
     "node est: inputs.Joint-State: not a valid name"),
    ({"hosts": HOSTS, "external": ["hand/joint_state"],
      "nodes": [{**EST, "params": {"rate": {"a": 1}}}]}, "node est: params.rate: "),
    ({"hosts": HOSTS, "external": ["hand/joint_state"], "nodes": [{**EST, "enabled": "yes"}]},
     "node est: enabled: expected true or false"),
    ({"hosts": HOSTS, "external": ["hand/joint_state"], "nodes": [{**EST, "restart": "often"}]},
     "node est: restart: 'often' is not one of always, on-failure, never"),
    ({"hosts": HOSTS, "nodes": []}, "nodes: expected a list of nodes"),
    ([1, 2], "the file: expected a mapping"),
])
def test_each_structural_problem_is_one_line_naming_it(data: object, expected: str) -> None:
    text = error_of(lambda: graph_from_mapping(data, "t.yaml"))
    assert expected in text, text


def test_an_input_whose_producer_is_disabled_says_so() -> None:
    producer = {"id": "drv", "service": "est", "outputs": {"estimate": "hand/joint_state"},
                "enabled": False}
    data = {"hosts": HOSTS, "nodes": [producer, EST]}
    text = error_of(lambda: graph_from_mapping(data, "t.yaml"))
    assert "node est: inputs.joint_state: key hand/joint_state has no producer (its producer, " \
           "node drv, is disabled)" in text
    g = graph_from_mapping(data, "t.yaml", enable=["drv"])  # --enable drv makes it valid
    assert g.producers() == {"hand/joint_state": ["drv"], "fusion/estimate": ["est"]}
    # ... and a disabled consumer needs no producer
    g = graph_from_mapping({**data, "nodes": [producer, {**EST, "enabled": False}]}, "t.yaml")
    assert [n.enabled for n in g.nodes] == [False, False]


def test_several_nodes_may_output_one_key() -> None:
    g = graph([EST, {**EST, "id": "est2"}])
    assert g.producers()["fusion/estimate"] == ["est", "est2"]


def test_enable_and_disable_overrides_name_unknown_nodes() -> None:
    data = {"hosts": HOSTS, "external": ["hand/joint_state"], "nodes": [EST]}
    assert not graph_from_mapping(data, "t.yaml", disable=["est"]).nodes[0].enabled
    text = error_of(lambda: graph_from_mapping(data, "t.yaml", enable=["nope"]))
    assert "--enable nope: no such node (nodes: est)" in text


def test_config_files_are_relative_to_the_launch_file_and_must_exist(tmp_path: Path) -> None:
    (tmp_path / "site.yaml").write_text("transport: {}\n")
    (tmp_path / "own.yaml").write_text("transport: {}\n")
    data = {"hosts": HOSTS, "external": ["hand/joint_state"], "config": "site.yaml",
            "nodes": [EST, {**EST, "id": "b", "config": "own.yaml"}]}
    g = graph_from_mapping(data, "t.yaml", tmp_path)
    assert [n.config for n in g.nodes] == [tmp_path / "site.yaml", tmp_path / "own.yaml"]
    text = error_of(lambda: graph_from_mapping({**data, "nodes": [{**EST, "config": "x.yaml"}]},
                                               "t.yaml", tmp_path))
    assert "node est: config: x.yaml: no such file" in text
    text = error_of(lambda: graph_from_mapping({**data, "config": "gone.yaml"}, "t.yaml",
                                               tmp_path))
    assert "t.yaml: config: gone.yaml: no such file" in text


def test_a_file_that_is_not_yaml_names_the_line(tmp_path: Path) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text("hosts:\n  local: {listen: [tcp/127.0.0.1:7447]\nnodes: []\n")
    with pytest.raises(LaunchError, match=r"bad\.yaml: line \d+: not valid YAML"):
        load_graph(path)
    with pytest.raises(LaunchError, match="cannot read"):
        load_graph(tmp_path / "missing.yaml")


# -------------------------------------------------------------------- command lines, services
def test_params_become_flags() -> None:
    assert param_flags({"estimator": "joints", "rate_hz": 2.5, "verbose_stats": True,
                        "quiet": False, "none": None, "source": ["a", "b"], "n": 3}) == [
        "--estimator", "joints", "--rate-hz", "2.5", "--verbose-stats", "--source", "a",
        "--source", "b", "--n", "3"]


def test_node_argv_connects_to_the_hosts_router_on_loopback() -> None:
    g = graph([{**EST, "params": {"estimator": "joints"}, "args": ["x"]}], namespace="lab",
              hosts={"robot": {"listen": ["tcp/0.0.0.0:7447"]}})
    node = g.nodes[0]
    assert node.host == "robot"  # the only host
    assert node_argv(g, node) == [
        "service", "est", "x", "--namespace", "lab", "--connect", "tcp/127.0.0.1:7447",
        "--node", "est", "--host-name", "robot", "--input-joint-state", "hand/joint_state",
        "--output-estimate", "fusion/estimate", "--estimator", "joints"]
    assert "--node" not in node_argv(g, node, node_flags=False)
    assert local_endpoint("tcp/[::]:7447") == "tcp/[::1]:7447"


def test_plan_checks_each_node_against_its_services_parser() -> None:
    ok = graph([{**EST, "params": {"estimator": "rigid", "verbose_stats": True,
                                   "source": ["a", "b"]}},
                {"id": "rec", "service": "tool", "args": ["out.mcap"]}])
    plans = plan_nodes(ok, FAKES, fakes)
    assert [(p.node.id, p.health_name, p.has_node_flags) for p in plans] == [
        ("est", "est", True), ("rec", "tool", False)]
    assert "--node" not in plans[1].argv

    def problem(node: dict[str, object]) -> str:
        return error_of(lambda: plan_nodes(graph([node]), FAKES, fakes))

    assert "node est: service: unknown service `fusionn` (known: est, tool)" in problem(
        {**EST, "service": "fusionn"})
    assert ("node est: params.estimater: `--estimater` is not an option of service est "
            "(graspstate service est --help)") in problem({**EST, "params": {"estimater": "x"}})
    assert "node est: inputs.scene: `--input-scene` is not an option" in problem(
        {**EST, "inputs": {"joint_state": "hand/joint_state", "scene": "hand/joint_state"}})
    assert "node est: outputs.view: `--output-view` is not an option" in problem(
        {**EST, "outputs": {"view": "fusion/view"}})
    assert "node est: argument --estimator: invalid choice: 'kalman'" in problem(
        {**EST, "params": {"estimator": "kalman"}})
    assert "node est: argument --rate: invalid float value: 'fast'" in problem(
        {**EST, "params": {"rate": "fast"}})
    assert "node est: params.node: set by the launcher" in problem(
        {**EST, "params": {"node": "x"}})
    assert "node rec: the following arguments are required: output" in problem(
        {"id": "rec", "service": "tool"})
    assert "node rec: args: unexpected argument(s) b" in problem(
        {"id": "rec", "service": "tool", "args": ["a", "b"]})


def test_two_nodes_of_a_service_without_node_flags_collide() -> None:
    g = graph([{"id": "a", "service": "tool", "args": ["a.mcap"]},
               {"id": "b", "service": "tool", "args": ["b.mcap"]}])
    text = error_of(lambda: plan_nodes(g, FAKES, fakes))
    assert "node b: service tool holds NS/health/tool, as node a does" in text


def test_a_missing_dependency_is_an_error_only_on_the_host_that_runs_the_node() -> None:
    def needs_cv2(service: str) -> argparse.ArgumentParser:
        class Lazy(argparse.ArgumentParser):
            def parse_known_args(self, *a: object, **k: object  # type: ignore[override]
                                 ) -> tuple[argparse.Namespace, list[str]]:
                raise ModuleNotFoundError("No module named 'cv2'", name="cv2")

        return Lazy()

    g = graph([{"id": "vision", "service": "vision", "host": "b"}],
              hosts={"a": {"listen": ["tcp/127.0.0.1:1"]}, "b": {"listen": ["tcp/127.0.0.1:2"]}})
    assert error_of(lambda: plan_nodes(g, ["vision"], needs_cv2, host="b")).endswith(
        "node vision: service: `vision` needs `cv2`, which is not installed here")
    plans = plan_nodes(g, ["vision"], needs_cv2, strict_hosts=["a"])
    assert not plans[0].checked and plans[0].note == "not checked here: needs cv2"


def test_real_services_check_their_params_and_config_files(tmp_path: Path) -> None:
    rec = {"id": "rec", "service": "recorder", "args": ["out.mcap"]}
    g = graph([{**rec, "params": {"compression": "lz4", "with_ground_truth": True}}])
    (plan,) = plan_nodes(g, SERVICES, build_service_parser)
    assert plan.health_name == "recorder" and not plan.has_node_flags
    assert plan.argv[-3:] == ("--compression", "lz4", "--with-ground-truth")
    text = error_of(lambda: plan_nodes(graph([{**rec, "params": {"compression": "rar"}}]),
                                       SERVICES, build_service_parser))
    assert "node rec: argument --compression: invalid choice: 'rar'" in text
    bad = tmp_path / "bad.yaml"
    bad.write_text("services:\n  recorder: {chunk_size: -x}\n")
    g = graph_from_mapping({"hosts": HOSTS, "config": str(bad), "nodes": [rec]}, "t.yaml")
    text = error_of(lambda: plan_nodes(g, SERVICES, build_service_parser))
    assert "node rec: " in text and "services.recorder.chunk_size" in text, text


@pytest.mark.parametrize("name", ["demo.yaml", "two-pcs.yaml"])
def test_the_shipped_launch_files_are_valid(name: str) -> None:
    g = load_graph(REPO / "launch" / name)
    present = {p.parent.name for p in (REPO / "services/graspstate/services").glob("*/service.py")}
    assert {n.service for n in g.nodes} <= present  # every node's service exists
    every = {n.id for n in g.nodes}
    g_all = load_graph(REPO / "launch" / name, enable=every)
    for h in g_all.hosts:
        for plan in plan_nodes(g_all, SERVICES, build_service_parser, host=h):
            assert plan.checked, plan
            assert plan.has_node_flags == (plan.node.service not in ("foxglove", "recorder",
                                                                     "player"))
    raw = yaml.safe_load((REPO / "launch" / name).read_text())
    assert set(raw) <= {"namespace", "config", "hosts", "external", "nodes"}


def test_the_two_pcs_file_has_the_robot_and_vision_hosts() -> None:
    g = load_graph(REPO / "launch" / "two-pcs.yaml")
    assert set(g.hosts) == {"robot", "vision"}
    assert g.hosts["robot"].listen == ("tcp/0.0.0.0:7447",)
    assert g.hosts["robot"].local_endpoint == "tcp/127.0.0.1:7447"
    assert g.hosts["vision"].connect == ("tcp/10.23.0.1:7447",)
    assert {n.host for n in g.nodes if n.service == "vision"} == {"vision"}
    assert {n.host for n in g.nodes if n.service in ("fusion", "kinematics", "torque")} == {
        "robot"}
    moved = g.with_host("vision", connect=["tcp/192.168.1.10:7447"])
    assert moved.hosts["vision"].connect == ("tcp/192.168.1.10:7447",)
    with pytest.raises(LaunchError, match="choose one with --host"):
        g.default_host()
    with pytest.raises(LaunchError, match="--host lab: not a host of the file"):
        g.check_host("lab")
    assert g.with_namespace("lab").namespace == "lab"
