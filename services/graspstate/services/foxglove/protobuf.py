"""Decode protobuf messages with the schema that travels beside them (a ``FileDescriptorSet``).

The Foxglove SDK writes its messages as protobuf and embeds each channel's schema as a serialised
``google.protobuf.FileDescriptorSet`` (MCAP schema encoding ``protobuf``; the WebSocket server
advertises the same bytes, base64). This module reads those descriptors and decodes a message
into plain Python values without ``google.protobuf`` (not a graspstate dependency): it checks an
export or a live stream against the schemas the SDK itself published.

Output of :meth:`ProtoSchema.decode`: a ``dict`` per message, field name -> value; every field
of the schema is present (proto3 defaults: 0, 0.0, False, "", b"", [] for repeated fields,
``None`` for an absent sub-message); enums as their integer. Unknown field numbers raise
:class:`ProtoError` (the data does not match its schema). Only what proto3 schemas use is
supported (no groups, no maps beyond their repeated-message form).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

# FieldDescriptorProto.Type values
_DOUBLE, _FLOAT, _INT64, _UINT64, _INT32, _FIXED64, _FIXED32, _BOOL, _STRING = range(1, 10)
_GROUP, _MESSAGE, _BYTES, _UINT32, _ENUM, _SFIXED32, _SFIXED64, _SINT32, _SINT64 = range(10, 19)
_LABEL_REPEATED = 3
_VARINT_TYPES = {_INT64, _UINT64, _INT32, _BOOL, _UINT32, _ENUM, _SINT32, _SINT64}
_DEFAULTS: dict[int, Any] = {_DOUBLE: 0.0, _FLOAT: 0.0, _STRING: "", _BYTES: b""}


class ProtoError(ValueError):
    """Bytes that are not a valid message of the schema, or a schema that cannot be read."""


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        if i >= len(buf):
            raise ProtoError("truncated varint")
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        if not b & 0x80:
            return value, i
        shift += 7
        if shift > 63:
            raise ProtoError("varint longer than 10 bytes")


def _fields(buf: bytes) -> list[tuple[int, int, Any]]:
    """``(field number, wire type, raw value)`` of each record: an int for varint and fixed
    wire types, bytes for length-delimited ones."""
    out: list[tuple[int, int, Any]] = []
    i = 0
    while i < len(buf):
        tag, i = _varint(buf, i)
        number, wire = tag >> 3, tag & 7
        value: int | bytes
        if wire == 0:
            value, i = _varint(buf, i)
        elif wire == 1:
            value, i = buf[i:i + 8], i + 8
        elif wire == 2:
            n, i = _varint(buf, i)
            value, i = buf[i:i + n], i + n
        elif wire == 5:
            value, i = buf[i:i + 4], i + 4
        else:
            raise ProtoError(f"field {number}: unsupported wire type {wire}")
        if i > len(buf):
            raise ProtoError(f"field {number}: truncated")
        out.append((number, wire, value))
    return out


@dataclass(frozen=True)
class _Field:
    name: str
    number: int
    type: int
    repeated: bool
    type_name: str  # ".package.Message" for messages and enums


def _read_message_types(desc: bytes, prefix: str, into: dict[str, list[_Field]]) -> None:
    """DescriptorProto: name 1, field 2, nested_type 3."""
    name = ""
    fields: list[_Field] = []
    nested: list[bytes] = []
    for number, _, value in _fields(desc):
        if number == 1:
            name = value.decode()
        elif number == 2:
            f: dict[int, Any] = {n: v for n, _, v in _fields(value)}
            fields.append(_Field(f.get(1, b"").decode(), int(f.get(3, 0)), int(f.get(5, 0)),
                                 int(f.get(4, 1)) == _LABEL_REPEATED, f.get(6, b"").decode()))
        elif number == 3:
            nested.append(value)
    full = f"{prefix}.{name}"
    into[full] = fields
    for n in nested:
        _read_message_types(n, full, into)


class ProtoSchema:
    """The message types of a serialised ``FileDescriptorSet``; :meth:`decode` one of them."""

    def __init__(self, descriptor_set: bytes) -> None:
        self.types: dict[str, list[_Field]] = {}
        for number, _, file_desc in _fields(descriptor_set):
            if number != 1:
                continue
            package = ""
            messages = []
            for n, _, value in _fields(file_desc):  # FileDescriptorProto: package 2, messages 4
                if n == 2:
                    package = value.decode()
                elif n == 4:
                    messages.append(value)
            for m in messages:
                _read_message_types(m, f".{package}" if package else "", self.types)
        if not self.types:
            raise ProtoError("the descriptor set defines no message type")

    def decode(self, type_name: str, data: bytes) -> dict[str, Any]:
        """Decode ``data`` as the message ``type_name`` (e.g. ``foxglove.FrameTransforms``)."""
        full = type_name if type_name.startswith(".") else f".{type_name}"
        if full not in self.types:
            raise ProtoError(f"no message type {type_name} in the schema")
        return self._decode(full, bytes(data))

    def _decode(self, full: str, data: bytes) -> dict[str, Any]:
        fields = {f.number: f for f in self.types[full]}
        out: dict[str, Any] = {}
        for f in fields.values():
            out[f.name] = [] if f.repeated else (
                None if f.type == _MESSAGE else _DEFAULTS.get(f.type, 0 if f.type != _BOOL
                                                               else False))
        for number, wire, raw in _fields(data):
            if number not in fields:
                raise ProtoError(f"{full[1:]}: unknown field number {number}")
            f = fields[number]
            if f.repeated and wire == 2 and f.type not in (_MESSAGE, _STRING, _BYTES):
                out[f.name].extend(self._packed(f, raw))
                continue
            value = self._scalar(f, wire, raw)
            if f.repeated:
                out[f.name].append(value)
            else:
                out[f.name] = value
        return out

    def _packed(self, f: _Field, raw: bytes) -> list[Any]:
        if f.type in (_DOUBLE, _FIXED64, _SFIXED64):
            return [self._scalar(f, 1, raw[i:i + 8]) for i in range(0, len(raw), 8)]
        if f.type in (_FLOAT, _FIXED32, _SFIXED32):
            return [self._scalar(f, 5, raw[i:i + 4]) for i in range(0, len(raw), 4)]
        values, i = [], 0
        while i < len(raw):
            v, i = _varint(raw, i)
            values.append(self._scalar(f, 0, v))
        return values

    def _scalar(self, f: _Field, wire: int, raw: Any) -> Any:
        expected = (0 if f.type in _VARINT_TYPES else 1 if f.type in (_DOUBLE, _FIXED64, _SFIXED64)
                    else 5 if f.type in (_FLOAT, _FIXED32, _SFIXED32) else 2)
        if wire != expected:
            raise ProtoError(f"field {f.name}: wire type {wire}, expected {expected}")
        t = f.type
        if t == _DOUBLE:
            return struct.unpack("<d", raw)[0]
        if t == _FLOAT:
            return struct.unpack("<f", raw)[0]
        if t in (_FIXED64, _SFIXED64):
            return struct.unpack("<Q" if t == _FIXED64 else "<q", raw)[0]
        if t in (_FIXED32, _SFIXED32):
            return struct.unpack("<I" if t == _FIXED32 else "<i", raw)[0]
        if t == _BOOL:
            return bool(raw)
        if t in (_INT64, _INT32, _ENUM):
            return raw - (1 << 64) if raw >= 1 << 63 else raw
        if t in (_UINT64, _UINT32):
            return raw
        if t in (_SINT32, _SINT64):
            return (raw >> 1) ^ -(raw & 1)
        if t == _STRING:
            return raw.decode()
        if t == _BYTES:
            return bytes(raw)
        if t == _MESSAGE:
            if f.type_name not in self.types:
                raise ProtoError(f"field {f.name}: type {f.type_name} is not in the schema")
            return self._decode(f.type_name, raw)
        raise ProtoError(f"field {f.name}: unsupported type {t}")
