"""JSON Schemas of the message types, generated from their msgspec definitions.

One file per top-level message type, ``schemas/<TypeName>.json``, written deterministically
(sorted keys, two-space indent, trailing newline) so that the committed files can be compared
byte for byte with what the definitions in :mod:`graspstate.common.messages` produce. The same
text is embedded in every MCAP channel of that type (schema encoding ``jsonschema``).

The schema describes the JSON form of a message (``bytes`` as base64 strings); the msgpack form on
the wire has the same structure with ``bytes`` as msgpack bin. Shape and value rules that JSON
Schema does not carry (lengths tied to other fields, unit quaternions, finiteness) are enforced by
the decoder, not by the schema.

``versions.json`` in the same folder maps each published
:data:`~graspstate.common.messages.SCHEMA_VERSION` to the fingerprint (SHA-256) of all schemas
under it. Writing records the fingerprint of a new version; it refuses, and the check fails, when
the definitions change under a version already recorded: a changed message needs a new number,
so that a build that cannot read it says so (:mod:`graspstate.common.messages`, Versions).

Usage::

    python -m graspstate.common.schemas [--out DIR]   # (re)write DIR/*.json (default schemas/)
    python -m graspstate.common.schemas --check       # exit 1 and list the files that drifted

Every install generates the same text from its own definitions, so nothing reads ``schemas/`` at
run time; the folder is the published copy for other tools (and the drift check keeps it true).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from functools import cache
from pathlib import Path

import msgspec

from graspstate.common.log import get_logger, setup_logging
from graspstate.common.messages import MESSAGE_TYPES, SCHEMA_VERSION, Message

_log = get_logger("schemas")

# The published copy: schemas/ at the top of the repository (run from there, as make does).
DEFAULT_DIR = Path("schemas")

_BY_NAME: dict[str, type[Message]] = {kind.__name__: kind for kind in MESSAGE_TYPES}
VERSIONS_FILE = "versions.json"  # schema version -> fingerprint of its schemas


class SchemaVersionError(RuntimeError):
    """The definitions changed under a schema version already published."""


def message_type(kind: type[Message] | str) -> type[Message]:
    """The message type itself, given the type or its name (e.g. ``"JointState"``)."""
    if isinstance(kind, str):
        try:
            return _BY_NAME[kind]
        except KeyError:
            raise KeyError(f"no message type named `{kind}`") from None
    if kind not in MESSAGE_TYPES:
        raise KeyError(f"{kind!r} is not one of the message types")
    return kind


@cache
def _schema_json(kind: type[Message]) -> str:
    schema = msgspec.json.schema(kind)
    return json.dumps(schema, indent=2, sort_keys=True, ensure_ascii=False) + "\n"


def schema_json(kind: type[Message] | str) -> str:
    """The JSON Schema of ``kind`` (a message type or its name) as deterministic text."""
    return _schema_json(message_type(kind))


def schema_path(out_dir: Path, kind: type[Message]) -> Path:
    return Path(out_dir) / f"{kind.__name__}.json"


def fingerprint() -> str:
    """SHA-256 (hex) of every message type's schema, by type name: what a version number
    stands for."""
    h = hashlib.sha256()
    for name in sorted(_BY_NAME):
        h.update(f"{name}\n{schema_json(name)}".encode())
    return h.hexdigest()


def published_versions(out_dir: Path | str = DEFAULT_DIR) -> dict[str, str]:
    """``versions.json`` of ``out_dir`` (empty when there is none)."""
    path = Path(out_dir) / VERSIONS_FILE
    if not path.is_file():
        return {}
    data = json.loads(path.read_text(encoding="utf-8"))
    if not isinstance(data, dict) or not all(isinstance(v, str) for v in data.values()):
        raise ValueError(f"{path}: expected an object of version -> fingerprint strings")
    return data


def _version_problem(versions: dict[str, str]) -> str:
    recorded = versions.get(str(SCHEMA_VERSION))
    if recorded is None:
        return f"no fingerprint of schema version {SCHEMA_VERSION}"
    if recorded != fingerprint():
        return (f"the message definitions changed under schema version {SCHEMA_VERSION}, "
                "already published: raise SCHEMA_VERSION in graspstate/common/messages.py")
    return ""


def write_schemas(out_dir: Path | str = DEFAULT_DIR) -> list[Path]:
    """Write every message type's schema into ``out_dir``; returns the paths written.

    Records the fingerprint of a new :data:`SCHEMA_VERSION` in ``versions.json``; raises
    :class:`SchemaVersionError` (writing nothing) when the definitions changed under a recorded
    one. Files left over from removed types are not deleted (``drifted`` lists them)."""
    out = Path(out_dir)
    versions = published_versions(out)
    problem = _version_problem(versions)
    if problem and str(SCHEMA_VERSION) in versions:
        raise SchemaVersionError(f"{out / VERSIONS_FILE}: {problem}")
    out.mkdir(parents=True, exist_ok=True)
    if problem:
        versions[str(SCHEMA_VERSION)] = fingerprint()
        (out / VERSIONS_FILE).write_text(json.dumps(versions, indent=2, sort_keys=True) + "\n",
                                         encoding="utf-8")
    written = []
    for kind in MESSAGE_TYPES:
        path = schema_path(out, kind)
        path.write_text(schema_json(kind), encoding="utf-8")
        written.append(path)
    return written


def drifted(out_dir: Path | str = DEFAULT_DIR) -> list[str]:
    """Names of the files in ``out_dir`` that differ from the generated schemas: missing,
    changed, or a ``.json`` file that no message type produces; and ``versions.json`` when it
    holds no fingerprint of :data:`SCHEMA_VERSION` or another one (with the reason)."""
    out = Path(out_dir)
    bad = []
    expected = {schema_path(out, kind).name: schema_json(kind) for kind in MESSAGE_TYPES}
    for name, text in expected.items():
        path = out / name
        if not path.is_file():
            bad.append(f"{name} (missing)")
        elif path.read_text(encoding="utf-8") != text:
            bad.append(f"{name} (differs)")
    if out.is_dir():
        bad.extend(f"{p.name} (no such message type)" for p in sorted(out.glob("*.json"))
                   if p.name not in expected and p.name != VERSIONS_FILE)
    problem = _version_problem(published_versions(out))
    if problem:
        bad.append(f"{VERSIONS_FILE} ({problem})")
    return bad


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m graspstate.common.schemas",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_DIR, help="schema folder")
    parser.add_argument("--check", action="store_true",
                        help="write nothing; exit 1 if any file differs from the definitions")
    args = parser.parse_args(argv)
    setup_logging()
    if args.check:
        bad = drifted(args.out)
        for name in bad:
            print(f"drifted: {args.out / name}", file=sys.stderr)
        if bad:
            print("regenerate with: python -m graspstate.common.schemas", file=sys.stderr)
        return 1 if bad else 0
    try:
        paths = write_schemas(args.out)
    except SchemaVersionError as exc:
        print(f"python -m graspstate.common.schemas: {exc}", file=sys.stderr)
        return 1
    for path in paths:
        _log.info("wrote %s", path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
