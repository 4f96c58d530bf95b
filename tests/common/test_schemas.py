"""JSON Schemas: the committed files are the generated ones, and they describe real messages.

The ``jsonschema`` package is not installed here, so the schemas are checked with the small
validator below. It knows every keyword msgspec emits and fails on any other, so a schema cannot
pass by using a keyword the validator would silently ignore; the negative tests show that it
rejects what the schema forbids.
"""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import msgspec
import pytest

from graspstate.common import messages as m
from graspstate.common import schemas

REPO = Path(__file__).resolve().parents[2]

_ANNOTATIONS = {"title", "description", "default", "contentEncoding", "$defs", "$ref"}
_TYPES: dict[str, type] = {"object": dict, "array": list, "string": str, "null": type(None),
                           "boolean": bool}


def validate(value: Any, schema: dict[str, Any], root: dict[str, Any]) -> None:
    """Raise AssertionError if ``value`` does not satisfy ``schema`` (a JSON Schema subset)."""
    unknown = set(schema) - _ANNOTATIONS - {"type", "properties", "required",
                                            "additionalProperties", "items", "anyOf", "enum"}
    assert not unknown, f"validator does not know {unknown}"
    if "$ref" in schema:
        name = schema["$ref"].removeprefix("#/$defs/")
        validate(value, root["$defs"][name], root)
    if "anyOf" in schema:
        errors = []
        for option in schema["anyOf"]:
            try:
                validate(value, option, root)
                break
            except AssertionError as exc:
                errors.append(str(exc))
        else:
            raise AssertionError(f"{value!r} matches no option: {errors}")
    if "enum" in schema:
        assert value in schema["enum"], f"{value!r} not in {schema['enum']}"
    kind = schema.get("type")
    if kind == "integer":
        assert isinstance(value, int) and not isinstance(value, bool), f"{value!r} not integer"
    elif kind == "number":
        assert isinstance(value, int | float) and not isinstance(value, bool), f"{value!r}"
    elif kind is not None:
        assert isinstance(value, _TYPES[kind]), f"{value!r} is not {kind}"
    if kind == "object":
        props = schema.get("properties", {})
        missing = set(schema.get("required", [])) - set(value)
        assert not missing, f"missing {missing}"
        if schema.get("additionalProperties") is False:
            extra = set(value) - set(props)
            assert not extra, f"unknown {extra}"
        for name, sub in props.items():
            if name in value:
                validate(value[name], sub, root)
    if kind == "array" and "items" in schema:
        for item in value:
            validate(item, schema["items"], root)


def json_form(msg: m.Message) -> dict[str, Any]:
    return json.loads(msgspec.json.encode(msg))


def test_committed_schemas_equal_the_generated_ones() -> None:
    assert schemas.drifted(REPO / "schemas") == [], "run: python -m graspstate.common.schemas"
    assert sorted(p.stem for p in (REPO / "schemas").glob("*.json")
                  if p.name != schemas.VERSIONS_FILE) == sorted(k.__name__ for k in m.MESSAGE_TYPES)
    assert str(m.SCHEMA_VERSION) in schemas.published_versions(REPO / "schemas")


def test_schema_text_is_deterministic_json() -> None:
    for kind in m.MESSAGE_TYPES:
        text = schemas.schema_json(kind)
        assert text.endswith("}\n") and text == schemas.schema_json(kind.__name__)
        schema = json.loads(text)
        assert text == json.dumps(schema, indent=2, sort_keys=True) + "\n"
        assert schema["$ref"] == f"#/$defs/{kind.__name__}"
    with pytest.raises(KeyError):
        schemas.schema_json("NoSuchMessage")


def test_drift_is_detected_and_fixed_by_writing(tmp_path: Path) -> None:
    written = schemas.write_schemas(tmp_path)
    assert {p.name for p in written} == {f"{k.__name__}.json" for k in m.MESSAGE_TYPES}
    assert schemas.drifted(tmp_path) == []
    assert schemas.main(["--check", "--out", str(tmp_path)]) == 0
    (tmp_path / "JointState.json").write_text("{}\n")
    (tmp_path / "Image.json").unlink()
    (tmp_path / "OldMessage.json").write_text("{}\n")
    assert schemas.drifted(tmp_path) == ["JointState.json (differs)", "Image.json (missing)",
                                         "OldMessage.json (no such message type)"]
    assert schemas.main(["--check", "--out", str(tmp_path)]) == 1
    assert schemas.main(["--out", str(tmp_path)]) == 0
    assert schemas.drifted(tmp_path) == ["OldMessage.json (no such message type)"]


def test_a_changed_definition_under_a_published_version_is_refused(tmp_path: Path) -> None:
    schemas.write_schemas(tmp_path)
    versions = json.loads((tmp_path / schemas.VERSIONS_FILE).read_text())
    assert versions == {str(m.SCHEMA_VERSION): schemas.fingerprint()}
    # as if the definitions had changed since this version was published
    versions[str(m.SCHEMA_VERSION)] = "0" * 64
    (tmp_path / schemas.VERSIONS_FILE).write_text(json.dumps(versions))
    (tmp_path / "JointState.json").write_text("{}\n")
    bad = schemas.drifted(tmp_path)
    assert bad[0] == "JointState.json (differs)" and "raise SCHEMA_VERSION" in bad[1], bad
    with pytest.raises(schemas.SchemaVersionError, match="raise SCHEMA_VERSION"):
        schemas.write_schemas(tmp_path)
    assert (tmp_path / "JointState.json").read_text() == "{}\n"  # nothing written
    assert schemas.main(["--out", str(tmp_path)]) == 1
    # a new number gets its fingerprint recorded beside the old ones
    (tmp_path / schemas.VERSIONS_FILE).write_text(json.dumps({"1": "f" * 64}))
    schemas.write_schemas(tmp_path)
    assert json.loads((tmp_path / schemas.VERSIONS_FILE).read_text()) == {
        "1": "f" * 64, str(m.SCHEMA_VERSION): schemas.fingerprint()}
    assert schemas.drifted(tmp_path) == []


def test_check_command_passes_on_the_repository() -> None:
    out = subprocess.run([sys.executable, "-m", "graspstate.common.schemas", "--check"],
                         capture_output=True, text=True, timeout=60, cwd=REPO)
    assert out.returncode == 0, out.stderr


@pytest.mark.parametrize("kind", m.MESSAGE_TYPES, ids=lambda k: k.__name__)
def test_schema_accepts_the_json_form_of_a_message(kind: type[m.Message]) -> None:
    schema = json.loads(schemas.schema_json(kind))
    validate(json_form(m.example(kind)), schema, schema)


@pytest.mark.parametrize("kind", m.MESSAGE_TYPES, ids=lambda k: k.__name__)
def test_schema_rejects_what_the_decoder_rejects(kind: type[m.Message]) -> None:
    schema = json.loads(schemas.schema_json(kind))
    good = json_form(m.example(kind))
    required = schema["$defs"][kind.__name__]["required"]
    assert "stamp_ns" in required and "type" in required
    cases = []
    for field in required:
        bad = copy.deepcopy(good)
        del bad[field]
        cases.append(bad)
    cases.append({**good, "unknown_field": 1})
    cases.append({**good, "stamp_ns": "12"})
    cases.append({**good, "stamp_ns": 1.5})
    cases.append({**good, "type": "NotThisType"})
    for bad in cases:
        with pytest.raises(AssertionError):
            validate(bad, schema, schema)


def test_nested_structs_are_checked_through_refs() -> None:
    schema = json.loads(schemas.schema_json(m.GraspEstimate))
    good = json_form(m.example(m.GraspEstimate))
    validate(good, schema, schema)
    for path, value in ((("X_PO", "p_m"), "up"), (("contacts", 0, "distance_m"), None),
                        (("contacts", 0, "link"), 3), (("X_PO", "extra"), 1.0)):
        bad = copy.deepcopy(good)
        target: Any = bad  # a JSON value: nested dicts and lists
        for p in path[:-1]:
            target = target[p]
        target[path[-1]] = value
        with pytest.raises(AssertionError):
            validate(bad, schema, schema)
