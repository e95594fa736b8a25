"""Any DBC for a bus log in Foxglove: the car's opendbc DBC, a user's .dbc file.

    hil export runs/car/car_bus.log --mcap car.mcap --dbc tesla_model3_party
    hil export bus.asc --mcap bus.mcap --dbc ./my_car.dbc

:func:`resolve_dbc` reads ``--dbc NAME_OR_PATH``:

* a file that exists: that DBC file;
* the project's CAN matrix (``hil_vehicle``, ``hil_vehicle.dbc``): ``None``,
  the caller uses :class:`hil.common.codec.Codec` and the live bridge's
  topics (E2E counters, state pairing, bus load by message class);
* an opendbc DBC name (``tesla_model3_party``, the ``*_generated`` ones):
  the DBC opendbc ships inside its package (the car extra).

Tables: cantools (signal units, value tables, multiplexing); a DBC cantools
refuses (31 of the 94 DBCs opendbc 0.3.1 ships: unused value tables, comments or
numbers it does not parse) is read with opendbc's own parser, the one the
car ports use (no units). Both compute ``raw * factor + offset``, so the
values are the same either way. ``tests/integration/test_mcap_chain_export.py``
compares the decoded signals with opendbc's parser frame by frame.
"""
from __future__ import annotations

import functools
import logging
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.common.errors import InputError
from hil.common.resources import DBC_NAME

logger = logging.getLogger(__name__)

PROJECT_DBC_NAMES = (DBC_NAME, DBC_NAME.removesuffix(".dbc"))
_SCHEMA_DRAFT = "https://json-schema.org/draft/2020-12/schema"


class DbcError(InputError):
    """A ``--dbc`` that names no readable DBC (clear one-line message)."""


class Undecodable(Exception):
    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason
        self.message = message


@dataclass(frozen=True)
class SignalInfo:
    name: str
    unit: str
    choices: tuple[tuple[int, str], ...]
    comment: str


@dataclass(frozen=True)
class MessageInfo:
    name: str
    frame_id: int
    is_extended: bool
    length: int  # [bytes]
    signals: tuple[SignalInfo, ...]


def opendbc_names() -> list[str]:
    """The DBC names opendbc ships (files and generated ones); [] without opendbc."""
    try:
        from opendbc import DBC_PATH, get_generated_dbcs
    except ImportError:
        return []
    files = [p.stem for p in Path(DBC_PATH).glob("*.dbc")]
    return sorted({*files, *get_generated_dbcs()})


def _opendbc_text(name: str) -> str | None:
    try:
        from opendbc import DBC_PATH, get_generated_dbcs
    except ImportError:
        return None
    path = Path(DBC_PATH) / f"{name}.dbc"
    if path.is_file():
        return path.read_text(encoding="utf-8", errors="replace")
    return get_generated_dbcs().get(name)


def resolve_dbc(spec: str | Path | None) -> ForeignDbc | None:
    """The DBC ``--dbc`` names: None for the project's CAN matrix (and for no
    ``--dbc``), else a :class:`ForeignDbc`. Raises :class:`DbcError`."""
    if spec is None:
        return None
    text = str(spec)
    if text in PROJECT_DBC_NAMES:
        return None
    path = Path(text).expanduser()
    if path.is_file():
        try:
            content = path.read_text(encoding="utf-8", errors="replace")
        except OSError as exc:
            raise DbcError(f"--dbc {text}: {exc.strerror or exc}") from None
        return ForeignDbc.parse(path.stem, content, origin=str(path), source=str(path))
    if path.suffix == ".dbc" or "/" in text:
        raise DbcError(f"--dbc {text}: no such file")
    opendbc_content = _opendbc_text(text)
    if opendbc_content is None:
        try:
            import opendbc  # noqa: F401
        except ImportError:
            raise DbcError(f"--dbc {text}: not a file, not the project's {DBC_NAME}; opendbc "
                           "DBC names need the car extra (pip install 'hil-can-stack[car]')"
                           ) from None
        names = opendbc_names()
        close = [n for n in names if text.lower() in n.lower()][:5]
        hint = f" (did you mean {', '.join(close)}?)" if close else f" ({len(names)} shipped)"
        raise DbcError(f"--dbc {text}: not a file, not the project's {DBC_NAME}, not an "
                       f"opendbc DBC{hint}")
    return ForeignDbc.parse(text, opendbc_content, origin=f"opendbc:{text}", source=text)


class ForeignDbc:
    """One DBC's tables: ``decode(msg) -> (message name, {signal: value})``."""

    def __init__(self, label: str, origin: str, messages: dict[tuple[int, bool], MessageInfo],
                 decoders: dict[tuple[int, bool], Any], parser: str) -> None:
        self.label = label  # the DBC's name (opendbc name or file stem)
        self.origin = origin  # where it came from (a path, opendbc:NAME)
        self.parser = parser  # "cantools" | "opendbc"
        self.messages = messages
        self._decoders = decoders
        self._by_name = {info.name: info for info in messages.values()}

    @classmethod
    def parse(cls, label: str, content: str, origin: str, source: str) -> ForeignDbc:
        """``content``: the DBC's text; ``source``: what opendbc's parser opens
        (an opendbc DBC name or a path) when cantools refuses the text."""
        try:
            return cls._cantools(label, content, origin)
        except Exception as first:  # noqa: BLE001 - cantools' errors have no common base
            reason = str(first).splitlines()[0][:120] if str(first) else type(first).__name__
        try:
            dbc = cls._opendbc(label, source, origin)
        except ImportError:
            raise DbcError(f"--dbc {origin}: cantools cannot read it ({reason})") from None
        except Exception as exc:  # noqa: BLE001
            raise DbcError(f"--dbc {origin}: neither cantools ({reason}) nor opendbc "
                           f"({exc}) can read it") from None
        logger.info("DBC %s: read with opendbc's parser (cantools: %s)", origin, reason)
        return dbc

    @classmethod
    def _cantools(cls, label: str, content: str, origin: str) -> ForeignDbc:
        import cantools

        db = cantools.database.load_string(content, database_format="dbc", strict=False)
        if not isinstance(db, cantools.database.can.Database):
            raise DbcError(f"{label}: not a DBC CAN matrix")
        messages, decoders = {}, {}
        for message in db.messages:
            key = (message.frame_id, bool(message.is_extended_frame))
            signals = tuple(SignalInfo(
                s.name, s.unit or "",
                tuple(sorted((int(k), str(v)) for k, v in (s.choices or {}).items())),
                s.comment if isinstance(s.comment, str) else "") for s in message.signals)
            messages[key] = MessageInfo(message.name, message.frame_id,
                                        bool(message.is_extended_frame), message.length,
                                        signals)
            decoders[key] = functools.partial(_cantools_decode, message)
        if not messages:
            raise ValueError("no messages")
        return cls(label, origin, messages, decoders, "cantools")

    @classmethod
    def _opendbc(cls, label: str, source: str, origin: str) -> ForeignDbc:
        from opendbc.can.dbc import DBC

        db = DBC(source)  # a name (a file of opendbc's, or generated) or a path
        choices: dict[tuple[int, str], tuple[tuple[int, str], ...]] = {}
        for val in db.vals:
            words = val.def_val.split()
            pairs = []
            for number, name in zip(words[::2], words[1::2]):
                try:
                    pairs.append((int(number), name))
                except ValueError:
                    continue
            choices[(val.address, val.name)] = tuple(sorted(pairs))
        messages, decoders = {}, {}
        for address, msg in db.msgs.items():
            extended = bool(address & 0x80000000)  # a DBC writes an extended ID with bit 31
            key = (address & 0x1FFFFFFF, extended)
            signals = tuple(SignalInfo(s.name, "", choices.get((address, s.name), ()), "")
                            for s in msg.sigs.values())
            messages[key] = MessageInfo(msg.name, key[0], extended, msg.size, signals)
            decoders[key] = functools.partial(_opendbc_decode, msg)
        if not messages:
            raise ValueError("no messages")
        return cls(label, origin, messages, decoders, "opendbc")

    def by_name(self, name: str) -> MessageInfo | None:
        """The message called ``name`` (None if the DBC has none)."""
        return self._by_name.get(name)

    def message(self, msg: Any) -> MessageInfo | None:
        return self.messages.get((int(msg.arbitration_id), bool(msg.is_extended_id)))

    def decode(self, msg: Any) -> tuple[MessageInfo, dict[str, Any]]:
        """The frame's message and signal values; raises :class:`Undecodable`."""
        if msg.is_error_frame:
            raise Undecodable("error_frame", "an error frame")
        if msg.is_remote_frame:
            raise Undecodable("remote_frame", "a remote frame")
        key = (int(msg.arbitration_id), bool(msg.is_extended_id))
        info = self.messages.get(key)
        if info is None:
            raise Undecodable("unknown_id", f"0x{key[0]:X} is not in {self.label}")
        data = bytes(msg.data or b"")
        if len(data) < info.length:
            raise Undecodable("length", f"{info.name}: {len(data)} bytes, the DBC says "
                                        f"{info.length}")
        try:
            return info, self._decoders[key](data)
        except Exception as exc:  # noqa: BLE001 - a table that cannot decode these bytes
            raise Undecodable("decoder", f"{info.name}: {type(exc).__name__}: {exc}") from None

    @functools.cache  # noqa: B019 - one instance per export
    def schema(self, name: str) -> dict[str, Any]:
        """The JSON Schema of the channel of message ``name``."""
        info = next(m for m in self.messages.values() if m.name == name)
        properties: dict[str, Any] = {
            "bus_time_s": {"type": "number", "description": "the frame's receive timestamp [s]"}}
        for signal in info.signals:
            parts = [signal.comment] if signal.comment else []
            if signal.unit:
                parts.append(f"[{signal.unit}]")
            if signal.choices:
                parts.append("values: " + ", ".join(f"{k}={v}" for k, v in signal.choices))
            properties[signal.name] = {"type": "number",
                                       "description": " ".join(parts) or f"signal {signal.name}"}
        width = 8 if info.is_extended else 3
        return {"$schema": _SCHEMA_DRAFT, "title": f"dbc.{self.label}.{info.name}",
                "description": f"DBC message {info.name} (0x{info.frame_id:0{width}X}, "
                               f"{info.length} bytes) of {self.origin}, physical values "
                               f"(raw * factor + offset; value tables as numbers)",
                "type": "object", "properties": properties, "required": ["bus_time_s"],
                "additionalProperties": False}


def _cantools_decode(message: Any, data: bytes) -> dict[str, Any]:
    return dict(message.decode(data, decode_choices=False, scaling=True))


def _opendbc_decode(msg: Any, data: bytes) -> dict[str, Any]:
    from hil.vehicle.dbcview import _physical

    return {sig.name: _physical(data, sig) for sig in msg.sigs.values()}


_TOPIC_CHUNK = re.compile(r"[^A-Za-z0-9_.\-]")


def bus_topic(log: Path) -> str:
    """The channel group of a log decoded with a foreign DBC: its file stem
    (``car_bus.log`` -> ``car_bus``), made a plain key chunk."""
    return _TOPIC_CHUNK.sub("_", log.name.split(".")[0]) or "bus"


#: per DBC message, at most this many live samples a second (``hil run --car-bus-hz``)
DEFAULT_LIVE_RATE_HZ = 20.0


class BusSampler:
    """A car bus's frames as live telemetry (``<group>/<Message>``), decoded with
    ``table`` the way ``hil export`` decodes its log (:meth:`ForeignDbc.decode`,
    the same payload: ``bus_time_s`` and the signals).

    Rate bound: the bus clock is cut into windows of ``1 / rate_hz`` (whole
    microseconds, on the timestamp rounded to the microsecond: a candump log's
    6 decimals give the same windows as the live float) and the first frame of
    each message in each window is published, the rest skipped before decoding (a
    Tesla's car bus: 11 messages at 2-100 Hz, 515 frames/s,
    become at most ~190 samples/s at 20 Hz). ``rate_hz = 0``: every frame.
    Pure: no bus, no clock (time is the frame's timestamp)."""

    def __init__(self, table: ForeignDbc, group: str, rate_hz: float = DEFAULT_LIVE_RATE_HZ
                 ) -> None:
        if not (rate_hz >= 0 and rate_hz < float("inf")):
            raise ValueError(f"car-bus rate {rate_hz!r} Hz must be >= 0 and finite")
        self.table = table
        self.group = group
        self.period_us = max(1, round(1e6 / rate_hz)) if rate_hz > 0 else 0
        self._window: dict[tuple[int, bool], int] = {}  # message -> window last published
        self.published = 0
        self.skipped = 0  # frames of a message already published in their window
        self.undecodable_by_reason: dict[str, int] = {}

    def sample(self, msg: Any) -> tuple[str, dict[str, Any]] | None:
        """``(topic, payload)`` of one frame, or None (not in the DBC, skipped by
        the rate bound, undecodable: counted)."""
        key = (int(msg.arbitration_id), bool(msg.is_extended_id))
        t = float(msg.timestamp)
        window = round(t * 1e6) // self.period_us if self.period_us else None
        if window is not None and self._window.get(key) == window:
            self.skipped += 1
            return None
        try:
            info, values = self.table.decode(msg)
        except Undecodable as exc:
            self.undecodable_by_reason[exc.reason] = \
                self.undecodable_by_reason.get(exc.reason, 0) + 1
            return None
        if window is not None:
            self._window[key] = window
        self.published += 1
        return f"{self.group}/{info.name}", {"bus_time_s": t, **values}

    def stats(self) -> dict[str, Any]:
        return {"published": self.published, "skipped": self.skipped,
                "undecodable_by_reason": dict(self.undecodable_by_reason)}
