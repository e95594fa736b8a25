"""The JSON Schema of every telemetry payload (``telemetry.schema.json``).

``validate(topic, payload)`` checks one sample (tests, ``hil monitor
--validate``); it needs the ``jsonschema`` package (a test dependency),
imported only when called.
"""
from __future__ import annotations

import functools
import json
from pathlib import Path
from typing import Any

SCHEMA_PATH = Path(__file__).resolve().parent / "telemetry.schema.json"


@functools.lru_cache(maxsize=1)
def load_schema() -> dict[str, Any]:
    with open(SCHEMA_PATH, encoding="utf-8") as handle:
        return json.load(handle)


def topics() -> dict[str, str]:
    """topic suffix -> $defs name."""
    return dict(load_schema()["x-topics"])


@functools.lru_cache(maxsize=None)
def _validator(topic: str) -> Any:
    import jsonschema

    schema = load_schema()
    try:
        definition = schema["x-topics"][topic]
    except KeyError:
        raise KeyError(f"no schema for telemetry topic {topic!r}") from None
    wrapper = {"$schema": schema["$schema"], "$defs": schema["$defs"],
               "$ref": f"#/$defs/{definition}"}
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
