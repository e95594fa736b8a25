"""The JSON Schema of every telemetry payload (``telemetry.schema.json``).

``validate(topic, payload)`` checks one sample (tests, ``hil monitor
--validate``); it needs the ``jsonschema`` package (a test dependency),
imported only when called.
"""
from __future__ import annotations

import functools
import json
import re
from pathlib import Path
from typing import Any

SCHEMA_PATH = Path(__file__).resolve().parent / "telemetry.schema.json"
_MEMBER = re.compile(r"^[A-Za-z0-9_.\-]{1,128}$")  # one plain key chunk (keys.py)


@functools.lru_cache(maxsize=1)
def load_schema() -> dict[str, Any]:
    with open(SCHEMA_PATH, encoding="utf-8") as handle:
        return json.load(handle)


def topics() -> dict[str, str]:
    """topic suffix -> $defs name (the fixed topics; families: :func:`families`)."""
    return dict(load_schema()["x-topics"])


def families() -> dict[str, str]:
    """topic family -> $defs name: ``<family>/<one chunk>`` (``car_bus/DI_speed``: a
    message of the car's DBC, named at run time) uses that definition."""
    return dict(load_schema().get("x-topic-families", {}))


def family_of(topic: str) -> str | None:
    """The family of ``topic`` (``car_bus`` of ``car_bus/DI_speed``), else None. The
    member is one plain key chunk (letters, digits, ``_ . -``)."""
    family, sep, member = topic.partition("/")
    if not sep or family not in families() or not _MEMBER.match(member):
        return None
    return family


def definition(topic: str) -> str:
    """The $defs name of ``topic`` (a fixed topic or a family's member); KeyError."""
    fixed = load_schema()["x-topics"].get(topic)
    if fixed is not None:
        return fixed
    family = family_of(topic)
    if family is None:
        raise KeyError(f"no schema for telemetry topic {topic!r}")
    return families()[family]


@functools.cache
def _validator(topic: str) -> Any:
    import jsonschema

    schema = load_schema()
    wrapper = {"$schema": schema["$schema"], "$defs": schema["$defs"],
               "$ref": f"#/$defs/{definition(topic)}"}
    cls = jsonschema.validators.validator_for(wrapper)
    cls.check_schema(wrapper)
    return cls(wrapper)


def validate(topic: str, payload: Any) -> None:
    """Raise ``jsonschema.ValidationError`` (or KeyError: unknown topic)."""
    _validator(topic).validate(payload)


def errors(topic: str, payload: Any) -> list[str]:
    """Every schema violation of ``payload``, as text (empty: valid)."""
    return [f"{'/'.join(map(str, e.absolute_path)) or '<root>'}: {e.message}"
            for e in _validator(topic).iter_errors(payload)]
