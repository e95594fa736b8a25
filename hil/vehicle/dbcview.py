"""Decode and check single frames with opendbc's own DBC tables.

opendbc's ``CANParser`` keeps per-message state (counters, timeouts) and is
what the car port uses; the emulated ECUs and the clamp counter need to look
at one frame at a time: its physical values, whether its checksum is the one
opendbc computes for it, and its counter. Both use the very same signal
definitions and checksum functions (``opendbc.can.dbc``), nothing is
re-implemented here. Pure: no can, clock or opendbc state.
"""
from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from opendbc.can.dbc import DBC, Signal, SignalType
from opendbc.can.parser import get_raw_value


def _physical(data: bytes, sig: Signal) -> float:
    raw = get_raw_value(data, sig)
    if sig.is_signed and (raw >> (sig.size - 1)) & 1:
        raw -= 1 << sig.size
    return raw * sig.factor + sig.offset


@dataclass(frozen=True)
class FrameView:
    """One DBC message: ``decode`` to physical values, ``checksum_ok``,
    ``counter``. ``counter_signal`` names the counter where the DBC's
    checksum scheme does not type it (Ford's ``*_No_Cnt``)."""

    dbc_name: str
    name: str
    address: int
    size: int  # DLC [bytes]
    signals: tuple[Signal, ...]
    checksum: Signal | None
    counter_sig: Signal | None

    @classmethod
    def of(cls, dbc_name: str, name_or_address: str | int,
           counter_signal: str | None = None) -> FrameView:
        db = DBC(dbc_name)
        msg = (db.addr_to_msg.get(name_or_address) if isinstance(name_or_address, int)
               else db.name_to_msg.get(name_or_address))
        if msg is None:
            raise KeyError(f"{name_or_address!r} is not a message of DBC {dbc_name}")
        sigs = tuple(msg.sigs.values())
        checksum = next((s for s in sigs if s.calc_checksum is not None), None)
        if counter_signal is not None:
            counter = msg.sigs[counter_signal]
        else:
            counter = next((s for s in sigs if s.type == SignalType.COUNTER), None)
        return cls(dbc_name, msg.name, msg.address, msg.size, sigs, checksum, counter)

    def decode(self, data: bytes) -> dict[str, float]:
        return {sig.name: _physical(data, sig) for sig in self.signals}

    def signal(self, name: str) -> Signal:
        for sig in self.signals:
            if sig.name == name:
                return sig
        raise KeyError(f"{name!r} is not a signal of {self.name}")

    def value(self, data: bytes, signal: str) -> float:
        return _physical(data, self.signal(signal))

    def checksum_ok(self, data: bytes) -> bool | None:
        """True/False when opendbc knows this message's checksum, else None."""
        if self.checksum is None:
            return None
        expected = self.checksum.calc_checksum(self.address, self.checksum, bytearray(data))
        return get_raw_value(data, self.checksum) == expected

    def counter(self, data: bytes) -> int | None:
        return None if self.counter_sig is None else get_raw_value(data, self.counter_sig)

    @property
    def counter_modulo(self) -> int:
        return 0 if self.counter_sig is None else 1 << self.counter_sig.size

    def lsb(self, signal: str) -> float:
        return self.signal(signal).factor


class CounterCheck:
    """An alive counter must be the previous one + 1 (mod 2^size). The first
    frame sets the reference. ``check`` returns True when in sequence."""

    def __init__(self, modulo: int) -> None:
        self.modulo = modulo
        self.last: int | None = None

    def check(self, counter: int) -> bool:
        ok = self.last is None or counter == (self.last + 1) % self.modulo
        self.last = counter
        return ok

    def reset(self) -> None:
        self.last = None


def signal_range(sig: Signal) -> tuple[float, float]:
    """The physical values a signal can carry (its raw range through factor
    and offset); the packer wraps anything beyond, a sensor saturates."""
    if sig.is_signed:
        raw_lo, raw_hi = -(1 << (sig.size - 1)), (1 << (sig.size - 1)) - 1
    else:
        raw_lo, raw_hi = 0, (1 << sig.size) - 1
    lo, hi = raw_lo * sig.factor + sig.offset, raw_hi * sig.factor + sig.offset
    return (lo, hi) if lo <= hi else (hi, lo)


def saturate(dbc_name: str, message: str, values: dict[str, float]) -> dict[str, float]:
    """``values`` with every signal clipped to what its bits can carry."""
    sigs = DBC(dbc_name).name_to_msg[message].sigs
    out = {}
    for name, value in values.items():
        lo, hi = signal_range(sigs[name])
        out[name] = min(max(value, lo), hi)
    return out


def views(dbc_name: str, names: Iterable[str | int]) -> dict[int, FrameView]:
    """FrameViews by address."""
    out = {}
    for name in names:
        view = FrameView.of(dbc_name, name)
        out[view.address] = view
    return out


def message_names(dbc_names: Iterable[str]) -> dict[int, str]:
    """Address -> message name over opendbc's DBCs ``dbc_names`` (the first wins)."""
    names: dict[int, str] = {}
    for dbc_name in dbc_names:
        for address, msg in DBC(dbc_name).addr_to_msg.items():
            names.setdefault(address, msg.name)
    return names
