"""Strict codec for the CAN matrix ``dbc/hil_vehicle.dbc``.

The DBC is the single source of frame IDs, DLCs, scaling, units, ranges and
cycle times: it is loaded with ``cantools.database.load_file(path,
strict=True)`` and every number below is derived from it. Frames at the
boundary are small NamedTuples (SI units, ``counter`` = 4-bit alive counter)::

    codec = Codec()
    msg = codec.encode(TractionCommand(traction_n=812.5, counter=3))  # can.Message, CRC filled
    frame = codec.decode(msg)          # NamedTuple, or raises FrameError
    codec.frame_id("TractionCommand")  # 0x0C8
    codec.cycle_time_s("PlantPose")    # 0.01 (None for event-sent frames)
    codec.channel_of(0x0C8)            # "traction"

Decoding runs for every frame at hundreds of Hz in several processes, so the
codec does not call cantools per frame: at load time it precomputes, per CAN
ID, the bit position, width, sign, scale, offset and raw range of every
signal (all signals are Intel / little-endian; checked at load) and then
decodes with one ``int.from_bytes`` and shifts. Unit tests check that this
fast path agrees bit-for-bit with cantools' own encode/decode.

Checks on decode, in this order (``FrameError.reason``): ``error_frame``,
``remote``, ``fd``, ``extended``, ``unknown_id``, ``dlc`` (exact DLC),
``crc`` (E2E CRC-8, see :mod:`hil_common.e2e`), ``range`` (raw value outside
the DBC min/max, or an undefined enumeration value). Encode raises
``nan`` (NaN/inf) and ``range`` (outside DBC min/max, unknown enumeration
string) instead of clipping; only the status counts saturate (documented in
the DBC: they are saturating counters).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Callable, NamedTuple, Union

import can
import cantools

from hil_common.e2e import AliveCounter, CounterMonitor, compute_crc  # noqa: F401 (re-export)

DEFAULT_DBC_PATH = Path(__file__).resolve().parent.parent / "dbc" / "hil_vehicle.dbc"

CRC_SIGNAL = "CRC"
COUNTER_SIGNAL = "AliveCounter"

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


# --- boundary frames (SI units; counter = 4-bit alive counter 0..15) -------------------

class TractionCommand(NamedTuple):
    traction_n: float  # T, traction (+) / braking (-) force [N]
    counter: int = 0


class SteeringCommand(NamedTuple):
    steering_rad: float  # δ, front steering angle [rad]
    counter: int = 0


class ControllerHeartbeat(NamedTuple):
    mode: str  # "idle" | "running" | "stopping" | "fault"
    armed: bool
    trigger_mode: str  # "event" | "periodic"
    counter: int = 0


class PlantPose(NamedTuple):
    x_m: float  # x [m]
    y_m: float  # y [m]
    counter: int = 0  # same value as the PlantMotion of the same sample


class PlantMotion(NamedTuple):
    psi_rad: float  # ψ [rad]; encode wraps it to [-π, π), decode returns the wrapped value
    u_mps: float  # u [m/s]
    v_mps: float  # v [m/s]
    r_radps: float  # r [rad/s]
    counter: int = 0  # same value as the PlantPose of the same sample


class PlantStatus(NamedTuple):
    safe_state: bool
    fault: str  # "none" | "heartbeat_lost" | "never_armed" | ...
    rejected_frames: int  # saturating on the wire
    overruns: int  # saturating on the wire
    counter: int = 0


Frame = Union[TractionCommand, SteeringCommand, ControllerHeartbeat, PlantPose,
              PlantMotion, PlantStatus]

# Field kinds: "float" (physical value), "angle" (float, wrapped to [-π, π) on encode),
# "bool", "choice" (str from VAL_), "count"
# (non-negative int, saturates at the DBC maximum on encode).
# message name -> (NamedTuple class, channel class, ((field, DBC signal, kind), ...))
FRAME_LAYOUT: dict[str, tuple[type, str, tuple[tuple[str, str, str], ...]]] = {
    "TractionCommand": (TractionCommand, "traction", (("traction_n", "Traction", "float"),)),
    "SteeringCommand": (SteeringCommand, "steering", (("steering_rad", "Steering", "float"),)),
    "ControllerHeartbeat": (ControllerHeartbeat, "heartbeat", (
        ("mode", "Mode", "choice"), ("armed", "Armed", "bool"),
        ("trigger_mode", "TriggerMode", "choice"))),
    "PlantPose": (PlantPose, "state", (("x_m", "PosX", "float"), ("y_m", "PosY", "float"))),
    "PlantMotion": (PlantMotion, "state", (
        ("psi_rad", "Heading", "angle"), ("u_mps", "LongVelocity", "float"),
        ("v_mps", "LatVelocity", "float"), ("r_radps", "YawRate", "float"))),
    "PlantStatus": (PlantStatus, "status", (
        ("safe_state", "SafeState", "bool"), ("fault", "Fault", "choice"),
        ("rejected_frames", "RejectedFrames", "count"), ("overruns", "Overruns", "count"))),
}
CHANNEL_CLASSES = ("traction", "steering", "heartbeat", "state", "status", "other")

MODES = ("idle", "running", "stopping", "fault")
TRIGGER_MODES = ("event", "periodic")


def wrap_angle(angle_rad: float) -> float:
    """Wrap an angle to [-π, π) (ψ on the wire)."""
    wrapped = (angle_rad + math.pi) % (2.0 * math.pi) - math.pi
    return -math.pi if wrapped >= math.pi else wrapped


def unwrap_angle(previous_rad: float, wrapped_rad: float) -> float:
    """The continuous angle nearest to ``previous_rad`` that equals ``wrapped_rad`` mod 2π."""
    return previous_rad + wrap_angle(wrapped_rad - previous_rad)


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


class _MessageSpec(NamedTuple):
    name: str
    frame_id: int
    length: int
    channel: str
    cls: type
    fields: tuple[tuple[str, SignalSpec, str], ...]
    counter_shift: int  # bit position of the alive counter (low nibble of byte 1)
    decoder: Callable[[int, str], Frame]  # (payload as little-endian int, name)


class Codec:
    """Encode/decode the NamedTuple frames of the DBC, strictly (see module doc)."""

    def __init__(self, dbc_path: str | Path = DEFAULT_DBC_PATH) -> None:
        self.dbc_path = Path(dbc_path)
        if not self.dbc_path.is_file():
            raise FileNotFoundError(f"CAN matrix not found: {self.dbc_path}")
        self.db = cantools.database.load_file(str(self.dbc_path), strict=True)
        self._by_name: dict[str, _MessageSpec] = {}
        self._by_id: dict[int, _MessageSpec] = {}
        self._by_class: dict[type, _MessageSpec] = {}
        self._channel_by_id: dict[int, str] = {}
        for name, (cls, channel, layout) in FRAME_LAYOUT.items():
            message = self.db.get_message_by_name(name)
            if message.is_extended_frame or message.is_fd:
                raise ValueError(f"{name}: only classical standard-ID frames are supported")
            specs = {s.name: _signal_spec(s) for s in message.signals}
            crc, counter = specs.get(CRC_SIGNAL), specs.get(COUNTER_SIGNAL)
            if crc is None or (crc.start, crc.length) != (0, 8):
                raise ValueError(f"{name}: CRC must be an 8-bit signal in byte 0")
            if counter is None or (counter.start, counter.length) != (8, 4):
                raise ValueError(f"{name}: AliveCounter must be the low nibble of byte 1")
            fields = tuple((field, specs[sig], kind) for field, sig, kind in layout)
            if {sig for _, sig, _ in layout} | {CRC_SIGNAL, COUNTER_SIGNAL} != set(specs):
                raise ValueError(f"{name}: DBC signals {sorted(specs)} do not match the layout")
            spec = _MessageSpec(name, message.frame_id, message.length, channel, cls, fields, 8,
                                self._make_decoder(cls, fields))
            self._by_name[name] = spec
            self._by_id[message.frame_id] = spec
            self._by_class[cls] = spec
            self._channel_by_id[message.frame_id] = channel

    # --- lookups ---------------------------------------------------------------------------

    @property
    def message_names(self) -> tuple[str, ...]:
        return tuple(self._by_name)

    def frame_id(self, name: str) -> int:
        return self._spec(name).frame_id

    def name_of(self, arbitration_id: int) -> str | None:
        spec = self._by_id.get(arbitration_id)
        return spec.name if spec else None

    def length(self, name: str) -> int:
        """DLC of the message [bytes]."""
        return self._spec(name).length

    def cycle_time_s(self, name: str) -> float | None:
        """GenMsgCycleTime of the message [s], None for event-sent frames."""
        ms = self.db.get_message_by_name(self._spec(name).name).cycle_time
        return ms / 1000.0 if ms else None

    def send_type(self, name: str) -> str:
        """GenMsgSendType of the message ("Cyclic" or "Event")."""
        return str(self.db.get_message_by_name(self._spec(name).name).send_type)

    def channel_of(self, arbitration_id: int) -> str:
        """Channel class of a CAN ID for bus-load accounting ("other" if not in the DBC)."""
        return self._channel_by_id.get(arbitration_id, "other")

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

    def _spec(self, name: str) -> _MessageSpec:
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
        word = counter << spec.counter_shift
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
                raw = sig.choice_raw.get(value) if isinstance(value, str) else None
                if raw is None:
                    raise FrameError("range", f"{spec.name}.{field}={value!r} not one of "
                                     f"{sorted(sig.choice_raw)}", spec.frame_id)
            else:  # count
                if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                    raise FrameError("range", f"{spec.name}.{field}={value!r} is not a "
                                     "non-negative int", spec.frame_id)
                raw = min(value, sig.raw_max)  # saturating counter
            word |= (raw & ((1 << sig.length) - 1)) << sig.start
        data = bytearray(word.to_bytes(spec.length, "little"))
        data[0] = compute_crc(spec.frame_id, data)
        return bytes(data)

    def encode(self, frame: Frame, timestamp: float = 0.0) -> can.Message:
        """A classical, standard-ID ``can.Message`` for a NamedTuple frame."""
        spec = self._by_class.get(type(frame))
        data = self.encode_data(frame)
        return can.Message(timestamp=timestamp, arbitration_id=spec.frame_id,
                           is_extended_id=False, data=data, dlc=spec.length)

    # --- decode ----------------------------------------------------------------------------

    @staticmethod
    def _make_decoder(cls: type, fields: tuple[tuple[str, SignalSpec, str], ...]
                      ) -> Callable[[int, str], Frame]:
        plan = tuple((sig.start, (1 << sig.length) - 1,
                      (1 << (sig.length - 1)) if sig.is_signed else 0, 1 << sig.length,
                      sig.raw_min, sig.raw_max, sig.scale, sig.offset, kind, sig.choices,
                      field) for field, sig, kind in fields)

        def decode_word(word: int, name: str) -> Frame:
            values = []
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
            values.append((word >> 8) & 0x0F)
            return cls(*values)

        return decode_word

    def decode(self, msg: can.Message) -> Frame:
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
        if data[0] != compute_crc(arbitration_id, data):
            raise FrameError("crc", f"{spec.name}: CRC 0x{data[0]:02X} != "
                             f"0x{compute_crc(arbitration_id, data):02X}", arbitration_id)
        try:
            return spec.decoder(int.from_bytes(data, "little"), spec.name)
        except FrameError as exc:
            exc.arbitration_id = arbitration_id
            raise
