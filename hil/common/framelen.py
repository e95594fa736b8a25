"""Length on the wire of one classical CAN frame, in bits, in three modes.

The modes are those of can-utils' ``canframelen`` (used by ``canbusload``):

``exact``
    The real bit image from SOF through the CRC sequence::

        standard: SOF ID[10:0] RTR IDE=0 r0=0 DLC[3:0] DATA CRC[14:0]
        extended: SOF ID[28:18] SRR=1 IDE=1 ID[17:0] RTR r1=0 r0=0 DLC[3:0] DATA CRC[14:0]

    CRC-15 (polynomial 0x4599, initial value 0) is computed over SOF..DATA.
    Bit stuffing is applied to SOF..CRC: after five consecutive equal bits
    a bit of the opposite value is inserted, and that stuff bit counts as the
    first bit of the next run. A stuff bit after the last CRC bit counts too.
    Then the 13-bit trailer, never stuffed: CRC delimiter, ACK slot, ACK
    delimiter (3), end of frame (7), intermission (3).

``worst``
    55 + 10n bits (standard), 80 + 10n (extended): the exact bound
    ``nostuff + floor((stuffed_region_bits - 1) / 4)``.

``nostuff``
    47 + 8n (standard), 67 + 8n (extended).

n is the number of data bytes; a remote frame has no data field (n = 0),
whatever its DLC says. CAN FD frames are rejected with ``FrameLengthError``,
as are error frames (they have no frame length of their own).

Speed: the per-frame work is table driven, never per bit. The header
(SOF..DLC) depends only on (ID, IDE, RTR, DLC): its CRC register and stuffing
state are computed once bit by bit and cached. Each data byte then costs one
CRC table look-up and one stuffing-automaton look-up (8 states x 256 bytes),
and the CRC sequence two more look-ups (8 + 7 bits). ``frame_lengths_array``
does the same over numpy arrays for offline analysis. ``reference_length``
is the plain bit-by-bit implementation the fast paths are tested against.
"""
from __future__ import annotations

from collections.abc import Iterable, Sequence
from functools import lru_cache

import numpy as np

FRAME_LENGTH_MODES = ("exact", "worst", "nostuff")

CRC15_POLY = 0x4599  # CAN CRC-15 generator x^15+x^14+x^10+x^8+x^7+x^4+x^3+1
TRAILER_BITS = 13  # CRC delimiter 1 + ACK slot 1 + ACK delimiter 1 + EOF 7 + intermission 3
STANDARD_ID_MAX = 0x7FF
EXTENDED_ID_MAX = 0x1FFFFFFF


class FrameLengthError(ValueError):
    """A frame whose length on the wire this module cannot (or must not) count."""


# --------------------------------------------------------------------------- bit image


def header_bits(arbitration_id: int, is_extended: bool, is_remote: bool, dlc: int) -> list[int]:
    """Unstuffed bits SOF..DLC (19 standard, 39 extended), transmission order."""
    rtr = 1 if is_remote else 0
    bits = [0]  # SOF (dominant)
    if is_extended:
        bits += [(arbitration_id >> i) & 1 for i in range(28, 17, -1)]  # base ID, 11 bits
        bits += [1, 1]  # SRR (recessive), IDE (recessive = extended)
        bits += [(arbitration_id >> i) & 1 for i in range(17, -1, -1)]  # ID extension, 18 bits
        bits += [rtr, 0, 0]  # RTR, r1, r0
    else:
        bits += [(arbitration_id >> i) & 1 for i in range(10, -1, -1)]  # ID, 11 bits
        bits += [rtr, 0, 0]  # RTR, IDE (dominant = standard), r0
    bits += [(dlc >> i) & 1 for i in range(3, -1, -1)]  # DLC, 4 bits
    return bits


def data_bits(data: bytes) -> list[int]:
    """Data field bits, byte 0 first, each byte MSB first."""
    return [(byte >> i) & 1 for byte in data for i in range(7, -1, -1)]


def crc15_bits(bits: Iterable[int]) -> int:
    """CAN CRC-15 of a bit sequence, bit by bit (ISO 11898-1 shift register)."""
    crc = 0
    for bit in bits:
        feedback = bit ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if feedback:
            crc ^= CRC15_POLY
    return crc


def count_stuff_bits(bits: Sequence[int]) -> int:
    """Stuff bits a transmitter inserts into ``bits`` (the stuffed region).

    After five equal bits one opposite bit is inserted; the inserted bit is
    the first bit of the next run. Plain per-bit reference implementation.
    """
    stuffed = 0
    last = -1
    run = 0
    for bit in bits:
        if bit == last:
            run += 1
        else:
            last, run = bit, 1
        if run == 5:
            stuffed += 1
            last, run = 1 - bit, 1  # the stuff bit starts the next run
    return stuffed


def stuffed_region_bits(arbitration_id: int, data: bytes, *, is_extended: bool,
                        is_remote: bool = False, dlc: int | None = None) -> list[int]:
    """Unstuffed SOF..CRC bits of a frame (already validated)."""
    n_dlc = len(data) if dlc is None else dlc
    payload = b"" if is_remote else bytes(data)
    bits = header_bits(arbitration_id, is_extended, is_remote, n_dlc) + data_bits(payload)
    crc = crc15_bits(bits)
    return bits + [(crc >> i) & 1 for i in range(14, -1, -1)]


def reference_length(arbitration_id: int, data: bytes, *, is_extended: bool,
                     is_remote: bool = False, dlc: int | None = None) -> int:
    """Exact length, computed bit by bit (slow; the oracle for the fast paths)."""
    n_dlc = _validate(arbitration_id, data, is_extended, is_remote, dlc)
    region = stuffed_region_bits(arbitration_id, data, is_extended=is_extended,
                                 is_remote=is_remote, dlc=n_dlc)
    return len(region) + count_stuff_bits(region) + TRAILER_BITS


# --------------------------------------------------------------------------- tables

# Stuffing automaton state: last bit value and the length of its current run
# (1..4; a run of 5 has just been stuffed and restarted at 1), encoded
# state = last * 4 + (run - 1). Eight states.


def _stuff_step(state: int, bit: int) -> tuple[int, int]:
    last, run = state >> 2, (state & 3) + 1
    if bit == last:
        run += 1
    else:
        last, run = bit, 1
    if run == 5:
        return (1 - bit) * 4, 1
    return last * 4 + run - 1, 0


def _stuff_table(width: int) -> np.ndarray:
    """table[state * 2**width + value] = new_state << 2 | stuff_bits_added."""
    table = np.zeros(8 << width, dtype=np.uint8)
    for state in range(8):
        for value in range(1 << width):
            s, added = state, 0
            for i in range(width - 1, -1, -1):
                s, a = _stuff_step(s, (value >> i) & 1)
                added += a
            table[(state << width) | value] = (s << 2) | added
    return table


def _crc_byte_table() -> np.ndarray:
    table = np.zeros(256, dtype=np.uint16)
    for byte in range(256):
        crc = byte << 7
        for _ in range(8):
            crc <<= 1
            if crc & 0x8000:
                crc ^= CRC15_POLY
        table[byte] = crc & 0x7FFF
    return table


STUFF8 = _stuff_table(8)
STUFF7 = _stuff_table(7)
CRC8 = _crc_byte_table()
# plain-int copies for the scalar path (list indexing beats numpy scalars)
_STUFF8 = STUFF8.tolist()
_STUFF7 = STUFF7.tolist()
_CRC8 = CRC8.tolist()


@lru_cache(maxsize=65536)
def header_state(arbitration_id: int, is_extended: bool, is_remote: bool,
                 dlc: int) -> tuple[int, int, int, int]:
    """(crc register, stuffing state, stuff bits so far, unstuffed bits) after SOF..DLC."""
    bits = header_bits(arbitration_id, is_extended, is_remote, dlc)
    crc = crc15_bits(bits)
    state, stuffed = 0, 0  # SOF = 0 is the first bit of a run of zeros
    for bit in bits[1:]:
        state, added = _stuff_step(state, bit)
        stuffed += added
    return crc, state, stuffed, len(bits)


# --------------------------------------------------------------------------- public API


def _validate(arbitration_id: int, data: bytes, is_extended: bool, is_remote: bool,
              dlc: int | None) -> int:
    if is_extended:
        if not 0 <= arbitration_id <= EXTENDED_ID_MAX:
            raise FrameLengthError(f"extended ID 0x{arbitration_id:X} outside 29 bits")
    elif not 0 <= arbitration_id <= STANDARD_ID_MAX:
        raise FrameLengthError(f"standard ID 0x{arbitration_id:X} outside 11 bits "
                               "(is it an extended frame?)")
    n_dlc = len(data) if dlc is None else dlc
    if not 0 <= n_dlc <= 8:
        raise FrameLengthError(f"classical CAN DLC/length {n_dlc} outside 0..8 "
                               "(CAN FD frames are not supported)")
    if not is_remote and len(data) != n_dlc:
        raise FrameLengthError(f"data length {len(data)} does not match DLC {n_dlc}")
    return n_dlc


def frame_length(arbitration_id: int, data: bytes = b"", *, is_extended: bool = False,
                 is_remote: bool = False, dlc: int | None = None, mode: str = "exact") -> int:
    """Bits on the wire of one classical CAN frame, SOF through intermission.

    ``dlc`` defaults to ``len(data)``; for a remote frame give the requested
    DLC (it is transmitted, but no data field follows).
    """
    n_dlc = _validate(arbitration_id, data, is_extended, is_remote, dlc)
    n_data = 0 if is_remote else n_dlc
    if mode == "exact":
        crc, state, stuffed, _ = header_state(arbitration_id, bool(is_extended),
                                              bool(is_remote), n_dlc)
        for byte in data[:n_data]:
            crc = _CRC8[((crc >> 7) ^ byte) & 0xFF] ^ ((crc << 8) & 0x7FFF)
            entry = _STUFF8[(state << 8) | byte]
            state, stuffed = entry >> 2, stuffed + (entry & 3)
        entry = _STUFF8[(state << 8) | (crc >> 7)]  # CRC[14:7]
        state, stuffed = entry >> 2, stuffed + (entry & 3)
        stuffed += _STUFF7[(state << 7) | (crc & 0x7F)] & 3  # CRC[6:0]
        return (39 if is_extended else 19) + 8 * n_data + 15 + stuffed + TRAILER_BITS
    if mode == "worst":
        return (80 if is_extended else 55) + 10 * n_data
    if mode == "nostuff":
        return (67 if is_extended else 47) + 8 * n_data
    raise FrameLengthError(f"unknown mode {mode!r}; choose one of "
                           f"{', '.join(FRAME_LENGTH_MODES)}")


def message_length(msg, mode: str = "exact") -> int:
    """``frame_length`` of a ``can.Message``; rejects CAN FD and error frames."""
    if getattr(msg, "is_fd", False):
        raise FrameLengthError(
            f"CAN FD frame (ID 0x{msg.arbitration_id:X}): FD frame lengths are not "
            "supported; only classical CAN is counted")
    if getattr(msg, "is_error_frame", False):
        raise FrameLengthError("error frame: it has no frame length of its own")
    return frame_length(msg.arbitration_id, bytes(msg.data), is_extended=msg.is_extended_id,
                        is_remote=msg.is_remote_frame, dlc=msg.dlc, mode=mode)


def frame_lengths_array(arbitration_id: np.ndarray, is_extended: np.ndarray,
                        is_remote: np.ndarray, dlc: np.ndarray, data: np.ndarray,
                        mode: str = "exact") -> np.ndarray:
    """Vectorised ``frame_length`` over N frames (inputs already validated).

    ``data`` is an (N, 8) uint8 array, bytes past the DLC ignored. Returns int64.
    """
    ids = np.asarray(arbitration_id, dtype=np.int64)
    ext = np.asarray(is_extended, dtype=bool)
    rtr = np.asarray(is_remote, dtype=bool)
    n_dlc = np.asarray(dlc, dtype=np.int64)
    n_data = np.where(rtr, 0, n_dlc)
    if mode == "worst":
        return np.where(ext, 80, 55) + 10 * n_data
    if mode == "nostuff":
        return np.where(ext, 67, 47) + 8 * n_data
    if mode != "exact":
        raise FrameLengthError(f"unknown mode {mode!r}; choose one of "
                               f"{', '.join(FRAME_LENGTH_MODES)}")
    n = ids.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    keys = ids | (ext.astype(np.int64) << 29) | (rtr.astype(np.int64) << 30) | (n_dlc << 31)
    unique_keys, inverse = np.unique(keys, return_inverse=True)
    heads = np.array([header_state(int(k) & EXTENDED_ID_MAX, bool((k >> 29) & 1),
                                   bool((k >> 30) & 1), int(k >> 31))[:3]
                      for k in unique_keys.tolist()], dtype=np.int64).reshape(-1, 3)
    crc = heads[inverse, 0]
    state = heads[inverse, 1]
    stuffed = heads[inverse, 2]
    data = np.asarray(data, dtype=np.uint8)
    crc8 = CRC8.astype(np.int64)
    stuff8 = STUFF8.astype(np.int64)
    stuff7 = STUFF7.astype(np.int64)
    # rows grouped by data length: each group runs exactly its bytes, no masking
    for length in np.unique(n_data).tolist():
        if length == 0:
            continue
        rows = np.flatnonzero(n_data == length)
        g_crc, g_state, g_stuffed = crc[rows], state[rows], stuffed[rows]
        g_data = data[rows].astype(np.int64)
        for j in range(length):
            byte = g_data[:, j]
            entry = stuff8[(g_state << 8) | byte]
            g_crc = crc8[((g_crc >> 7) ^ byte) & 0xFF] ^ ((g_crc << 8) & 0x7FFF)
            g_stuffed += entry & 3
            g_state = entry >> 2
        crc[rows], state[rows], stuffed[rows] = g_crc, g_state, g_stuffed
    entry = stuff8[(state << 8) | (crc >> 7)]  # CRC[14:7]
    stuffed = stuffed + (entry & 3)
    stuffed = stuffed + (stuff7[((entry >> 2) << 7) | (crc & 0x7F)] & 3)  # CRC[6:0]
    return np.where(ext, 39, 19) + 8 * n_data + 15 + stuffed + TRAILER_BITS
