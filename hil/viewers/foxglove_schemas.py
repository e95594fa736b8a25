"""Foxglove's well-known schemas (``foxglove.FrameTransform``,
``foxglove.PoseInFrame``, ``foxglove.SceneUpdate``, ``foxglove.Log`` ...) as
JSON Schemas, derived from the definitions foxglove-sdk ships.

The project's channels are JSON with JSON Schemas; Foxglove recognises a
well-known schema by its name whatever the encoding, and its JSON form uses
the protobuf field names, ``{"sec", "nsec"}`` for times and durations,
integers for enums and base64 for bytes. foxglove-sdk's Python package
carries each schema as a protobuf ``FileDescriptorSet``
(``foxglove.messages.<Name>.get_schema().data``); :func:`json_schema`
reads that set (a small wire-format reader, no protobuf package needed) and
builds the JSON Schema from it, so field names and types are the SDK's own
and follow the SDK on an upgrade. ``tests/unit/test_viewers_foxglove_schemas.py``
round-trips payloads through the SDK's encoder to prove it.

:func:`descriptors` is pure (bytes in); only :func:`json_schema` imports
foxglove.
"""
from __future__ import annotations

import functools
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

TIME_TYPES = (".google.protobuf.Timestamp", ".google.protobuf.Duration")

# FieldDescriptorProto.Type
_DOUBLE, _FLOAT, _INT64, _UINT64, _INT32, _FIXED64, _FIXED32, _BOOL, _STRING = range(1, 10)
_MESSAGE, _BYTES, _UINT32, _ENUM, _SFIXED32, _SFIXED64, _SINT32, _SINT64 = range(11, 19)
_INTEGERS = {_INT64, _UINT64, _INT32, _FIXED64, _FIXED32, _UINT32, _SFIXED32, _SFIXED64,
             _SINT32, _SINT64}
_UNSIGNED = {_UINT64, _FIXED64, _FIXED32, _UINT32}
_LABEL_REPEATED = 3


class DescriptorError(ValueError):
    """The bytes are not a protobuf FileDescriptorSet this reader understands."""


# ------------------------------------------------------------------ wire format
def varint(data: bytes, pos: int) -> tuple[int, int]:
    """(value, next position) of the base-128 varint at ``pos``."""
    value = shift = 0
    while True:
        if pos >= len(data) or shift > 63:
            raise DescriptorError("truncated or overlong varint")
        byte = data[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return value, pos
        shift += 7


def wire_fields(data: bytes) -> Iterator[tuple[int, int, Any]]:
    """(field number, wire type, value) of every field of one message: an int
    for varints and fixed-size fields, bytes for length-delimited ones."""
    pos = 0
    while pos < len(data):
        key, pos = varint(data, pos)
        number, wire = key >> 3, key & 7
        value: int | bytes
        if wire == 0:
            value, pos = varint(data, pos)
        elif wire == 1:
            value, pos = int.from_bytes(data[pos:pos + 8], "little"), pos + 8
        elif wire == 5:
            value, pos = int.from_bytes(data[pos:pos + 4], "little"), pos + 4
        elif wire == 2:
            size, pos = varint(data, pos)
            value, pos = data[pos:pos + size], pos + size
        else:
            raise DescriptorError(f"wire type {wire} (groups) not supported")
        if pos > len(data):
            raise DescriptorError("truncated field")
        yield number, wire, value


# ------------------------------------------------------------------ descriptors
@dataclass(frozen=True)
class Field:
    name: str
    number: int
    type: int  # FieldDescriptorProto.Type
    repeated: bool
    type_name: str  # ".foxglove.Pose" for messages and enums, else ""


@dataclass(frozen=True)
class Message:
    full_name: str  # "foxglove.PoseInFrame"
    fields: tuple[Field, ...]


@dataclass(frozen=True)
class Enum:
    full_name: str
    values: tuple[tuple[str, int], ...]


def _field(data: bytes) -> Field:
    name, number, kind, label, type_name = "", 0, 0, 1, ""
    for key, _, value in wire_fields(data):
        if key == 1:
            name = value.decode()
        elif key == 3:
            number = value
        elif key == 4:
            label = value
        elif key == 5:
            kind = value
        elif key == 6:
            type_name = value.decode()
    return Field(name, number, kind, label == _LABEL_REPEATED, type_name)


def _enum(data: bytes, scope: str) -> Enum:
    name, values = "", []
    for key, _, value in wire_fields(data):
        if key == 1:
            name = value.decode()
        elif key == 2:
            entry = {k: v for k, _, v in wire_fields(value)}
            values.append((entry.get(1, b"").decode(), entry.get(2, 0)))
    return Enum(f"{scope}.{name}", tuple(values))


def _message(data: bytes, scope: str, types: dict[str, Message | Enum]) -> None:
    name, fields, nested = "", [], []
    for key, _, value in wire_fields(data):
        if key == 1:
            name = value.decode()
        elif key == 2:
            fields.append(_field(value))
        elif key in (3, 4):
            nested.append((key, value))
    full = f"{scope}.{name}"
    types[full] = Message(full.lstrip("."), tuple(fields))
    for key, value in nested:
        if key == 3:
            _message(value, full, types)
        else:
            enum = _enum(value, full)
            types[enum.full_name] = enum


def descriptors(file_descriptor_set: bytes) -> dict[str, Message | Enum]:
    """Every message and enum of a FileDescriptorSet, by fully qualified name
    with a leading dot (``.foxglove.Pose``), as protobuf type names are."""
    types: dict[str, Message | Enum] = {}
    for key, _, file_bytes in wire_fields(file_descriptor_set):
        if key != 1:
            continue
        package, items = "", []
        for field_key, _, value in wire_fields(file_bytes):
            if field_key == 2:
                package = value.decode()
            elif field_key in (4, 5):
                items.append((field_key, value))
        scope = f".{package}" if package else ""
        for field_key, value in items:
            if field_key == 4:
                _message(value, scope, types)
            else:
                enum = _enum(value, scope)
                types[enum.full_name] = enum
    return types


# ------------------------------------------------------------------ JSON Schema
_TIME = {"type": "object", "properties": {
    "sec": {"type": "integer", "minimum": 0},
    "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}},
    "required": ["sec", "nsec"]}


def _value_schema(field: Field, types: dict[str, Message | Enum]) -> dict[str, Any]:
    if field.type == _MESSAGE:
        if field.type_name in TIME_TYPES:
            return {"title": "time" if field.type_name.endswith("Timestamp") else "duration",
                    **_TIME}
        target = types.get(field.type_name)
        if not isinstance(target, Message):
            raise DescriptorError(f"{field.name}: message type {field.type_name} not in the set")
        return _message_schema(target, types)
    if field.type == _ENUM:
        target = types.get(field.type_name)
        if not isinstance(target, Enum):
            raise DescriptorError(f"{field.name}: enum {field.type_name} not in the set")
        return {"title": target.full_name.lstrip("."),
                "oneOf": [{"title": name, "const": number} for name, number in target.values]}
    if field.type in (_DOUBLE, _FLOAT):
        return {"type": "number"}
    if field.type in _INTEGERS:
        return {"type": "integer", **({"minimum": 0} if field.type in _UNSIGNED else {})}
    if field.type == _BOOL:
        return {"type": "boolean"}
    if field.type == _STRING:
        return {"type": "string"}
    if field.type == _BYTES:
        return {"type": "string", "contentEncoding": "base64"}
    raise DescriptorError(f"{field.name}: field type {field.type} not supported")


def _message_schema(message: Message, types: dict[str, Message | Enum]) -> dict[str, Any]:
    properties = {}
    for field in message.fields:
        value = _value_schema(field, types)
        properties[field.name] = {"type": "array", "items": value} if field.repeated else value
    return {"title": message.full_name, "type": "object", "properties": properties}


def schema_from_descriptors(name: str, file_descriptor_set: bytes) -> dict[str, Any]:
    """The JSON Schema of message ``name`` (``foxglove.PoseInFrame``) of a set;
    every field required (Foxglove reads a missing field as its default, the
    project always writes all of them)."""
    types = descriptors(file_descriptor_set)
    message = types.get(f".{name}")
    if not isinstance(message, Message):
        raise DescriptorError(f"{name} is not a message of the descriptor set")
    schema = _message_schema(message, types)

    def require(node: dict[str, Any]) -> None:
        if node.get("type") == "object" and "properties" in node:
            node["required"] = list(node["properties"])
            for child in node["properties"].values():
                require(child.get("items", child) if child.get("type") == "array" else child)

    require(schema)
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", **schema}


@functools.cache
def json_schema(name: str) -> dict[str, Any]:
    """The JSON Schema of a Foxglove well-known schema (``"PoseInFrame"`` or
    ``"foxglove.PoseInFrame"``), from foxglove-sdk's definition. Returns the
    cached dict: callers copy before changing it."""
    import foxglove.messages

    short = name.removeprefix("foxglove.")
    cls = getattr(foxglove.messages, short, None)
    if cls is None or not hasattr(cls, "get_schema"):
        raise KeyError(f"foxglove-sdk has no message {name!r}")
    schema = cls.get_schema()
    if schema.encoding != "protobuf":
        raise DescriptorError(f"{schema.name}: schema encoding {schema.encoding!r}, expected "
                              "protobuf")
    return schema_from_descriptors(schema.name, bytes(schema.data))
