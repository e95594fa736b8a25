"""The JSON form of Foxglove's well-known schemas (hil.viewers.foxglove_schemas)
is the SDK's own: every payload the viewers write is valid against the schema
derived from foxglove-sdk's descriptors, is accepted field by field by the
SDK's message classes, and survives a round trip through the SDK's protobuf
encoder (decoded here with the same descriptors) value for value."""
from __future__ import annotations

import math
import struct
from typing import Any

import jsonschema
import pytest

from hil.viewers import foxglove_schemas as fs
from hil.viewers import scene
from hil.viewers.schemas import FOXGLOVE_TOPICS, log_entry

foxglove_messages = pytest.importorskip("foxglove.messages")

T_NS = 1_797_132_670 * 10**9 + 250_000_001


def _camel(name: str) -> str:
    return "".join(part.capitalize() for part in name.split("_"))


def _enum_class(enum: fs.Enum) -> Any:
    """The SDK's Python enum whose members are this descriptor enum's values."""
    wanted = {_camel(name) for name, _ in enum.values}
    for attr in dir(foxglove_messages):
        cls = getattr(foxglove_messages, attr)
        if isinstance(cls, type) and wanted <= set(dir(cls)) and not hasattr(cls, "encode"):
            return cls
    raise LookupError(enum.full_name)


def to_sdk(type_name: str, value: Any, types: dict) -> Any:
    """A JSON payload as the SDK's message object (kwargs by field name)."""
    if type_name in fs.TIME_TYPES:
        cls = foxglove_messages.Timestamp if type_name.endswith("Timestamp") \
            else foxglove_messages.Duration
        return cls(value["sec"], value["nsec"])
    message = types[type_name]
    kwargs = {}
    for field in message.fields:
        raw = value[field.name]

        def convert(item: Any, field: fs.Field = field) -> Any:
            if field.type == 11:  # message
                return to_sdk(field.type_name, item, types)
            if field.type == 14:  # enum
                enum = types[field.type_name]
                name = next(n for n, number in enum.values if number == item)
                return getattr(_enum_class(enum), _camel(name))
            return item

        kwargs[field.name] = [convert(i) for i in raw] if field.repeated else convert(raw)
    cls = getattr(foxglove_messages, message.full_name.split(".")[-1])
    return cls(**kwargs)


def _scalar(field: fs.Field, wire: int, value: Any) -> Any:
    if field.type == 1:  # double
        return struct.unpack("<d", value.to_bytes(8, "little"))[0]
    if field.type == 2:  # float
        return struct.unpack("<f", value.to_bytes(4, "little"))[0]
    if field.type == 8:
        return bool(value)
    if field.type == 9:
        return value.decode()
    if field.type == 12:
        return bytes(value)
    return value  # integers, enums (non-negative here)


def _default(field: fs.Field, types: dict) -> Any:
    if field.repeated:
        return []
    if field.type == 11:
        return decode(field.type_name, b"", types)
    return {1: 0.0, 2: 0.0, 8: False, 9: "", 12: b""}.get(field.type, 0)


def decode(type_name: str, data: bytes, types: dict) -> Any:
    """Protobuf bytes -> the JSON form (proto3 defaults filled in)."""
    if type_name in fs.TIME_TYPES:
        fields = {number: value for number, _, value in fs.wire_fields(data)}
        return {"sec": fields.get(1, 0), "nsec": fields.get(2, 0)}
    message = types[type_name]
    by_number = {f.number: f for f in message.fields}
    out = {f.name: _default(f, types) for f in message.fields}
    for number, wire, value in fs.wire_fields(data):
        field = by_number[number]
        if field.type == 11:
            item = decode(field.type_name, value, types)
            items = [item]
        elif field.repeated and wire == 2 and field.type not in (9, 12):  # packed scalars
            size = 8 if field.type == 1 else 4
            items = [_scalar(field, 1 if size == 8 else 5, int.from_bytes(value[i:i + size],
                                                                          "little"))
                     for i in range(0, len(value), size)]
        else:
            items = [_scalar(field, wire, value)]
        if field.repeated:
            out[field.name].extend(items)
        else:
            out[field.name] = items[0]
    return out


def round_trip(name: str, payload: dict[str, Any]) -> dict[str, Any]:
    cls = getattr(foxglove_messages, name.removeprefix("foxglove."))
    schema = cls.get_schema()
    types = fs.descriptors(bytes(schema.data))
    encoded = to_sdk(f".{schema.name}", payload, types).encode()
    return decode(f".{schema.name}", encoded, types)


PAYLOADS = {
    "foxglove.PoseInFrame": scene.pose_in_frame(T_NS, 12.5, -3.25, 2.5),
    "foxglove.FrameTransform": scene.frame_transform(T_NS, scene.VEHICLE_FRAME, 1.0, 2.0,
                                                     -0.75),
    "foxglove.SceneUpdate": scene.scene_update(T_NS, {"reference": [(0.0, 5.0), (0.5, 5.25)],
                                                      "truth": [(1.0, 2.0)]}),
    "foxglove.Log": log_entry(T_NS, "warning", "plant SAFE STATE: fault heartbeat_lost",
                              "plant"),
}


@pytest.mark.parametrize("name", sorted(PAYLOADS))
def test_payloads_survive_the_sdks_encoder_value_for_value(name: str) -> None:
    payload = PAYLOADS[name]
    jsonschema.Draft202012Validator(fs.json_schema(name)).validate(payload)
    assert round_trip(name, payload) == payload


def test_every_foxglove_channel_uses_a_schema_the_sdk_defines() -> None:
    for topic, name in FOXGLOVE_TOPICS.items():
        schema = fs.json_schema(name)
        assert schema["title"] == name, topic
        assert set(schema["properties"]) == set(schema["required"])
    frame = fs.json_schema("FrameTransform")
    assert set(frame["properties"]) == {"timestamp", "parent_frame_id", "child_frame_id",
                                        "translation", "rotation"}
    assert frame["properties"]["timestamp"]["required"] == ["sec", "nsec"]
    level = fs.json_schema("Log")["properties"]["level"]
    assert [c["const"] for c in level["oneOf"]] == [0, 1, 2, 3, 4, 5]


def test_a_wrong_field_is_refused_by_the_schema_and_the_sdk() -> None:
    bad = scene.pose_in_frame(T_NS, 1.0, 2.0, 0.0)
    bad["pose"]["position"]["x"] = "one"
    assert list(jsonschema.Draft202012Validator(fs.json_schema("PoseInFrame"))
                .iter_errors(bad))
    with pytest.raises(TypeError):
        foxglove_messages.Pose(position=foxglove_messages.Vector3(x=1.0), heading=1.0)


def test_the_heading_is_a_rotation_about_z() -> None:
    q = scene.yaw_quaternion(math.pi / 2)
    assert (q["x"], q["y"]) == (0.0, 0.0)
    assert q["z"] == math.sin(math.pi / 4) and q["w"] == math.cos(math.pi / 4)


def test_the_descriptor_reader_refuses_garbage() -> None:
    with pytest.raises(fs.DescriptorError):
        fs.descriptors(b"\x0a\xff\xff")  # a length beyond the data
    with pytest.raises(fs.DescriptorError):
        fs.descriptors(b"\x0b")  # wire type 3 (a group)
    with pytest.raises(fs.DescriptorError, match="not a message"):
        fs.schema_from_descriptors("foxglove.Nothing", b"")
    with pytest.raises(KeyError):
        fs.json_schema("NoSuchSchema")
