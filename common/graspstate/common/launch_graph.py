"""A launch file (``launch/*.yaml``): the pipeline's graph as data, parsed and checked.

The format follows dora-rs dataflows (one entry per node, inputs mapped to the keys other nodes
output); ``launch/README.md`` documents it with examples. In short::

    namespace: graspstate            # optional (default graspstate)
    config: ../config/site.yaml      # optional: --config of every node; relative to this file
    hosts:                           # the launcher of each host runs a Zenoh router
      local:
        listen: [tcp/127.0.0.1:7447] # the router's endpoints: its nodes and clients connect here
        connect: []                  # other hosts' routers
    external: [hand/joint_state]     # keys produced outside the graph (driver, camera, player)
    nodes:
      - id: fusion-joints            # names NS/health/<id> and NS/status/<id>
        service: fusion              # graspstate service fusion ...
        host: local                  # optional when there is one host
        params: {estimator: joints}  # --estimator joints (list: repeated; true: bare; false: -)
        inputs: {joint_state: hand/joint_state}   # --input-joint-state hand/joint_state
        outputs: {estimate: fusion/estimate}      # --output-estimate fusion/estimate
        args: []                     # positional arguments (e.g. the recorder's OUT.mcap)
        config: own.yaml             # optional; wins over the file's
        enabled: true                # optional; false: not started (graspstate launch --enable)
        restart: always              # optional: always | on-failure | never

:func:`load_graph` checks the structure (unknown fields, duplicate ids, hosts, keys, every input
produced by an enabled node's output or listed in ``external``, config files present);
:func:`plan_nodes` checks each node against its service's own argument parser (unknown service,
flags the service does not take, values it rejects) and gives the command line to spawn. Every
problem is a :class:`LaunchError` of one line naming the file, the node and the field.

Pure: no Zenoh, no processes (the parsers come from the caller, e.g.
``graspstate.cli.service.build_service_parser``).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import re
import shlex
from collections.abc import Callable, Collection, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

DEFAULT_NAMESPACE = "graspstate"  # the transport's default (graspstate.common.transport)
RESTART_POLICIES = ("always", "on-failure", "never")

TOP_FIELDS = ("namespace", "config", "hosts", "external", "nodes")
HOST_FIELDS = ("listen", "connect")
NODE_FIELDS = ("id", "service", "host", "description", "params", "args", "inputs", "outputs",
               "config", "enabled", "restart")
# Options the launcher sets itself; a node's params may not set them.
RESERVED_PARAMS = ("node", "host_name", "namespace", "connect", "config")

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")  # node ids and host names: one key chunk
_PORT_NAME = re.compile(r"^[a-z][a-z0-9_]*$")  # input/output names: --input-<name>
_PARAM = re.compile(r"^[A-Za-z][A-Za-z0-9_-]*$")
_ENDPOINT = re.compile(r"^[a-z][a-z0-9+-]*/\S+$")  # Zenoh locator: proto/address
_WILDCARD_CHARS = ("*", "$", "?", "#")


class LaunchError(ValueError):
    """A launch file is not valid; the text is one line naming the file, node and field."""


@dataclass(frozen=True)
class HostSpec:
    """One host of the graph: the endpoints its launcher's router listens on and connects to."""

    name: str
    listen: tuple[str, ...]
    connect: tuple[str, ...] = ()

    @property
    def local_endpoint(self) -> str:
        """The endpoint this host's nodes (and local clients) connect to: the first ``listen``
        endpoint, a wildcard address (0.0.0.0, [::]) replaced by loopback."""
        return local_endpoint(self.listen[0])


@dataclass(frozen=True)
class NodeSpec:
    """One node: a ``graspstate service SERVICE`` process on ``host``."""

    id: str
    service: str
    host: str
    params: Mapping[str, Any] = field(default_factory=dict)
    args: tuple[str, ...] = ()
    inputs: Mapping[str, str] = field(default_factory=dict)
    outputs: Mapping[str, str] = field(default_factory=dict)
    config: Path | None = None  # the node's own, else the file's (resolved)
    enabled: bool = True
    restart: str = "always"
    description: str = ""


@dataclass(frozen=True)
class LaunchGraph:
    """A parsed, structurally valid launch file."""

    source: str  # the file, as named in errors
    namespace: str
    hosts: Mapping[str, HostSpec]
    external: tuple[str, ...]
    nodes: tuple[NodeSpec, ...]
    config: Path | None = None

    @property
    def stem(self) -> str:
        return Path(self.source).stem

    def node(self, node_id: str) -> NodeSpec:
        for n in self.nodes:
            if n.id == node_id:
                return n
        raise KeyError(node_id)

    def nodes_on(self, host: str, *, enabled_only: bool = True) -> list[NodeSpec]:
        """The nodes of ``host``, in file order (only the enabled ones unless told)."""
        return [n for n in self.nodes if n.host == host and (n.enabled or not enabled_only)]

    def default_host(self) -> str:
        """The only host; LaunchError if the file names several."""
        if len(self.hosts) == 1:
            return next(iter(self.hosts))
        raise LaunchError(f"{self.source}: hosts {', '.join(self.hosts)}: choose one with "
                          "--host NAME")

    def check_host(self, host: str) -> HostSpec:
        if host not in self.hosts:
            raise LaunchError(f"{self.source}: --host {host}: not a host of the file "
                              f"(hosts: {', '.join(self.hosts)})")
        return self.hosts[host]

    def with_host(self, host: str, *, listen: Sequence[str] | None = None,
                  connect: Sequence[str] | None = None) -> LaunchGraph:
        """A copy with ``host``'s endpoints replaced (e.g. a free port in tests, the robot PC's
        address given on the command line)."""
        spec = self.check_host(host)
        new = HostSpec(host, tuple(listen) if listen else spec.listen,
                       tuple(connect) if connect is not None else spec.connect)
        for ep in (*new.listen, *new.connect):
            _check_endpoint(ep, f"{self.source}: hosts.{host}")
        return dataclasses.replace(self, hosts={**self.hosts, host: new})

    def with_namespace(self, namespace: str) -> LaunchGraph:
        """A copy under another key namespace (e.g. two launches side by side)."""
        _check_key(namespace, f"{self.source}: namespace {namespace}")
        return dataclasses.replace(self, namespace=namespace)

    def producers(self) -> dict[str, list[str]]:
        """Key -> the enabled nodes that output it."""
        out: dict[str, list[str]] = {}
        for n in self.nodes:
            if n.enabled:
                for key in n.outputs.values():
                    out.setdefault(key, []).append(n.id)
        return out


@dataclass(frozen=True)
class NodePlan:
    """What the launcher runs for one node: ``graspstate`` + ``argv``."""

    node: NodeSpec
    argv: tuple[str, ...]  # after the entry point: ("service", SERVICE, ...)
    health_name: str  # the node holds NS/health/<health_name>: its id, or its service's name
    has_node_flags: bool  # the service takes --node/--host-name (and publishes NS/status/<id>)
    checked: bool = True  # params checked against the service's parser
    note: str = ""  # why not checked


# ------------------------------------------------------------------------------------ loading
def load_graph(path: Path | str, *, enable: Iterable[str] = (),
               disable: Iterable[str] = ()) -> LaunchGraph:
    """Read and check a launch file (module docstring); ``enable``/``disable``: node ids whose
    ``enabled`` is overridden. Raises :class:`LaunchError`."""
    path = Path(path)
    source = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise LaunchError(f"{source}: cannot read: {exc.strerror or exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}: " if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise LaunchError(f"{source}: {where}not valid YAML ({problem})") from None
    return graph_from_mapping(data, source, path.parent, enable=enable, disable=disable)


def graph_from_mapping(data: Any, source: str, base_dir: Path | str = ".", *,
                       enable: Iterable[str] = (), disable: Iterable[str] = ()) -> LaunchGraph:
    """The graph of an already parsed launch file (``base_dir``: where relative ``config``
    paths start). Raises :class:`LaunchError`."""
    base = Path(base_dir)
    top = _mapping(data, source, "the file")
    _no_unknown(top, TOP_FIELDS, source, "top level")
    namespace = top.get("namespace", DEFAULT_NAMESPACE)
    if not isinstance(namespace, str):
        raise LaunchError(f"{source}: namespace: expected a string, got {namespace!r}")
    _check_key(namespace, f"{source}: namespace")
    config = _config_path(top.get("config"), base, f"{source}: config")

    hosts_data = _mapping(top.get("hosts"), source, "hosts")
    if not hosts_data:
        raise LaunchError(f"{source}: hosts: at least one host is needed (e.g. local: "
                          "{listen: [tcp/127.0.0.1:7447]})")
    hosts = {}
    for name, spec in hosts_data.items():
        hosts[str(name)] = _host(str(name), spec, source)

    external = tuple(_key_list(top.get("external"), f"{source}: external"))

    raw_nodes = top.get("nodes")
    if not isinstance(raw_nodes, list) or not raw_nodes:
        raise LaunchError(f"{source}: nodes: expected a list of nodes, got {raw_nodes!r}")
    nodes: list[NodeSpec] = []
    seen: set[str] = set()
    for i, raw in enumerate(raw_nodes):
        node = _node(raw, i, source, base, hosts, config)
        if node.id in seen:
            raise LaunchError(f"{source}: node {node.id}: id: duplicate (ids name the nodes' "
                              "health and status keys)")
        seen.add(node.id)
        nodes.append(node)

    for flag, ids, value in (("--enable", enable, True), ("--disable", disable, False)):
        for node_id in ids:
            if node_id not in seen:
                raise LaunchError(f"{source}: {flag} {node_id}: no such node (nodes: "
                                  f"{', '.join(n.id for n in nodes)})")
            nodes = [dataclasses.replace(n, enabled=value) if n.id == node_id else n
                     for n in nodes]

    graph = LaunchGraph(source=source, namespace=namespace, hosts=hosts, external=external,
                        nodes=tuple(nodes), config=config)
    _check_flow(graph)
    return graph


def _host(name: str, spec: Any, source: str) -> HostSpec:
    where = f"{source}: hosts.{name}"
    if not _NAME.match(name):
        raise LaunchError(f"{where}: not a valid host name (letters, digits, _ . -)")
    data = _mapping(spec, source, f"hosts.{name}")
    _no_unknown(data, HOST_FIELDS, source, f"hosts.{name}")
    listen = _str_list(data.get("listen"), f"{where}.listen")
    connect = _str_list(data.get("connect"), f"{where}.connect")
    if not listen:
        raise LaunchError(f"{where}.listen: empty; the host's router needs an endpoint its "
                          "nodes connect to (e.g. tcp/127.0.0.1:7447)")
    for i, ep in enumerate(listen):
        _check_endpoint(ep, f"{where}.listen[{i}]")
    for i, ep in enumerate(connect):
        _check_endpoint(ep, f"{where}.connect[{i}]")
    return HostSpec(name, tuple(listen), tuple(connect))


def _node(raw: Any, index: int, source: str, base: Path, hosts: Mapping[str, HostSpec],
          default_config: Path | None) -> NodeSpec:
    data = _mapping(raw, source, f"nodes[{index}]")
    node_id = data.get("id")
    if not isinstance(node_id, str) or not node_id:
        raise LaunchError(f"{source}: nodes[{index}]: id: missing (every node needs an id)")
    if not _NAME.match(node_id):
        raise LaunchError(f"{source}: node {node_id}: id: not valid (letters, digits, _ . -; "
                          "it is a key chunk)")
    where = f"{source}: node {node_id}"
    unknown = sorted(set(data) - set(NODE_FIELDS))
    if unknown:
        raise LaunchError(f"{where}: {unknown[0]}: unknown field (known: "
                          f"{', '.join(NODE_FIELDS)})")
    service = data.get("service")
    if not isinstance(service, str) or not service:
        raise LaunchError(f"{where}: service: missing (the graspstate service it runs)")
    host = data.get("host")
    if host is None:
        if len(hosts) != 1:
            raise LaunchError(f"{where}: host: missing (the file has several hosts: "
                              f"{', '.join(hosts)})")
        host = next(iter(hosts))
    if not isinstance(host, str) or host not in hosts:
        raise LaunchError(f"{where}: host: `{host}` is not in hosts ({', '.join(hosts)})")
    params = _mapping(data.get("params"), source, f"node {node_id}: params")
    for key, value in params.items():
        _check_param(str(key), value, f"{where}: params.{key}")
    args = _args(data.get("args"), f"{where}: args")
    inputs = _ports(data.get("inputs"), source, node_id, "inputs")
    outputs = _ports(data.get("outputs"), source, node_id, "outputs")
    config = (_config_path(data["config"], base, f"{where}: config") if "config" in data
              else default_config)
    enabled = data.get("enabled", True)
    if not isinstance(enabled, bool):
        raise LaunchError(f"{where}: enabled: expected true or false, got {enabled!r}")
    restart = data.get("restart", "always")
    if restart not in RESTART_POLICIES:
        raise LaunchError(f"{where}: restart: {restart!r} is not one of "
                          f"{', '.join(RESTART_POLICIES)}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise LaunchError(f"{where}: description: expected a string")
    return NodeSpec(id=node_id, service=service, host=host, params=dict(params), args=args,
                    inputs=inputs, outputs=outputs, config=config, enabled=enabled,
                    restart=str(restart), description=description)


def _check_flow(graph: LaunchGraph) -> None:
    """Every input key of an enabled node is output by an enabled node or listed in external.

    Several nodes may output one key (every fusion node publishes ``fusion/estimate``; the
    estimate's ``mode`` tells them apart); a queryable's key must be a node's own, which the
    file cannot tell from a published one, so that is left to the author.
    """
    src = graph.source
    producer = graph.producers()
    disabled = {key: n.id for n in graph.nodes if not n.enabled for key in n.outputs.values()}
    external = set(graph.external)
    for n in graph.nodes:
        if not n.enabled:
            continue
        for name, key in n.inputs.items():
            if key in producer or key in external:
                continue
            why = (f"its producer, node {disabled[key]}, is disabled" if key in disabled
                   else "no node outputs it and it is not in external")
            raise LaunchError(f"{src}: node {n.id}: inputs.{name}: key {key} has no producer "
                              f"({why})")


# ------------------------------------------------------------------------ command lines, plans
def local_endpoint(endpoint: str) -> str:
    """``endpoint`` with a wildcard address (0.0.0.0, [::]) replaced by loopback."""
    return endpoint.replace("/0.0.0.0:", "/127.0.0.1:").replace("/[::]:", "/[::1]:")


def param_flags(params: Mapping[str, Any]) -> list[str]:
    """The flags of a node's params: ``key: value`` -> ``--key value`` (underscores -> dashes);
    a list -> the flag once per item; true -> the bare flag; false or null -> nothing."""
    out: list[str] = []
    for key, value in params.items():
        flag = "--" + str(key).replace("_", "-")
        if value is True:
            out.append(flag)
        elif value is False or value is None:
            continue
        elif isinstance(value, list):
            for item in value:
                out += [flag, _scalar_text(item)]
        else:
            out += [flag, _scalar_text(value)]
    return out


def node_argv(graph: LaunchGraph, node: NodeSpec, *, connect: str | None = None,
              node_flags: bool = True) -> list[str]:
    """``["service", SERVICE, ...]``: the command line (after the ``graspstate`` entry point)
    of ``node``, connecting to ``connect`` (default: its host's router). ``node_flags``: pass
    ``--node ID --host-name HOST`` (services without them hold ``NS/health/<service>``)."""
    endpoint = connect or graph.hosts[node.host].local_endpoint
    argv = ["service", node.service, *node.args, "--namespace", graph.namespace,
            "--connect", endpoint]
    if node_flags:
        argv += ["--node", node.id, "--host-name", node.host]
    if node.config is not None:
        argv += ["--config", str(node.config)]
    for prefix, ports in (("--input-", node.inputs), ("--output-", node.outputs)):
        for name, key in ports.items():
            argv += [prefix + name.replace("_", "-"), key]
    return argv + param_flags(node.params)


ParserFactory = Callable[[str], argparse.ArgumentParser]


def plan_nodes(graph: LaunchGraph, services: Collection[str], parser_for: ParserFactory, *,
               host: str | None = None, strict_hosts: Collection[str] | None = None,
               ) -> list[NodePlan]:
    """Check the enabled nodes (of ``host``, or of every host) against their services and give
    their command lines; raises :class:`LaunchError` (module docstring).

    ``services``: the known service names; ``parser_for(service)``: a fresh full parser of it.
    A service whose module cannot be imported here (a missing optional dependency, e.g. OpenCV
    for vision on a robot PC) is an error for a node of ``strict_hosts`` (default: ``host``, or
    every host) and a "not checked here" note for the others.
    """
    strict = set(strict_hosts) if strict_hosts is not None else (
        {host} if host is not None else set(graph.hosts))
    plans: list[NodePlan] = []
    for node in graph.nodes:
        if not node.enabled or (host is not None and node.host != host):
            continue
        plans.append(_plan_node(graph, node, services, parser_for, node.host in strict))
    health: dict[str, str] = {}
    for plan in _all_health_names(graph, services, parser_for, plans):
        other = health.get(plan.health_name)
        if other is not None:
            raise LaunchError(
                f"{graph.source}: node {plan.node.id}: service {plan.node.service} holds "
                f"NS/health/{plan.health_name}, as node {other} does: "
                + ("it takes no --node, so one such node per namespace"
                   if not plan.has_node_flags else "ids must differ"))
        health[plan.health_name] = plan.node.id
    return plans


def _all_health_names(graph: LaunchGraph, services: Collection[str], parser_for: ParserFactory,
                      plans: list[NodePlan]) -> list[NodePlan]:
    """``plans`` plus cheap plans of the other hosts' enabled nodes (health names only)."""
    done = {p.node.id for p in plans}
    out = list(plans)
    for node in graph.nodes:
        if node.enabled and node.id not in done:
            try:
                out.append(_plan_node(graph, node, services, parser_for, strict=False))
            except LaunchError:
                continue  # reported when that host is launched or checked
    return out


def _plan_node(graph: LaunchGraph, node: NodeSpec, services: Collection[str],
               parser_for: ParserFactory, strict: bool) -> NodePlan:
    where = f"{graph.source}: node {node.id}"
    if node.service not in services:
        raise LaunchError(f"{where}: service: unknown service `{node.service}` (known: "
                          f"{', '.join(sorted(services))})")
    for key in node.params:
        if key.replace("-", "_") in RESERVED_PARAMS:
            raise LaunchError(f"{where}: params.{key}: set by the launcher (use the node's "
                              "id, host, config or the file's namespace)")
    probe = parser_for(node.service)
    try:  # the first parse loads a service's options (graspstate.cli.service imports lazily)
        probe_message, _ = _try_parse(probe, [])
    except (ImportError, OSError) as exc:  # a missing package, or a library it loads
        missing = (getattr(exc, "name", None) or "").split(".")[0]
        why = (f"needs `{missing}`, which is not installed here" if missing
               else f"cannot be loaded here: {' '.join(str(exc).split())}")
        if strict:
            raise LaunchError(f"{where}: service: `{node.service}` {why}") from None
        return NodePlan(node, tuple(node_argv(graph, node)), node.id, True, checked=False,
                        note=f"not checked here: needs {missing}" if missing
                        else f"not checked here: {why}")
    flags = _option_strings(probe) - {"-h", "--help"}
    if not flags:
        raise LaunchError(f"{where}: service: {probe_message or 'cannot be loaded'}")
    has_node = "--node" in flags
    for field_name, flag in _flag_fields(node):
        if flag not in flags:
            raise LaunchError(f"{where}: {field_name}: `{flag}` is not an option of service "
                              f"{node.service} (graspstate service {node.service} --help)")
    argv = node_argv(graph, node, node_flags=has_node)
    message, unknown = _try_parse(parser_for(node.service), argv[2:])
    if message:
        raise LaunchError(f"{where}: {message}")
    if unknown:
        raise LaunchError(f"{where}: args: unexpected argument(s) {shlex.join(unknown)} for "
                          f"service {node.service}")
    return NodePlan(node, tuple(argv), node.id if has_node else node.service, has_node)


def _flag_fields(node: NodeSpec) -> list[tuple[str, str]]:
    """(field, flag) of every flag a node's file entry turns into."""
    out = [(f"inputs.{n}", "--input-" + n.replace("_", "-")) for n in node.inputs]
    out += [(f"outputs.{n}", "--output-" + n.replace("_", "-")) for n in node.outputs]
    out += [(f"params.{k}", "--" + k.replace("_", "-")) for k in node.params]
    return out


def _option_strings(parser: argparse.ArgumentParser) -> set[str]:
    return {s for action in parser._actions for s in action.option_strings}


def _try_parse(parser: argparse.ArgumentParser, argv: list[str]) -> tuple[str, list[str]]:
    """(the parser's error line or "", the arguments it did not recognise); argparse's usage
    text is swallowed. ImportError (a service's missing dependency) passes through."""
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            _ns, unknown = parser.parse_known_args(argv)
    except SystemExit:
        lines = [ln.strip() for ln in err.getvalue().splitlines() if ln.strip()]
        line = lines[-1] if lines else "the service rejects its arguments"
        return line.split(": error: ", 1)[-1], []
    return "", list(unknown)


# ------------------------------------------------------------------------------------ helpers
def _mapping(data: Any, source: str, where: str) -> dict[str, Any]:
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise LaunchError(f"{source}: {where}: expected a mapping, got {type(data).__name__}")
    return {str(k): v for k, v in data.items()}


def _no_unknown(data: Mapping[str, Any], known: Sequence[str], source: str, where: str) -> None:
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise LaunchError(f"{source}: {where}: {unknown[0]}: unknown field (known: "
                          f"{', '.join(known)})")


def _str_list(value: Any, where: str) -> list[str]:
    if value is None:
        return []
    if isinstance(value, str):
        return [value]
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise LaunchError(f"{where}: expected a list of strings, got {value!r}")
    return list(value)


def _key_list(value: Any, where: str) -> list[str]:
    keys = _str_list(value, where)
    for i, key in enumerate(keys):
        _check_key(key, f"{where}[{i}]")
    return keys


def _args(value: Any, where: str) -> tuple[str, ...]:
    if value is None:
        return ()
    if isinstance(value, str):
        return tuple(shlex.split(value))
    if not isinstance(value, list) or not all(isinstance(v, str | int | float) and
                                              not isinstance(v, bool) for v in value):
        raise LaunchError(f"{where}: expected a list of strings, got {value!r}")
    return tuple(str(v) for v in value)


def _ports(value: Any, source: str, node_id: str, kind: str) -> dict[str, str]:
    data = _mapping(value, source, f"node {node_id}: {kind}")
    out = {}
    for name, key in data.items():
        where = f"{source}: node {node_id}: {kind}.{name}"
        if not _PORT_NAME.match(name):
            raise LaunchError(f"{where}: not a valid name (lower case, digits, _)")
        if not isinstance(key, str):
            raise LaunchError(f"{where}: expected a key such as hand/joint_state, got {key!r}")
        _check_key(key, where)
        out[name] = key
    return out


def _check_param(key: str, value: Any, where: str) -> None:
    if not _PARAM.match(key):
        raise LaunchError(f"{where}: not a valid option name")
    items = value if isinstance(value, list) else [value]
    for item in items:
        if isinstance(item, dict | list) or (isinstance(item, bool) and isinstance(value, list)):
            raise LaunchError(f"{where}: {value!r}: expected a string, a number, true/false "
                              "or a list of strings or numbers")


def _scalar_text(value: Any) -> str:
    return str(value)


def _check_key(key: str, where: str) -> None:
    """A concrete key below the namespace: no empty chunk, no wildcard or selector character."""
    if not key:
        raise LaunchError(f"{where}: the key is empty")
    for i, chunk in enumerate(key.split("/")):
        if not chunk:
            raise LaunchError(f"{where}: key `{key}`: chunk {i} is empty (no leading, trailing "
                              "or double slash)")
        if any(c in chunk for c in _WILDCARD_CHARS):
            raise LaunchError(f"{where}: key `{key}`: chunk `{chunk}` has a wildcard or "
                              "selector character")


def _check_endpoint(endpoint: str, where: str) -> None:
    if not _ENDPOINT.match(endpoint):
        raise LaunchError(f"{where}: `{endpoint}` is not a Zenoh endpoint (e.g. "
                          "tcp/127.0.0.1:7447)")


def _config_path(value: Any, base: Path, where: str) -> Path | None:
    if value is None:
        return None
    if not isinstance(value, str) or not value:
        raise LaunchError(f"{where}: expected a file name, got {value!r}")
    path = Path(value).expanduser()
    path = (path if path.is_absolute() else base / path).resolve()
    if not path.is_file():
        raise LaunchError(f"{where}: {value}: no such file ({path})")
    return path
