"""Validation of every telemetry sample a subscriber receives (hostile input).

Anyone who can reach the router can put anything on ``<prefix>/<vehicle>/...``:
not JSON, not UTF-8, megabytes, ``NaN``, ``1e400``, a 400-digit integer, a
list where an object belongs. :class:`SampleValidator` turns raw bytes into
a payload that matches ``telemetry.schema.json`` and whose every number is
finite and bounded, or into a *reason* it was refused; it never raises.
Consumers (``hil monitor``) count the reasons and skip the sample.

Checks, in order (the reason in brackets):

1. size <= ``MAX_PAYLOAD_BYTES`` [``too_large``];
2. UTF-8 [``not_utf8``];
3. JSON [``not_json``], where every number is finite [``non_finite``: ``NaN``,
   ``Infinity``, ``1e400``] and ``|x| <= MAX_ABS_NUMBER`` with integers of at
   most 16 digits [``out_of_bounds``]: checked while parsing, so it holds
   inside free-form objects too (``run/metadata`` ``parameters``);
4. a JSON object [``not_object``];
5. a topic the schema knows [``unknown_topic``];
6. the topic's definition in ``telemetry.schema.json`` [``schema``], and every
   string at most ``MAX_STRING_CHARS`` long [``schema``] and valid Unicode (a
   JSON escape ``\\ud800`` is not) [``not_utf8``].

Step 6 compiles the shipped schema into plain Python checks (``jsonschema``
takes about 1 ms a sample here, too slow for a full bus). The compiler knows
the keywords the schema uses (``type enum required properties
additionalProperties allOf $ref minimum maximum exclusiveMinimum pattern
propertyNames items``) and refuses any other, so the schema cannot grow a
rule that is silently skipped. One deliberate difference: ``"integer"``
means a JSON integer literal; JSON Schema would also accept ``1.0``, which
would break integer formatting. The tests check the verdicts against
``jsonschema`` on random payloads.

Pure: no zenoh, no clock.
"""
from __future__ import annotations

import json
import math
import re
from collections.abc import Callable
from typing import Any

from hil.common.errors import InputError

from .schema import load_schema

MAX_PAYLOAD_BYTES = 1 << 20  # largest sample accepted [bytes] (a busload window with
#                              thousands of IDs is ~100 kB)
MAX_ABS_NUMBER = 1.0e15  # |every number| (Unix times ~1.8e9 s, counts far below)
MAX_INT_DIGITS = 16  # digits of an integer literal (1e15 has 16)
MAX_STRING_CHARS = 4096  # longest string value checked by the schema

#: every reason a sample can be refused, in the order they are checked
REASONS = ("too_large", "not_utf8", "not_json", "non_finite", "out_of_bounds", "not_object",
           "unknown_topic", "schema")


class Rejected(Exception):
    """A sample refused for ``reason`` (one of :data:`REASONS`)."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


# --------------------------------------------------------------- JSON parsing
def _parse_float(text: str) -> float:
    value = float(text)
    if -MAX_ABS_NUMBER <= value <= MAX_ABS_NUMBER:  # False for NaN and inf too
        return value
    if not math.isfinite(value):
        raise Rejected("non_finite", f"number {text[:40]} is not finite")
    raise Rejected("out_of_bounds", f"|{text[:40]}| > {MAX_ABS_NUMBER:g}")


def _parse_int(text: str) -> int:
    if len(text) > MAX_INT_DIGITS and len(text.lstrip("-")) > MAX_INT_DIGITS:
        raise Rejected("out_of_bounds", f"integer of {len(text.lstrip('-'))} digits")
    value = int(text)
    if -MAX_ABS_NUMBER <= value <= MAX_ABS_NUMBER:
        return value
    raise Rejected("out_of_bounds", f"|{text}| > {MAX_ABS_NUMBER:g}")


def _parse_constant(text: str) -> Any:
    raise Rejected("non_finite", f"{text} is not a JSON number")


_DECODER = json.JSONDecoder(parse_float=_parse_float, parse_int=_parse_int,
                            parse_constant=_parse_constant)


def parse(raw: bytes | bytearray | memoryview | str) -> Any:
    """Bytes -> JSON value with the checks 1-3; raises :class:`Rejected`."""
    if len(raw) > MAX_PAYLOAD_BYTES:
        raise Rejected("too_large", f"{len(raw)} bytes > {MAX_PAYLOAD_BYTES}")
    if isinstance(raw, str):
        text = raw
    else:
        try:
            text = bytes(raw).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise Rejected("not_utf8", str(exc)) from None
    try:
        return _DECODER.decode(text)
    except Rejected:
        raise
    except (ValueError, RecursionError) as exc:
        raise Rejected("not_json", str(exc)[:200]) from None


# ----------------------------------------------------------- schema compiler
#: a compiled check: value -> None (valid) or "<path>: <what is wrong>", where the
#: path ("/a/0/b") is built only on failure, as the error travels up
Check = Callable[[Any], "str | None"]

_ANNOTATIONS = frozenset({"description", "title", "$comment", "examples", "default"})
_KNOWN = frozenset({"type", "enum", "required", "properties", "additionalProperties", "allOf",
                    "$ref", "minimum", "maximum", "exclusiveMinimum", "pattern",
                    "propertyNames", "items"}) | _ANNOTATIONS


class SchemaUnsupported(InputError):
    """The schema uses a keyword this compiler does not implement."""


_NUMBER_TYPES = (int, float)

_TYPE_SETS: dict[str, tuple[type, ...]] = {  # exact types (bool is no int here)
    "object": (dict,), "array": (list,), "string": (str,), "number": (int, float),
    "integer": (int,), "boolean": (bool,), "null": (type(None),),
}


def _json_key(v: Any) -> tuple[str, Any]:
    """Equality as JSON means it (``True`` is not ``1``)."""
    if type(v) is bool:
        return ("bool", v)
    if type(v) in _NUMBER_TYPES:
        return ("number", v)
    return (type(v).__name__, v)


def _sequence(checks: list[Check]) -> Check:
    if not checks:
        return lambda v: None
    if len(checks) == 1:
        return checks[0]
    if len(checks) == 2:
        first, second = checks

        def both(v: Any) -> str | None:
            return first(v) or second(v)
        return both
    frozen = tuple(checks)

    def every(v: Any) -> str | None:
        for check in frozen:
            error = check(v)
            if error:
                return error
        return None
    return every


class _Compiler:
    def __init__(self, root: dict[str, Any]) -> None:
        self.root = root
        self.refs: dict[str, Check] = {}

    def ref(self, pointer: str) -> Check:
        if not pointer.startswith("#/$defs/") or pointer.count("/") != 2:
            raise SchemaUnsupported(f"only #/$defs/NAME references are supported: {pointer}")
        check = self.refs.get(pointer)
        if check is None:
            slot: list[Check] = []
            # placeholder while compiling (recursion): the lambda reads the slot when called
            self.refs[pointer] = lambda v: slot[0](v)  # noqa: PLW0108
            name = pointer.rsplit("/", 1)[1]
            slot.append(self.compile(self.root["$defs"][name]))
            check = self.refs[pointer] = slot[0]
        return check

    def compile(self, schema: Any) -> Check:
        if schema is True:
            return lambda v: None
        if schema is False:
            return lambda v: ": nothing is allowed here"
        if not isinstance(schema, dict):
            raise SchemaUnsupported(f"schema must be an object or a boolean: {schema!r}")
        unknown = set(schema) - _KNOWN
        if unknown:
            raise SchemaUnsupported(f"unsupported schema keyword(s) {sorted(unknown)}")
        checks: list[Check] = []
        if "$ref" in schema:
            checks.append(self.ref(schema["$ref"]))
        for sub in schema.get("allOf", ()):
            checks.append(self.compile(sub))
        if "type" in schema:
            names = schema["type"] if isinstance(schema["type"], list) else [schema["type"]]
            allowed_types = frozenset(t for n in names for t in _TYPE_SETS[n])
            label = "/".join(names)
            checks.append(lambda v: None if type(v) in allowed_types else f": not {label}")
        if "enum" in schema:
            allowed = {_json_key(e) for e in schema["enum"]}
            shown = schema["enum"]

            def enum(v: Any) -> str | None:
                try:
                    ok = _json_key(v) in allowed
                except TypeError:  # unhashable (list, dict): never one of our enums
                    ok = False
                return None if ok else f": not one of {shown}"
            checks.append(enum)
        low, high = schema.get("minimum"), schema.get("maximum")
        above = schema.get("exclusiveMinimum")
        if low is not None or high is not None or above is not None:
            def limits(v: Any) -> str | None:
                if type(v) in _NUMBER_TYPES:
                    if low is not None and v < low:
                        return f": {v!r} < minimum {low}"
                    if high is not None and v > high:
                        return f": {v!r} > maximum {high}"
                    if above is not None and v <= above:
                        return f": {v!r} <= exclusiveMinimum {above}"
                return None
            checks.append(limits)
        if "pattern" in schema:
            search = re.compile(schema["pattern"]).search
            shown_pattern = schema["pattern"]
            checks.append(lambda v: f": does not match {shown_pattern}"
                          if type(v) is str and not search(v) else None)
        if "required" in schema:
            required = tuple(schema["required"])

            def has_required(v: Any) -> str | None:
                if type(v) is dict:
                    for name in required:
                        if name not in v:
                            return f": {name!r} is required"
                return None
            checks.append(has_required)
        if "properties" in schema or "additionalProperties" in schema:
            properties = {name: self.compile(sub)
                          for name, sub in schema.get("properties", {}).items()}
            extra = schema.get("additionalProperties", True)
            if extra is True:  # only the named properties have rules: look them up
                named = tuple(properties.items())

                def members(v: Any) -> str | None:
                    if type(v) is dict:
                        for name, check in named:
                            if name in v:
                                error = check(v[name])
                                if error:
                                    return f"/{name}{error}"
                    return None
            else:
                extra_check = self.compile(extra)

                def members(v: Any) -> str | None:
                    if type(v) is dict:
                        for name, value in v.items():
                            error = properties.get(name, extra_check)(value)
                            if error:
                                return f"/{name[:40]}{error}"
                    return None
            checks.append(members)
        if "propertyNames" in schema:
            names_check = self.compile(schema["propertyNames"])

            def property_names(v: Any) -> str | None:
                if type(v) is dict:
                    for name in v:
                        error = names_check(name)
                        if error:
                            return f"/<key {name[:40]!r}>{error}"
                return None
            checks.append(property_names)
        if "items" in schema:
            item_check = self.compile(schema["items"])

            def items(v: Any) -> str | None:
                if type(v) is list:
                    for k, item in enumerate(v):
                        error = item_check(item)
                        if error:
                            return f"/{k}{error}"
                return None
            checks.append(items)
        return _sequence(checks)


# a lone surrogate can only come from a \uD800-\uDFFF escape: strict UTF-8 refuses it raw
_SURROGATE_ESCAPE = re.compile(rb"\\u[dD][89a-fA-F]")
_FAMILY_MEMBER = re.compile(r"^[A-Za-z0-9_.\-]{1,128}$")  # one plain key chunk (keys.py)


def _check_string(text: str, path: str) -> None:
    if len(text) > MAX_STRING_CHARS:
        raise Rejected("schema", f"{path}: string of {len(text)} chars > {MAX_STRING_CHARS}")
    if not text.isascii():
        try:
            text.encode("utf-8")
        except UnicodeEncodeError:  # a JSON escape such as \ud800: no Unicode text
            raise Rejected("not_utf8", f"{path}: string with a lone surrogate") from None


def _check_strings(value: Any, path: str) -> None:
    """Every string, keys included: at most MAX_STRING_CHARS, valid Unicode."""
    kind = type(value)
    if kind is str:
        _check_string(value, path)
    elif kind is dict:
        for key, item in value.items():
            _check_string(key, path + "/<key>")
            if type(item) in (str, dict, list):
                _check_strings(item, f"{path}/{key[:40]}")
    elif kind is list:
        for k, item in enumerate(value):
            if type(item) in (str, dict, list):
                _check_strings(item, f"{path}/{k}")


def _strings_need_a_look(raw: bytes | bytearray | memoryview | str) -> bool:
    """Only a payload longer than MAX_STRING_CHARS can hold a too long string,
    only one with a surrogate escape a lone surrogate."""
    if len(raw) > MAX_STRING_CHARS:
        return True
    data = raw.encode("utf-8", "surrogatepass") if isinstance(raw, str) else bytes(raw)
    return _SURROGATE_ESCAPE.search(data) is not None


class SampleValidator:
    """Raw sample -> validated payload, per topic of the shipped schema."""

    def __init__(self, schema: dict[str, Any] | None = None) -> None:
        schema = schema if schema is not None else load_schema()
        compiler = _Compiler(schema)
        self.checks: dict[str, Check] = {
            topic: compiler.ref(f"#/$defs/{name}") for topic, name in schema["x-topics"].items()}
        # <family>/<one plain chunk>: car_bus/<Message> ... (named at run time)
        self.family_checks: dict[str, Check] = {
            family: compiler.ref(f"#/$defs/{name}")
            for family, name in schema.get("x-topic-families", {}).items()}

    def _check_of(self, topic: str) -> Check | None:
        check = self.checks.get(topic)
        if check is None and self.family_checks:
            family, sep, member = topic.partition("/")
            if sep and _FAMILY_MEMBER.match(member):
                check = self.family_checks.get(family)
        return check

    @property
    def topics(self) -> frozenset[str]:
        return frozenset(self.checks)

    def errors(self, topic: str, payload: Any) -> str | None:
        """Schema and string check of an already parsed payload (None: valid)."""
        check = self._check_of(topic)
        if check is None:
            return f"no schema for topic {topic!r}"
        error = check(payload)
        if error:
            return error.lstrip(": ") if error.startswith(":") else error
        try:
            _check_strings(payload, "")
        except Rejected as exc:
            return exc.detail
        return None

    def check(self, topic: str, raw: bytes | bytearray | memoryview | str) -> dict[str, Any]:
        """The validated payload of one sample; raises :class:`Rejected`."""
        payload = parse(raw)
        if type(payload) is not dict:
            raise Rejected("not_object", f"payload is a JSON {type(payload).__name__}")
        check = self._check_of(topic)
        if check is None:
            raise Rejected("unknown_topic", f"no schema for topic {topic[:80]!r}")
        error = check(payload)
        if error:
            raise Rejected("schema", (error if error[0] == "/" else "<root>" + error)[:300])
        if _strings_need_a_look(raw):
            _check_strings(payload, "")
        return payload
