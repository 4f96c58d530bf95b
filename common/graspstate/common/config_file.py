"""One YAML file configures the estimator and every service (``--config FILE``).

Layout (``graspstate config --dump`` prints it with every default and a line on each key)::

    estimator:            # the EKF (fusion service, graspstate eval/bench), by sensor or stage
      process_noise: {sigma_pos_rw_m: 0.008, ...}
      joints: {sigma_contact_m: 0.002, ...}      # contacts from the joint positions
      torque: {force_threshold_N: 8.0, ...}      # contacts inferred from the joint torques
      update: {...}
      prediction: {...}
      vision: {sigma_pixel_px: 4.0, ...}         # camera features (pixels)
      stepping: {update_rate_hz: 25.0, ...}
    features:             # the vision service and graspstate eval: the two feature sources
      apriltag: {quad_decimate: 1.5, ...}        # graspstate.common.vision.feature_config
      extracted: {min_matches: 5, ...}
    transport:            # every service: the Zenoh flags of graspstate.common.transport
      connect: [tcp/192.168.1.10:7447]
    services:             # one section per service, keyed by its command-line options
      recorder: {with_ground_truth: true}

Keys are the option names with underscores (``--with-ground-truth`` is ``with_ground_truth``).
A value in the file replaces the option's default; a flag given on the command line still wins.
The estimator keys, their sections and ranges come from
:data:`graspstate.common.estimation.config.PARAMETERS`; the service and transport keys from the
services' own argument parsers, so each option is defined once, where it is used.

Errors are :class:`ConfigError`, naming the file and the key (``cfg.yaml: estimator.joints.
sigma_contact_m: -1 is out of range (expected > 0)``): unknown keys (with the known ones), wrong
types, values out of range, positional arguments (they stay on the command line).
"""

from __future__ import annotations

import argparse
import dataclasses
import enum
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from graspstate.common.estimation.config import PARAMETERS, EkfConfig, MeasurementModel
from graspstate.common.vision import feature_config
from graspstate.common.vision.feature_config import FeatureConfigs

TOP_LEVEL = ("estimator", "features", "transport", "services")
FEATURE_SECTIONS = {"apriltag": feature_config.TagFeatureConfig,
                    "extracted": feature_config.ContourFeatureConfig}


class ConfigError(ValueError):
    """A configuration file that cannot be used; the text names the file and the key."""


@dataclass(frozen=True)
class GraspstateConfig:
    """A loaded configuration file: the estimator's parameters (validated) and the raw sections
    of the transport and of each service (validated against their parsers when applied)."""

    estimator: EkfConfig = field(default_factory=EkfConfig)
    features: FeatureConfigs = field(default_factory=FeatureConfigs)
    transport: Mapping[str, Any] = field(default_factory=dict)
    services: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    source: str = "<defaults>"


def estimator_sections() -> dict[str, list[str]]:
    """Section name -> the EkfConfig fields listed under it, in the table's order."""
    sections: dict[str, list[str]] = {}
    for name, spec in PARAMETERS.items():
        sections.setdefault(spec.section, []).append(name)
    return sections


def load_config(path: Path | str) -> GraspstateConfig:
    """Read and check ``path`` (module docstring). :class:`ConfigError` on any problem."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
        raise ConfigError(f"{path}: not valid YAML{where}: "
                          f"{getattr(exc, 'problem', None) or exc}") from None
    return config_from_mapping({} if data is None else data, str(path))


def config_from_mapping(data: Any, source: str) -> GraspstateConfig:
    """The configuration in ``data`` (a parsed file); ``source`` names it in errors."""
    top = _mapping(data, source, "")
    _no_unknown(top, TOP_LEVEL, source, "")
    estimator = estimator_config(top.get("estimator") or {}, source)
    features = features_config(top.get("features") or {}, source)
    transport = _mapping(top.get("transport") or {}, source, "transport")
    services_raw = _mapping(top.get("services") or {}, source, "services")
    services = {str(k): _mapping(v or {}, source, f"services.{k}")
                for k, v in services_raw.items()}
    return GraspstateConfig(estimator, features, transport, services, source)


def features_config(data: Any, source: str = "<mapping>") -> FeatureConfigs:
    """The ``features`` section: ``apriltag`` and ``extracted``, each a mapping of the fields
    of :mod:`graspstate.common.vision.feature_config`."""
    top = _mapping(data, source, "features")
    _no_unknown(top, tuple(FEATURE_SECTIONS), source, "features")
    made: dict[str, Any] = {}
    for section, cls in FEATURE_SECTIONS.items():
        where = f"features.{section}"
        try:
            made[section] = feature_config.config_from_mapping(
                cls, _mapping(top.get(section) or {}, source, where))
        except ValueError as exc:
            raise ConfigError(f"{source}: {where}.{exc}") from None
    return FeatureConfigs(**made)


def estimator_config(data: Any, source: str = "<mapping>") -> EkfConfig:
    """An :class:`EkfConfig` from the ``estimator`` section (sections of keys)."""
    sections = estimator_sections()
    top = _mapping(data, source, "estimator")
    values: dict[str, Any] = {}
    for section, entries in top.items():
        where = f"estimator.{section}"
        if section not in sections:
            hint = ""
            if section in PARAMETERS:
                hint = f" ({section} belongs under estimator.{PARAMETERS[section].section})"
            raise ConfigError(f"{source}: {where}: unknown section{hint}; known: "
                              f"{sorted(sections)}")
        entries = _mapping(entries or {}, source, where)
        _no_unknown(entries, sections[section], source, where)
        for key, value in entries.items():
            spec = PARAMETERS[key]
            if spec.kind == "enum" and isinstance(value, str):
                try:
                    value = MeasurementModel(value)
                except ValueError:
                    pass  # spec.problem names the choices
            problem = spec.problem(value)
            if problem:
                raise ConfigError(f"{source}: {where}.{key}: {value!r} is not allowed ({problem})")
            values[key] = value
    try:
        return EkfConfig(**values)
    except (TypeError, ValueError) as exc:  # a rule across fields, should one be added
        raise ConfigError(f"{source}: estimator: {exc}") from None


# --------------------------------------------------------------------- services and transport
def settable_actions(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    """The options of ``parser`` a file may set, by key (``dest``): no help, no positionals."""
    out = {}
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction | argparse._VersionAction):
            continue
        if action.option_strings and action.dest != argparse.SUPPRESS and action.dest != "config":
            out[action.dest] = action
    return out


def positional_keys(parser: argparse.ArgumentParser) -> set[str]:
    return {a.dest for a in parser._actions if not a.option_strings}


def apply_section(parser: argparse.ArgumentParser, values: Mapping[str, Any], source: str,
                  where: str, allowed: Mapping[str, argparse.Action] | None = None) -> None:
    """Make the values of one section the defaults of ``parser``'s options (checked through
    each option's own type and choices); :class:`ConfigError` naming ``where.key`` otherwise."""
    actions = settable_actions(parser) if allowed is None else dict(allowed)
    positionals = positional_keys(parser)
    defaults = {}
    for key, value in values.items():
        if key in positionals:
            raise ConfigError(f"{source}: {where}.{key}: a positional argument; give it on the "
                              "command line")
        if key not in actions:
            raise ConfigError(f"{source}: {where}.{key}: unknown key; known: {sorted(actions)}")
        defaults[key] = _option_value(actions[key], value, f"{source}: {where}.{key}")
    parser.set_defaults(**defaults)


def _option_value(action: argparse.Action, value: Any, where: str) -> Any:
    flag = isinstance(action, argparse._StoreTrueAction | argparse._StoreFalseAction
                      | argparse.BooleanOptionalAction)
    if flag:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: {value!r} is not allowed (expected true or false)")
        return value
    if isinstance(action, argparse._StoreConstAction | argparse._CountAction):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: {value!r} is not allowed (expected an integer)")
        return value
    many = isinstance(action, argparse._AppendAction) or action.nargs in ("*", "+") or (
        isinstance(action.nargs, int) and action.nargs > 1)
    if value is None:
        return [] if isinstance(action, argparse._AppendAction) else None
    if many:
        items = value if isinstance(value, list) else [value]
        return [_scalar(action, v, where) for v in items]
    if isinstance(value, list | dict):
        raise ConfigError(f"{where}: {value!r} is not allowed (expected one value)")
    return _scalar(action, value, where)


def _scalar(action: argparse.Action, value: Any, where: str) -> Any:
    if isinstance(value, list | dict) or isinstance(value, bool):
        raise ConfigError(f"{where}: {value!r} is not allowed (expected "
                          f"{_type_name(action)})")
    text = str(value)
    converted: Any = text
    if action.type is not None and callable(action.type):
        try:
            converted = action.type(text)
        except (TypeError, ValueError, argparse.ArgumentTypeError) as exc:
            detail = str(exc) or f"expected {_type_name(action)}"
            raise ConfigError(f"{where}: {value!r} is not allowed ({detail})") from None
    if action.choices is not None and converted not in action.choices:
        raise ConfigError(f"{where}: {value!r} is not allowed (expected one of "
                          f"{list(action.choices)})")
    return converted


def _type_name(action: argparse.Action) -> str:
    return getattr(action.type, "__name__", "a string") if action.type else "a string"


def config_flag_value(argv: list[str]) -> str | None:
    """The value of ``--config FILE`` / ``--config=FILE`` in ``argv`` (the last one), or None:
    read before parsing, so that the file's values become defaults the command line overrides."""
    found = None
    for i, arg in enumerate(argv):
        if arg == "--config" and i + 1 < len(argv):
            found = argv[i + 1]
        elif arg.startswith("--config="):
            found = arg.split("=", 1)[1]
    return found


# ------------------------------------------------------------------------------------- dump
def dump(config: GraspstateConfig, transport_parser: argparse.ArgumentParser,
         service_parsers: Mapping[str, argparse.ArgumentParser | str]) -> str:
    """The effective configuration as YAML, each key with a one-line description and its
    allowed values as a comment. A service given as a string is not available here (its extra
    is missing); the string says why and is written as a comment."""
    origin = ("the defaults" if config.source == "<defaults>"
              else f"the values of {config.source} over the defaults")
    lines = [f"# graspstate configuration: {origin}.",
             "# Edit and pass with --config FILE; a flag on the command line still wins.",
             "estimator:"]
    for section, names in estimator_sections().items():
        lines.append(f"  {section}:")
        for name in names:
            spec = PARAMETERS[name]
            lines.append(_line(4, name, getattr(config.estimator, name),
                               f"{spec.doc}; {spec.range_text()}"))
    lines.append("features:  # the vision service and graspstate eval")
    for section in FEATURE_SECTIONS:
        lines.append(f"  {section}:")
        values, docs = getattr(config.features, section), feature_config.DOCS[section]
        for f in dataclasses.fields(values):
            lines.append(_line(4, f.name, getattr(values, f.name), docs[f.name]))
    lines.append("transport:  # every service")
    lines += _parser_lines(transport_parser, config.transport, 2, config.source, "transport")
    lines.append("services:")
    for name, parser in service_parsers.items():
        if isinstance(parser, str):
            lines.append(f"  # {name}: {parser}")
            continue
        lines.append(f"  {name}:")
        body = _parser_lines(parser, config.services.get(name, {}), 4, config.source,
                             f"services.{name}")
        lines += body or ["    {}"]
    return "\n".join(lines) + "\n"


def _parser_lines(parser: argparse.ArgumentParser, values: Mapping[str, Any], indent: int,
                  source: str, where: str) -> list[str]:
    apply_section(parser, values, source, where)
    out = []
    for key, action in settable_actions(parser).items():
        value = parser.get_default(key)
        help_text = (action.help or "").replace("%(default)s", str(action.default))
        if help_text == argparse.SUPPRESS:
            continue
        out.append(_line(indent, key, value, " ".join(help_text.split())))
    return out


def _line(indent: int, key: str, value: Any, comment: str) -> str:
    text = yaml.safe_dump(_plain(value), default_flow_style=True, width=1000).strip()
    text = text.removesuffix("\n...").removesuffix("...").strip()
    return f"{' ' * indent}{key}: {text}" + (f"  # {comment}" if comment else "")


def _plain(value: Any) -> Any:
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


# ---------------------------------------------------------------------------------- helpers
def _mapping(data: Any, source: str, where: str) -> dict[str, Any]:
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: {where or 'the file'}: expected a mapping of keys, got "
                          f"{type(data).__name__}")
    bad = [k for k in data if not isinstance(k, str)]
    if bad:
        raise ConfigError(f"{source}: {where or 'the file'}: key {bad[0]!r} is not a string")
    return data


def _no_unknown(data: Mapping[str, Any], known: Iterator[str] | list[str] | tuple[str, ...],
                source: str, where: str) -> None:
    known = list(known)
    for key in data:
        if key not in known:
            raise ConfigError(f"{source}: {f'{where}.' if where else ''}{key}: unknown key; "
                              f"known: {sorted(known)}")


def ekf_fields() -> list[str]:
    """The EkfConfig field names (a test checks PARAMETERS against them)."""
    return [f.name for f in dataclasses.fields(EkfConfig)]
