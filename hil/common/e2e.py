"""AUTOSAR E2E Profile 1 style protection: CRC-8 (poly 0x1D) and a 4-bit alive counter.

Layout used by every frame of ``dbc/hil_vehicle.dbc``:

* byte 0: CRC-8, polynomial 0x1D, computed over the 16-bit data ID (low byte
  first, then high byte) followed by the payload bytes 1..DLC-1 (every byte
  but the CRC byte, including the counter byte; the codec takes the CRC and
  counter positions from the DBC, these functions default to this layout). As in Profile 1 the
  effective start value and final XOR are 0x00 (Profile 1 calls the SAE J1850
  routine with start 0xFF and XORs the result and the start with 0xFF, which
  cancels out) -- NOT the 0xFF/0xFF of plain SAE J1850.
* byte 1, low nibble: alive counter 0..15, +1 modulo 16 per transmission.
* data ID: the frame's 11-bit CAN ID ("both bytes" data ID mode).

Published test vector (unit-tested): data ID 0x123, all-zero 8-byte frame,
counter 0 -> CRC 0xCC, counter 1 -> CRC 0x91.

Pure functions over bytes, no I/O.
"""
from __future__ import annotations

from typing import Literal

CRC8_POLY = 0x1D  # x^8 + x^4 + x^3 + x^2 + 1 (SAE J1850 polynomial)
CRC8_START = 0x00  # effective start value in Profile 1
CRC8_XOR_OUT = 0x00  # effective final XOR in Profile 1
CRC_BYTE = 0  # index of the CRC byte in the payload
COUNTER_BYTE = 1  # index of the byte holding the alive counter (low nibble)
COUNTER_MASK = 0x0F
# the profile's 4-bit counter: the codec refuses a DBC whose counter signal is not
# 4 bits within one byte (hil.common.codec), so the DBC and this agree at load
COUNTER_MODULO = COUNTER_MASK + 1


def _make_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


CRC8_TABLE: tuple[int, ...] = _make_table(CRC8_POLY)  # precomputed, MSB-first


def crc8(data: bytes | bytearray | memoryview, start: int = CRC8_START,
         xor_out: int = CRC8_XOR_OUT) -> int:
    """Table-driven CRC-8 with polynomial 0x1D (no reflection)."""
    table = CRC8_TABLE
    crc = start
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ xor_out


def compute_crc(data_id: int, payload: bytes | bytearray | memoryview,
                crc_byte: int = CRC_BYTE) -> int:
    """Profile 1 style CRC of a frame: over data ID (low, high) then every
    payload byte but the CRC byte, in order."""
    if not 0 <= data_id <= 0xFFFF:
        raise ValueError(f"data ID {data_id!r} is not a 16-bit value")
    if len(payload) < 2:
        raise ValueError(f"an E2E-protected payload needs at least 2 bytes, got {len(payload)}")
    table = CRC8_TABLE
    crc = table[CRC8_START ^ (data_id & 0xFF)]
    crc = table[crc ^ (data_id >> 8)]
    for index, byte in enumerate(payload):
        if index != crc_byte:
            crc = table[crc ^ byte]
    return crc ^ CRC8_XOR_OUT


def protect(data_id: int, payload: bytearray, counter: int) -> bytearray:
    """Write ``counter`` into the low nibble of byte 1 and the CRC into byte 0 (in place)."""
    if not 0 <= counter < COUNTER_MODULO:
        raise ValueError(f"alive counter {counter!r} is outside 0..15")
    payload[COUNTER_BYTE] = (payload[COUNTER_BYTE] & 0xF0) | counter
    payload[CRC_BYTE] = compute_crc(data_id, payload)
    return payload


def crc_ok(data_id: int, payload: bytes | bytearray | memoryview) -> bool:
    """True if byte 0 holds the correct CRC for this data ID and payload."""
    return len(payload) >= 2 and payload[CRC_BYTE] == compute_crc(data_id, payload)


def counter_of(payload: bytes | bytearray | memoryview) -> int:
    """The alive counter (low nibble of byte 1)."""
    return payload[COUNTER_BYTE] & COUNTER_MASK


def next_counter(counter: int) -> int:
    """The counter value of the next transmission (+1 modulo 16)."""
    return (counter + 1) % COUNTER_MODULO


class AliveCounter:
    """Sender side: yields 0, 1, ..., 15, 0, ... (one instance per frame ID)."""

    __slots__ = ("_value",)

    def __init__(self, start: int = 0) -> None:
        if not 0 <= start < COUNTER_MODULO:
            raise ValueError(f"alive counter start {start!r} is outside 0..15")
        self._value = start

    def next(self) -> int:
        """Return the counter for this transmission and advance."""
        value = self._value
        self._value = (value + 1) % COUNTER_MODULO
        return value

    def skip(self, count: int) -> None:
        """``count`` transmissions that did not happen (the receiver sees them lost)."""
        self._value = (self._value + count) % COUNTER_MODULO

    @property
    def peek(self) -> int:
        return self._value


CounterVerdict = Literal["first", "ok", "repeated", "skipped"]


class CounterMonitor:
    """Receiver side: classifies each received alive counter, per arbitration ID.

    * ``"first"``: no counter seen yet for this ID (or after :meth:`reset`);
    * ``"ok"``: counter == previous + 1 (mod 16);
    * ``"repeated"``: counter == previous (stale / stuck sender);
    * ``"skipped"``: any other value (one or more frames lost, or reordered).

    The received counter always becomes the new reference, so one lost frame
    yields exactly one ``"skipped"`` and the sequence resynchronises.
    Note that 16 lost frames in a row look like ``"repeated"`` or ``"ok"``:
    the counter cannot see that; timeouts cover it.
    """

    __slots__ = ("_last",)

    def __init__(self) -> None:
        self._last: dict[int, int] = {}

    def check(self, arbitration_id: int, counter: int) -> CounterVerdict:
        if not 0 <= counter < COUNTER_MODULO:
            raise ValueError(f"alive counter {counter!r} is outside 0..15")
        last = self._last.get(arbitration_id)
        self._last[arbitration_id] = counter
        if last is None:
            return "first"
        if counter == last:
            return "repeated"
        if counter == (last + 1) % COUNTER_MODULO:
            return "ok"
        return "skipped"

    def last(self, arbitration_id: int) -> int | None:
        """The last counter seen for this ID, or None."""
        return self._last.get(arbitration_id)

    def reset(self, arbitration_id: int | None = None) -> None:
        """Forget one ID (or all): the next check returns ``"first"``."""
        if arbitration_id is None:
            self._last.clear()
        else:
            self._last.pop(arbitration_id, None)
