"""E2E Profile 1 style CRC-8 and alive counter (hil.common.e2e)."""
from __future__ import annotations

import itertools

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.common.e2e import (
    CRC8_TABLE,
    AliveCounter,
    CounterMonitor,
    compute_crc,
    counter_of,
    crc8,
    crc_ok,
    next_counter,
    protect,
)


def _bitwise_crc8(data: bytes) -> int:
    """Reference: bit-by-bit CRC-8, poly 0x1D, start 0x00, no final XOR."""
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


@pytest.mark.parametrize("counter, expected", [(0, 0xCC), (1, 0x91)])
def test_published_profile1_vector(counter: int, expected: int) -> None:
    frame = protect(0x123, bytearray(8), counter)
    assert frame[0] == expected
    assert counter_of(frame) == counter
    assert crc_ok(0x123, frame)


def test_table_is_the_0x1d_polynomial() -> None:
    assert len(CRC8_TABLE) == 256
    assert CRC8_TABLE[1] == 0x1D
    assert all(CRC8_TABLE[i] == _bitwise_crc8(bytes([i])) for i in range(256))


def test_not_sae_j1850_start_and_xor() -> None:
    # Plain SAE J1850 (start 0xFF, xor 0xFF) gives a different value for the vector.
    frame = bytes([0x23, 0x01] + [0] * 7)
    assert crc8(frame) == 0xCC
    assert crc8(frame, start=0xFF, xor_out=0xFF) != 0xCC


@given(st.integers(0, 0x7FF), st.binary(min_size=2, max_size=8))
def test_table_crc_equals_bitwise_reference(data_id: int, payload: bytes) -> None:
    expected = _bitwise_crc8(bytes([data_id & 0xFF, data_id >> 8]) + payload[1:])
    assert compute_crc(data_id, payload) == expected


@given(st.integers(0, 0x7FF), st.binary(min_size=2, max_size=8), st.integers(0, 15),
       st.integers(1, 63))
def test_any_single_bit_flip_is_detected(data_id: int, payload: bytes, counter: int,
                                         bit: int) -> None:
    frame = protect(data_id, bytearray(payload), counter)
    bit %= 8 * len(frame)
    corrupted = bytearray(frame)
    corrupted[bit // 8] ^= 1 << (bit % 8)
    assert not crc_ok(data_id, corrupted)


def test_data_id_is_part_of_the_crc() -> None:
    frame = protect(0x0C8, bytearray(4), 5)
    assert crc_ok(0x0C8, frame)
    assert not crc_ok(0x0C9, frame)


def test_bad_arguments_raise() -> None:
    with pytest.raises(ValueError):
        protect(0x100, bytearray(8), 16)
    with pytest.raises(ValueError):
        compute_crc(0x10000, bytes(8))
    with pytest.raises(ValueError):
        compute_crc(0x100, bytes(1))
    assert not crc_ok(0x100, bytes(1))


def test_alive_counter_wraps_modulo_16() -> None:
    sender = AliveCounter()
    values = [sender.next() for _ in range(34)]
    assert values[:17] == [*list(range(16)), 0]
    assert all(b == next_counter(a) for a, b in itertools.pairwise(values))
    with pytest.raises(ValueError):
        AliveCounter(16)


def test_counter_monitor_verdicts_per_id() -> None:
    monitor = CounterMonitor()
    assert monitor.check(0x100, 14) == "first"
    assert monitor.check(0x100, 15) == "ok"
    assert monitor.check(0x100, 0) == "ok"  # wraps
    assert monitor.check(0x100, 0) == "repeated"
    assert monitor.check(0x100, 2) == "skipped"
    assert monitor.check(0x100, 3) == "ok"  # resynchronised after one skip
    assert monitor.check(0x101, 9) == "first"  # independent per ID
    assert monitor.last(0x100) == 3
    monitor.reset(0x100)
    assert monitor.check(0x100, 7) == "first"
    monitor.reset()
    assert monitor.check(0x101, 10) == "first"
    with pytest.raises(ValueError):
        monitor.check(0x100, 16)
