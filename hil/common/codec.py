"""Strict codec for the CAN matrix ``dbc/hil_vehicle.dbc``, derived from the DBC.

The DBC is the single source of frame IDs, DLCs, signal layouts, scaling,
units, ranges, cycle times, E2E positions and message classes: it is loaded
with ``cantools.database.load_file(path, strict=True)`` and everything below
is derived from it at load time:

* one NamedTuple class per message (:attr:`Codec.frames`), its fields named by
  the signals' ``HilField`` attribute (SI units as suffix) plus ``counter``
  (the 4-bit alive counter); a signal with a ``GenSigStartValue`` gets that
  value as its default; the field kind from ``HilKind``; for the project's
  DBC these are the typed classes of :mod:`hil.common.frames`, generated from
  it (``scripts/gen_frames.py``) and used wherever they match it exactly;
* the E2E positions from the signals named ``CRC`` (a whole byte) and
  ``AliveCounter`` (4 bits), data ID = CAN ID;
* the message class of each message (``HilMessageClass``: traction, steering,
  heartbeat, state, status, authenticator, sync; "other" for IDs the matrix
  does not know);
* the SecOC positions (:class:`SecOcSpec`) from the signals named
  ``SecOcFreshness`` and ``SecOcMac`` and the message attributes
  ``HilSecOcPdu`` (secured, authenticator, challenge, sync) and
  ``HilSecOcAuthentic`` (the messages an authenticator covers); the full
  freshness length from the database attribute ``HilSecOcFreshnessBits``.
  The codec encodes those bits as 0; :mod:`hil.link.secoc` fills and checks
  them (:meth:`Codec.seal`, :meth:`Codec.mac_payload`).

The classes of the project's DBC are also importable from this module::

    codec = Codec()
    msg = codec.encode(TractionCommand(traction_n=812.5, counter=3))  # can.Message, CRC filled
    frame = codec.decode(msg)          # NamedTuple, or raises FrameError
    codec.frame_id("TractionCommand")  # 0x0C8
    codec.cycle_time_s("PlantPose")    # 0.01 (None for event-sent frames)
    codec.message_class(0x0C8)         # "traction"

Decoding runs for every frame at hundreds of Hz in several processes, so the
codec does not call cantools per frame: at load time it precomputes, per CAN
ID, the bit position, width, sign, scale, offset and raw range of every
signal (all signals are Intel / little-endian; checked at load) and then
decodes with one ``int.from_bytes`` and shifts. Unit tests check that this
fast path agrees bit-for-bit with cantools' own encode/decode.

Checks on decode, in this order (``FrameError.reason``): ``error_frame``,
``remote``, ``fd``, ``extended``, ``unknown_id``, ``dlc`` (exact DLC),
``crc`` (E2E CRC-8, see :mod:`hil.common.e2e`), ``range`` (raw value outside
the DBC min/max, or an undefined enumeration value). Encode raises
``nan`` (NaN/inf) and ``range`` (outside DBC min/max, unknown enumeration
string) instead of clipping; only the ``count`` fields saturate (documented in
the DBC: they are saturating counters).
"""
from __future__ import annotations

import math
import warnings
from collections import namedtuple
from collections.abc import Callable
from functools import cache
from pathlib import Path
from types import SimpleNamespace
from typing import Any, NamedTuple, Protocol, Self

import can
import cantools

from hil.common import frames as generated_frames
from hil.common import resources
from hil.common.e2e import AliveCounter, CounterMonitor, compute_crc  # noqa: F401 (re-export)
from hil.common.frames import *  # noqa: F403 - the frame classes, typed, generated from the DBC

DEFAULT_DBC_PATH = resources.dbc_path()

CRC_SIGNAL = "CRC"
COUNTER_SIGNAL = "AliveCounter"
FRESHNESS_SIGNAL = "SecOcFreshness"
MAC_SIGNAL = "SecOcMac"
SECOC_PDU_ATTRIBUTE = "HilSecOcPdu"
SECOC_AUTHENTIC_ATTRIBUTE = "HilSecOcAuthentic"
FRESHNESS_BITS_ATTRIBUTE = "HilSecOcFreshnessBits"
SECOC_KINDS = ("secured", "authenticator", "challenge", "sync")
_CODEC_SIGNALS = (CRC_SIGNAL, COUNTER_SIGNAL, FRESHNESS_SIGNAL, MAC_SIGNAL)
MESSAGE_CLASS_ATTRIBUTE = "HilMessageClass"
FIELD_ATTRIBUTE = "HilField"
KIND_ATTRIBUTE = "HilKind"
KINDS = ("float", "angle", "bool", "choice", "count")
#: the Python type of a field of each kind on the frame (``counter``: int)
KIND_TYPES: dict[str, type] = {"float": float, "angle": float, "bool": bool, "choice": str,
                               "count": int}
OTHER_CLASS = "other"  # message class of IDs the matrix does not know

FRAME_ERROR_REASONS = frozenset({
    "unknown_id", "dlc", "crc", "range", "nan", "remote", "error_frame", "fd", "extended",
})


class FrameError(ValueError):
    """A frame that must not be used: ``reason`` is one of FRAME_ERROR_REASONS."""

    def __init__(self, reason: str, message: str, arbitration_id: int | None = None) -> None:
        if reason not in FRAME_ERROR_REASONS:
            raise ValueError(f"unknown FrameError reason {reason!r}")
        super().__init__(f"{reason}: {message}")
        self.reason = reason
        self.message = message
        self.arbitration_id = arbitration_id


class Frame(Protocol):
    """A frame: the NamedTuple of one message's fields + ``counter`` (see Codec.frames)."""

    @property
    def counter(self) -> int: ...

    def _replace(self, *args: Any, **changes: Any) -> Self: ...


# What decode returns: the NamedTuple of whichever message the frame's ID names,
# its fields known only when the DBC loads (the project's own classes are typed
# in hil/common/frames.py; a caller that knows the ID may narrow with isinstance)
DecodedFrame = Any


def wrap_angle(angle_rad: float) -> float:
    """Wrap an angle to [-π, π) (ψ on the wire)."""
    wrapped = (angle_rad + math.pi) % (2.0 * math.pi) - math.pi
    return -math.pi if wrapped >= math.pi else wrapped


TAU = 2.0 * math.pi


def turns_of(angle_rad: float, wrapped_rad: float) -> int:
    """The whole turns n with angle ≈ wrapped + 2π·n."""
    return round((angle_rad - wrapped_rad) / TAU)


def unwrap_angle(previous_rad: float, wrapped_rad: float) -> float:
    """The continuous angle nearest to ``previous_rad`` that equals ``wrapped_rad``
    mod 2π, computed as ``wrapped + 2π·n`` (whole turns n): the same operations
    as :func:`hil.common.quantise.quantise_heading`, so an offline run through
    the quantiser and a receiver on the bus get the same ψ to the last bit."""
    return wrapped_rad + TAU * turns_of(previous_rad, wrapped_rad)


class HeadingUnwrapper:
    """Receiver side: turns the wrapped ψ of successive PlantMotion frames into a continuous ψ.

    Valid while |Δψ| between two received samples stays below π (r·Δt < π: at the
    DBC's maximum yaw rate that allows > 1.5 s without a frame).
    """

    __slots__ = ("_last",)

    def __init__(self) -> None:
        self._last: float | None = None

    def update(self, wrapped_rad: float) -> float:
        self._last = wrapped_rad if self._last is None else unwrap_angle(self._last, wrapped_rad)
        return self._last

    def reset(self) -> None:
        self._last = None


class SignalSpec(NamedTuple):
    """Everything the codec needs about one signal, derived from the DBC."""

    name: str
    start: int  # start bit (Intel / little-endian)
    length: int  # bits
    is_signed: bool
    scale: float
    offset: float
    minimum: float  # DBC min (physical)
    maximum: float  # DBC max (physical)
    raw_min: int  # smallest raw value whose physical value is >= minimum
    raw_max: int  # largest raw value whose physical value is <= maximum
    unit: str
    choices: dict[int, str] | None  # raw -> name
    choice_raw: dict[str, int] | None  # name -> raw

    def to_raw(self, value: float) -> int:
        """Physical -> raw exactly as cantools rounds it (``round``, half to even)."""
        return round((value - self.offset) / self.scale)

    def to_physical(self, raw: int) -> float:
        return raw * self.scale + self.offset

    def quantise(self, value: float) -> float:
        """Clamp to the DBC range and round to what survives encode/decode."""
        raw = min(max(self.to_raw(value), self.raw_min), self.raw_max)
        return self.to_physical(raw)


def _signal_spec(signal: Any) -> SignalSpec:
    if signal.byte_order != "little_endian":
        raise ValueError(f"signal {signal.name}: only Intel (little-endian) signals are supported")
    if signal.is_float:
        raise ValueError(f"signal {signal.name}: float signals are not supported")
    if signal.minimum is None or signal.maximum is None:
        raise ValueError(f"signal {signal.name}: the DBC must give a min/max range")
    scale, offset = float(signal.scale), float(signal.offset)
    raw_min = math.ceil((signal.minimum - offset) / scale - 1e-6)
    raw_max = math.floor((signal.maximum - offset) / scale + 1e-6)
    lo, hi = ((-(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1) if signal.is_signed
              else (0, (1 << signal.length) - 1))
    if not lo <= raw_min <= raw_max <= hi:
        raise ValueError(f"signal {signal.name}: DBC range does not fit in {signal.length} bits")
    choices = choice_raw = None
    if signal.choices:
        choices = {int(k): str(v) for k, v in signal.choices.items()}
        choice_raw = {name: raw for raw, name in choices.items()}
    return SignalSpec(signal.name, signal.start, signal.length, signal.is_signed, scale, offset,
                      float(signal.minimum), float(signal.maximum), raw_min, raw_max,
                      signal.unit or "", choices, choice_raw)


def _attribute(owner: Any, db: Any, name: str) -> Any:
    """A DBC attribute of a message or signal (ENUM values as their names),
    the attribute's default where the DBC sets none, None if undefined."""
    attribute = owner.dbc.attributes.get(name) if owner.dbc is not None else None
    definition = db.dbc.attribute_definitions.get(name)
    if attribute is None:
        return None if definition is None else definition.default_value
    value = attribute.value
    choices = getattr(attribute.definition, "choices", None)
    if attribute.definition.type_name == "ENUM" and isinstance(value, int) and choices:
        value = choices[value]
    return value


class E2ESpec(NamedTuple):
    """Where a message carries its E2E protection (from the CRC and AliveCounter signals)."""

    crc_byte: int  # index of the CRC byte in the payload
    counter_shift: int  # bit position of the 4-bit alive counter in the little-endian payload


class SecOcSpec(NamedTuple):
    """Where a message carries its SecOC data (from the SecOcFreshness and
    SecOcMac signals and the HilSecOcPdu / HilSecOcAuthentic attributes)."""

    kind: str  # secured | authenticator | challenge | sync
    freshness_start: int | None  # bit of the truncated freshness value (None: no FV)
    freshness_bits: int  # its length [bits] (0: none)
    mac_start: int  # bit of the truncated MAC
    mac_bits: int  # its length [bits]
    authentic: tuple[str, ...]  # authenticator: the messages it covers, in order
    zero_mask: int  # payload bits (little-endian int) set to 0 in the MAC input


class MessageSpec(NamedTuple):
    """Everything the codec knows about one message, derived from the DBC."""

    name: str
    frame_id: int
    length: int  # DLC [bytes]
    message_class: str  # HilMessageClass
    cycle_s: float | None  # GenMsgCycleTime [s]; None for event-sent messages
    cls: type[Any]  # the frame NamedTuple
    fields: tuple[tuple[str, SignalSpec, str], ...]  # (field, signal, kind)
    e2e: E2ESpec
    decoder: Callable[[int, str], DecodedFrame]  # (payload as little-endian int, name)
    secoc: SecOcSpec | None = None  # None: not a SecOC PDU


def _e2e_spec(name: str, specs: dict[str, SignalSpec], length: int) -> E2ESpec:
    crc, counter = specs.get(CRC_SIGNAL), specs.get(COUNTER_SIGNAL)
    if crc is None or crc.length != 8 or crc.start % 8 or crc.is_signed:
        raise ValueError(f"{name}: the {CRC_SIGNAL} signal must be one unsigned whole byte")
    if counter is None or counter.length != 4 or counter.is_signed \
            or counter.start // 8 != (counter.start + 3) // 8:
        raise ValueError(f"{name}: the {COUNTER_SIGNAL} signal must be 4 unsigned bits in one byte")
    if counter.start // 8 == crc.start // 8 or crc.start // 8 >= length:
        raise ValueError(f"{name}: {COUNTER_SIGNAL} must not share the CRC byte")
    return E2ESpec(crc.start // 8, counter.start)


def _secoc_spec(name: str, message: Any, db: Any, specs: dict[str, SignalSpec], length: int,
                e2e: E2ESpec) -> SecOcSpec | None:
    kind = _attribute(message, db, SECOC_PDU_ATTRIBUTE)
    fv, mac = specs.get(FRESHNESS_SIGNAL), specs.get(MAC_SIGNAL)
    if kind in (None, "none"):
        if fv is not None or mac is not None:
            raise ValueError(f"{name}: {FRESHNESS_SIGNAL}/{MAC_SIGNAL} need {SECOC_PDU_ATTRIBUTE}")
        return None
    if kind not in SECOC_KINDS:
        raise ValueError(f"{name}: {SECOC_PDU_ATTRIBUTE} {kind!r} not in {SECOC_KINDS}")
    if mac is None or mac.is_signed or mac.length < 8:
        raise ValueError(f"{name}: a SecOC PDU needs an unsigned {MAC_SIGNAL} of >= 8 bits")
    if kind in ("secured", "authenticator") and (fv is None or fv.is_signed):
        raise ValueError(f"{name}: a {kind} PDU needs an unsigned {FRESHNESS_SIGNAL} signal")
    mask = 0xFF << (8 * e2e.crc_byte)
    for sig in (fv, mac):
        if sig is not None:
            mask |= ((1 << sig.length) - 1) << sig.start
    if mask >> (8 * length):
        raise ValueError(f"{name}: SecOC signals beyond the DLC")
    authentic = tuple(n.strip() for n in str(
        _attribute(message, db, SECOC_AUTHENTIC_ATTRIBUTE) or "").split(",") if n.strip())
    if (kind == "authenticator") != bool(authentic):
        raise ValueError(f"{name}: {SECOC_AUTHENTIC_ATTRIBUTE} names the messages of an "
                         "authenticator, and only of one")
    return SecOcSpec(str(kind), None if fv is None else fv.start, 0 if fv is None else fv.length,
                     mac.start, mac.length, authentic, mask)


def _field_default(signal: Any, kind: str) -> Any:
    """GenSigStartValue as the field's value, or no default (``_NO_DEFAULT``)."""
    if signal.raw_initial is None:
        return _NO_DEFAULT
    raw = int(signal.raw_initial)
    if kind == "bool":
        return bool(raw)
    if kind == "choice":
        return {int(k): str(v) for k, v in signal.choices.items()}[raw]
    if kind == "count":
        return raw
    return raw * float(signal.scale) + float(signal.offset)


_NO_DEFAULT = object()


class DbcLayout(NamedTuple):
    """The message specs and frame classes of one DBC file."""

    db: Any  # the cantools database
    messages: dict[str, MessageSpec]
    message_classes: tuple[str, ...]  # HilMessageClass values, then "other"
    freshness_bits: int = 64  # HilSecOcFreshnessBits: the full freshness value [bits]


@cache
def load_layout(dbc_path: Path) -> DbcLayout:
    """Load a DBC (strict) and derive every message's layout; cached per path,
    so every codec of one file shares the same frame classes."""
    if not dbc_path.is_file():
        raise FileNotFoundError(f"CAN matrix not found: {dbc_path}")
    db = cantools.database.load_file(str(dbc_path), strict=True)
    if not isinstance(db, cantools.database.can.Database) or db.dbc is None:
        raise ValueError(f"{dbc_path.name}: not a DBC CAN matrix")
    class_definition = db.dbc.attribute_definitions.get(MESSAGE_CLASS_ATTRIBUTE)
    if class_definition is None or not class_definition.choices:
        raise ValueError(f"{dbc_path.name}: no {MESSAGE_CLASS_ATTRIBUTE} ENUM attribute defined")
    messages: dict[str, MessageSpec] = {}
    for message in db.messages:
        name = message.name
        if message.is_extended_frame or message.is_fd:
            raise ValueError(f"{name}: only classical standard-ID frames are supported")
        specs = {sig.name: _signal_spec(sig) for sig in message.signals}
        e2e = _e2e_spec(name, specs, message.length)
        secoc = _secoc_spec(name, message, db, specs, message.length, e2e)
        payload = []
        for signal in message.signals:
            if signal.name in _CODEC_SIGNALS:
                continue
            field = _attribute(signal, db, FIELD_ATTRIBUTE)
            if not field or not str(field).isidentifier() or field == "counter":
                raise ValueError(f"{name}.{signal.name}: needs a {FIELD_ATTRIBUTE} attribute "
                                 f"that is a Python identifier other than 'counter'")
            kind = _attribute(signal, db, KIND_ATTRIBUTE) or "float"
            if kind not in KINDS:
                raise ValueError(f"{name}.{signal.name}: {KIND_ATTRIBUTE} {kind!r} not in {KINDS}")
            spec = specs[signal.name]
            if (kind == "choice") != bool(spec.choices):
                raise ValueError(f"{name}.{signal.name}: kind 'choice' if and only if a VAL_ table")
            if kind == "bool" and (spec.length, spec.is_signed) != (1, False):
                raise ValueError(f"{name}.{signal.name}: a bool must be one unsigned bit")
            payload.append((str(field), spec, kind, _field_default(signal, kind)))
        # a field with a default may not precede one without (NamedTuple rule)
        payload.sort(key=lambda item: item[3] is not _NO_DEFAULT)
        defaults = [d for *_, d in payload if d is not _NO_DEFAULT] + [0]
        doc = f"{name} (0x{message.frame_id:03X}): " + ", ".join(
            f"{f} [{spec.unit or kind}]" for f, spec, kind, _ in payload) + ", counter"
        annotations = {f: KIND_TYPES[kind] for f, _, kind, _ in payload}
        annotations["counter"] = int
        field_defaults = {f: d for f, _, _, d in payload if d is not _NO_DEFAULT}
        field_defaults["counter"] = 0
        cls = _generated_class(dbc_path, name, annotations, field_defaults, doc) \
            or _frame_class(name, list(annotations), defaults, doc)
        fields = tuple((f, spec, kind) for f, spec, kind, _ in payload)
        message_class = _attribute(message, db, MESSAGE_CLASS_ATTRIBUTE)
        cycle_ms = message.cycle_time
        messages[name] = MessageSpec(name, message.frame_id, message.length, str(message_class),
                                     cycle_ms / 1000.0 if cycle_ms else None, cls, fields, e2e,
                                     _make_decoder(cls, fields, e2e.counter_shift), secoc)
    for message_spec in messages.values():
        if message_spec.secoc is not None:
            unknown = [n for n in message_spec.secoc.authentic if n not in messages]
            if unknown:
                raise ValueError(f"{message_spec.name}: {SECOC_AUTHENTIC_ATTRIBUTE} names "
                                 f"unknown messages {unknown}")
    classes = (*tuple(str(c) for c in class_definition.choices), OTHER_CLASS)
    bits = db.dbc.attributes.get(FRESHNESS_BITS_ATTRIBUTE)
    freshness_bits = int(bits.value) if bits is not None else 64
    if not 8 <= freshness_bits <= 64:
        raise ValueError(f"{FRESHNESS_BITS_ATTRIBUTE} must be 8..64, got {freshness_bits}")
    return DbcLayout(db, messages, classes, freshness_bits)


def _frame_class(name: str, fields: list[str], defaults: list[Any], doc: str) -> type:
    """The NamedTuple class of one message, built from the DBC at load time."""
    # mypy: namedtuple() with a computed name and fields is not a class it can follow
    cls = namedtuple(name, fields, defaults=defaults)  # type: ignore[misc]
    cls.__doc__ = doc
    return cls


def _generated_class(dbc_path: Path, name: str, annotations: dict[str, type],
                     field_defaults: dict[str, Any], doc: str) -> type | None:
    """The class of :mod:`hil.common.frames` for one message of the project's
    DBC if it matches what the DBC says field for field (names and order,
    types, defaults and their types, docstring); None otherwise (another DBC,
    or frames.py stale: the codec then builds the class from the DBC)."""
    if dbc_path.resolve() != DEFAULT_DBC_PATH.resolve():
        return None
    cls = getattr(generated_frames, name, None)
    if not isinstance(cls, type) or not issubclass(cls, tuple):
        return None
    defaults = getattr(cls, "_field_defaults", None)
    if (getattr(cls, "__annotations__", None) != annotations or cls.__doc__ != doc
            or defaults is None or list(defaults.items()) != list(field_defaults.items())
            or [type(v) for v in defaults.values()] != [type(v) for v in field_defaults.values()]):
        return None
    return cls


def _make_decoder(cls: type, fields: tuple[tuple[str, SignalSpec, str], ...],
                  counter_shift: int) -> Callable[[int, str], DecodedFrame]:
    plan = tuple((sig.start, (1 << sig.length) - 1,
                  (1 << (sig.length - 1)) if sig.is_signed else 0, 1 << sig.length,
                  sig.raw_min, sig.raw_max, sig.scale, sig.offset, kind, sig.choices or {},
                  field) for field, sig, kind in fields)

    def decode_word(word: int, name: str) -> DecodedFrame:
        values: list[Any] = []
        for start, mask, sign_bit, span, raw_min, raw_max, scale, offset, kind, choices, \
                field in plan:
            raw = (word >> start) & mask
            if sign_bit and raw & sign_bit:
                raw -= span
            if raw < raw_min or raw > raw_max:
                raise FrameError("range", f"{name}.{field}: raw {raw} outside "
                                 f"[{raw_min}, {raw_max}]")
            if kind == "float" or kind == "angle":
                values.append(raw * scale + offset)
            elif kind == "bool":
                values.append(bool(raw))
            elif kind == "choice":
                value = choices.get(raw)
                if value is None:
                    raise FrameError("range", f"{name}.{field}: raw {raw} is no defined value")
                values.append(value)
            else:
                values.append(raw)
        values.append((word >> counter_shift) & 0x0F)
        return cls(*values)

    return decode_word


class Codec:
    """Encode/decode the NamedTuple frames of the DBC, strictly (see module doc)."""

    def __init__(self, dbc_path: str | Path = DEFAULT_DBC_PATH) -> None:
        self.dbc_path = Path(dbc_path).resolve()
        layout = load_layout(self.dbc_path)
        self.db = layout.db
        self._by_name = layout.messages
        self._by_id = {spec.frame_id: spec for spec in layout.messages.values()}
        self._by_class = {spec.cls: spec for spec in layout.messages.values()}
        self.message_classes: tuple[str, ...] = layout.message_classes
        self.freshness_bits: int = layout.freshness_bits  # the full SecOC freshness value
        #: the frame classes by message name: ``codec.frames.TractionCommand(...)``
        self.frames = SimpleNamespace(**{name: spec.cls for name, spec in layout.messages.items()})

    # --- lookups ---------------------------------------------------------------------------

    @property
    def message_names(self) -> tuple[str, ...]:
        return tuple(self._by_name)

    def spec(self, name: str) -> MessageSpec:
        """Everything derived from the DBC about one message."""
        return self._spec(name)

    def frame_id(self, name: str) -> int:
        return self._spec(name).frame_id

    def name_of(self, arbitration_id: int) -> str | None:
        spec = self._by_id.get(arbitration_id)
        return spec.name if spec else None

    def name_of_frame(self, frame: Frame) -> str:
        """The message name of a frame tuple of this codec."""
        spec = self._by_class.get(type(frame))
        if spec is None:
            raise TypeError(f"{type(frame).__name__} is not a frame of {self.dbc_path.name}")
        return spec.name

    def length(self, name: str) -> int:
        """DLC of the message [bytes]."""
        return self._spec(name).length

    def cycle_time_s(self, name: str) -> float | None:
        """GenMsgCycleTime of the message [s], None for event-sent frames."""
        return self._spec(name).cycle_s

    def send_type(self, name: str) -> str:
        """GenMsgSendType of the message ("Cyclic" or "Event")."""
        return str(self.db.get_message_by_name(self._spec(name).name).send_type)

    def message_class(self, arbitration_id: int) -> str:
        """Message class of a CAN ID (HilMessageClass; "other" if not in the DBC)."""
        spec = self._by_id.get(arbitration_id)
        return spec.message_class if spec is not None else OTHER_CLASS

    def messages_of_class(self, message_class: str) -> tuple[str, ...]:
        """Names of the messages of one class, in DBC order."""
        return tuple(n for n, spec in self._by_name.items() if spec.message_class == message_class)

    def secoc_spec(self, name: str) -> SecOcSpec | None:
        """The SecOC positions of a message (None: not a SecOC PDU)."""
        return self._spec(name).secoc

    def secoc_messages(self, kind: str) -> tuple[str, ...]:
        """Names of the messages of one SecOC kind (secured, authenticator, ...)."""
        return tuple(n for n, spec in self._by_name.items()
                     if spec.secoc is not None and spec.secoc.kind == kind)

    def mac_payload(self, arbitration_id: int, data: bytes | bytearray) -> bytes:
        """The payload as the MAC sees it: the CRC byte and, for a SecOC PDU,
        its freshness and MAC bits set to 0."""
        spec = self._by_id[arbitration_id]
        mask = spec.secoc.zero_mask if spec.secoc is not None else 0xFF << (8 * spec.e2e.crc_byte)
        word = int.from_bytes(data, "little") & ~mask
        return word.to_bytes(len(data), "little")

    def secoc_fields(self, arbitration_id: int, data: bytes | bytearray) -> tuple[int, int]:
        """(truncated freshness, truncated MAC) as a frame carries them."""
        secoc = self._secoc_of(self._by_id[arbitration_id])
        word = int.from_bytes(data, "little")
        fv = 0 if secoc.freshness_start is None else \
            (word >> secoc.freshness_start) & ((1 << secoc.freshness_bits) - 1)
        return fv, (word >> secoc.mac_start) & ((1 << secoc.mac_bits) - 1)

    def seal(self, msg: can.Message, freshness: int, mac: int) -> can.Message:
        """Write the truncated freshness and MAC into ``msg`` (in place), then its CRC."""
        spec = self._by_id[msg.arbitration_id]
        secoc = self._secoc_of(spec)
        word = int.from_bytes(msg.data, "little") & ~secoc.zero_mask
        if secoc.freshness_start is not None:
            word |= (freshness & ((1 << secoc.freshness_bits) - 1)) << secoc.freshness_start
        word |= (mac & ((1 << secoc.mac_bits) - 1)) << secoc.mac_start
        data = bytearray(word.to_bytes(spec.length, "little"))
        data[spec.e2e.crc_byte] = compute_crc(spec.frame_id, data, spec.e2e.crc_byte)
        msg.data = data
        return msg

    @staticmethod
    def _secoc_of(spec: MessageSpec) -> SecOcSpec:
        if spec.secoc is None:
            raise ValueError(f"{spec.name} (0x{spec.frame_id:03X}) is not a SecOC PDU")
        return spec.secoc

    def signal_spec(self, name: str, signal: str) -> SignalSpec:
        """Scale/offset/range of one DBC signal (by DBC signal name or NamedTuple field)."""
        for field, spec, _ in self._spec(name).fields:
            if signal in (field, spec.name):
                return spec
        raise KeyError(f"{name} has no signal {signal!r}")

    def limits(self, name: str, field: str) -> tuple[float, float]:
        """DBC (min, max) of a field, in SI units."""
        spec = self.signal_spec(name, field)
        return spec.to_physical(spec.raw_min), spec.to_physical(spec.raw_max)

    def _spec(self, name: str) -> MessageSpec:
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"no message {name!r} in {self.dbc_path.name}") from None

    # --- encode ----------------------------------------------------------------------------

    def saturate(self, frame: Frame) -> Frame:
        """The frame with its physical (non-angle) fields clamped to the DBC range.

        For senders of measured values (a sensor saturates at its range); NaN and
        non-numbers are left alone so that :meth:`encode` still refuses them.
        Commands should be saturated by the controller's own configured limits.
        """
        spec = self._by_class.get(type(frame))
        if spec is None:
            raise TypeError(f"cannot saturate {type(frame).__name__}: not a frame of the DBC")
        changes = {}
        for field, sig, kind in spec.fields:
            value = getattr(frame, field)
            if kind == "float" and isinstance(value, (int, float)) and not isinstance(value, bool):
                if value < sig.minimum:
                    changes[field] = sig.minimum
                elif value > sig.maximum:
                    changes[field] = sig.maximum
        return frame._replace(**changes) if changes else frame

    def encode_data(self, frame: Frame) -> bytes:
        """The payload bytes (CRC and counter filled) of a NamedTuple frame."""
        spec = self._by_class.get(type(frame))
        if spec is None:
            raise TypeError(f"cannot encode {type(frame).__name__}: not a frame of the DBC")
        counter = frame.counter
        if isinstance(counter, bool) or not isinstance(counter, int) or not 0 <= counter <= 15:
            raise FrameError("range", f"{spec.name}: counter {counter!r} is not an int in 0..15",
                             spec.frame_id)
        word = counter << spec.e2e.counter_shift
        for field, sig, kind in spec.fields:
            value = getattr(frame, field)
            if kind == "angle" and isinstance(value, (int, float)) and math.isfinite(value):
                value = wrap_angle(value)
            if kind in ("float", "angle"):
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise FrameError("range", f"{spec.name}.{field}={value!r} is not a number",
                                     spec.frame_id)
                if not math.isfinite(value):
                    raise FrameError("nan", f"{spec.name}.{field}={value!r}", spec.frame_id)
                if not sig.minimum <= value <= sig.maximum:
                    raise FrameError("range", f"{spec.name}.{field}={value!r} outside "
                                     f"[{sig.minimum}, {sig.maximum}] {sig.unit}", spec.frame_id)
                raw = sig.to_raw(value)
                raw = min(max(raw, sig.raw_min), sig.raw_max)  # value is in range: grid edge only
            elif kind == "bool":
                raw = 1 if value else 0
            elif kind == "choice":
                choice_raw = sig.choice_raw or {}
                choice = choice_raw.get(value) if isinstance(value, str) else None
                if choice is None:
                    raise FrameError("range", f"{spec.name}.{field}={value!r} not one of "
                                     f"{sorted(choice_raw)}", spec.frame_id)
                raw = choice
            else:  # count
                if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                    raise FrameError("range", f"{spec.name}.{field}={value!r} is not a "
                                     "non-negative int", spec.frame_id)
                raw = min(value, sig.raw_max)  # saturating counter
            word |= (raw & ((1 << sig.length) - 1)) << sig.start
        data = bytearray(word.to_bytes(spec.length, "little"))
        crc_byte = spec.e2e.crc_byte
        data[crc_byte] = compute_crc(spec.frame_id, data, crc_byte)
        return bytes(data)

    def encode(self, frame: Frame, timestamp: float = 0.0) -> can.Message:
        """A classical, standard-ID ``can.Message`` for a NamedTuple frame."""
        data = self.encode_data(frame)  # refuses a frame of no message of this DBC
        spec = self._by_class[type(frame)]
        return can.Message(timestamp=timestamp, arbitration_id=spec.frame_id,
                           is_extended_id=False, data=data, dlc=spec.length)

    # --- decode ----------------------------------------------------------------------------

    def decode(self, msg: can.Message) -> DecodedFrame:
        """Check and decode one received frame; raises :class:`FrameError`."""
        arbitration_id = msg.arbitration_id
        if msg.is_error_frame:
            raise FrameError("error_frame", "CAN error frame", arbitration_id)
        if msg.is_remote_frame:
            raise FrameError("remote", f"remote frame 0x{arbitration_id:X}", arbitration_id)
        if msg.is_fd:
            raise FrameError("fd", f"CAN FD frame 0x{arbitration_id:X}", arbitration_id)
        if msg.is_extended_id:
            raise FrameError("extended", f"extended-ID frame 0x{arbitration_id:X}",
                             arbitration_id)
        spec = self._by_id.get(arbitration_id)
        if spec is None:
            raise FrameError("unknown_id", f"0x{arbitration_id:03X} is not in the CAN matrix",
                             arbitration_id)
        data = msg.data
        if len(data) != spec.length or msg.dlc != spec.length:
            raise FrameError("dlc", f"{spec.name}: DLC {msg.dlc} / {len(data)} data bytes, "
                             f"expected {spec.length}", arbitration_id)
        crc_byte = spec.e2e.crc_byte
        expected = compute_crc(arbitration_id, data, crc_byte)
        if data[crc_byte] != expected:
            raise FrameError("crc", f"{spec.name}: CRC 0x{data[crc_byte]:02X} != "
                             f"0x{expected:02X}", arbitration_id)
        try:
            return spec.decoder(int.from_bytes(data, "little"), spec.name)
        except FrameError as exc:
            exc.arbitration_id = arbitration_id
            raise


# The frame classes of the project's own DBC, importable by name
# (``from hil.common.codec import TractionCommand``): the typed classes of
# hil/common/frames.py, generated from the DBC (re-exported by the star import
# above); the layout below uses exactly those classes unless frames.py is stale.
_DEFAULT_LAYOUT = load_layout(DEFAULT_DBC_PATH)
FRAME_NAMES = tuple(_DEFAULT_LAYOUT.messages)
_STALE_FRAMES = [name for name, spec in _DEFAULT_LAYOUT.messages.items()
                 if getattr(generated_frames, name, None) is not spec.cls]
if _STALE_FRAMES:
    warnings.warn(f"hil/common/frames.py is stale against {DEFAULT_DBC_PATH.name} for "
                  f"{', '.join(_STALE_FRAMES)} (the codec uses classes built from the DBC; "
                  "those imported by name are refused): run scripts/gen_frames.py",
                  stacklevel=1)


def _choices(message: str, field: str) -> tuple[str, ...]:
    for name, spec, _ in _DEFAULT_LAYOUT.messages[message].fields:
        if name == field:
            choices = spec.choices or {}
            return tuple(choices[raw] for raw in sorted(choices))
    raise KeyError(field)


HEARTBEAT_MODES = _choices("ControllerHeartbeat", "mode")  # idle, running, stopping, fault
TRIGGER_MODES = _choices("ControllerHeartbeat", "trigger_mode")  # event, periodic


def _cycle_of_class(message_class: str) -> float:
    """The GenMsgCycleTime [s] that every message of a cyclic class shares."""
    cycles = {spec.cycle_s for spec in _DEFAULT_LAYOUT.messages.values()
              if spec.message_class == message_class}
    cycle = next(iter(cycles)) if len(cycles) == 1 else None
    if cycle is None:
        raise ValueError(f"{DEFAULT_DBC_PATH.name}: the {message_class} messages have no one "
                         f"cycle time ({sorted(cycles, key=str)})")
    return cycle


# cycle times of the project's DBC: the defaults of the nodes' configurations
STATE_PERIOD_S = _cycle_of_class("state")  # PlantPose, PlantMotion: the state sample [s]
STATUS_PERIOD_S = _cycle_of_class("status")  # PlantStatus [s]
HEARTBEAT_PERIOD_S = _cycle_of_class("heartbeat")  # ControllerHeartbeat (configurable) [s]


def lsb_of(message: str, signal: str) -> float:
    """One LSB (the DBC scale) of a signal of the project's DBC, by DBC signal
    name or frame field (``Codec.signal_spec`` for any other matrix)."""
    for field, spec, _ in _DEFAULT_LAYOUT.messages[message].fields:
        if signal in (field, spec.name):
            return spec.scale
    raise KeyError(f"{message} has no signal {signal!r}")
