"""Frame length on the wire (hil.common.framelen): hand-worked frames, bounds, fast == slow."""
from __future__ import annotations

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.common.framelen import (
    CRC8,
    FrameLengthError,
    count_stuff_bits,
    crc15_bits,
    data_bits,
    frame_length,
    frame_lengths_array,
    message_length,
    reference_length,
    stuffed_region_bits,
)


def bits_of(text: str) -> list[int]:
    return [int(c) for c in text.replace(" ", "").replace("|", "")]


# --------------------------------------------------------------------------- CRC-15


def test_crc15_check_value_of_123456789():
    # CRC-15/CAN catalogue check value (poly 0x4599, init 0, no reflection, no xorout)
    assert crc15_bits(data_bits(b"123456789")) == 0x059E


def test_crc_byte_table_matches_canframelen_table():
    # first entries and last entry of crc_table[] in can-utils canframelen.c
    assert [int(x) for x in CRC8[:4]] == [0x0000, 0x4599, 0x4EAB, 0x0B32]
    assert int(CRC8[255]) == 0x0095


# --------------------------------------------------------------------------- stuffing


def test_stuff_bit_starts_the_next_run():
    # 00000|1 0000 -> one stuff bit (a 1) after five 0s; the four 0s that follow
    # start a new run (the stuff 1 broke it), so no second stuff bit.
    assert count_stuff_bits(bits_of("00000 0000")) == 1
    # 11111|0 0000 -> stuff 0 after five 1s; that 0 plus four data 0s is a run of five
    assert count_stuff_bits(bits_of("11111 0000")) == 2
    # a run of five at the very end is stuffed too (ISO: stuff after the last CRC bit)
    assert count_stuff_bits(bits_of("01 11111")) == 1
    assert count_stuff_bits(bits_of("0101 0101")) == 0


# --------------------------------------------------------------------------- hand-worked frames


def test_all_zero_standard_frame_by_hand():
    # ID 0x000, DLC 0, data frame: SOF + 11 ID + RTR + IDE + r0 + 4 DLC = 19 zero bits;
    # the CRC of all zeros (init 0) is 0, so 15 more zeros: 34 zeros in a row.
    # Stuff bits after zeros 5, 10, 15, 20, 25, 30 (each stuff 1 restarts the run,
    # the next five zeros need a new stuff bit): 6. 34 + 6 + 13 trailer = 53.
    assert stuffed_region_bits(0, b"", is_extended=False) == [0] * 34
    assert frame_length(0, b"") == 53
    assert frame_length(0, b"", mode="nostuff") == 47
    assert frame_length(0, b"", mode="worst") == 55


def test_id_7ff_dlc0_by_hand():
    # SOF 0 | ID 11111111111 | RTR 0 IDE 0 r0 0 | DLC 0000 | CRC 0x272F = 010011100101111
    region = stuffed_region_bits(0x7FF, b"", is_extended=False)
    assert region == bits_of("0 11111111111 000 0000 010011100101111")
    # by hand:
    #  SOF 0 (zeros:1); ones 1-5 -> stuff #1 (a 0, zeros:1); ones 6-10 -> stuff #2 (a 0);
    #  one 11 (ones:1); RTR IDE r0 DLC = 7 zeros: 5 -> stuff #3 (a 1), 2 zeros left (zeros:2);
    #  CRC 0 (zeros:3) 1 00 111 00 1 0 1111 -> no run reaches five. 3 stuff bits.
    assert count_stuff_bits(region) == 3
    assert frame_length(0x7FF, b"") == 34 + 3 + 13 == 50


def test_traction_id_one_zero_byte_by_hand():
    # ID 0x0C8 = 00011001000, DLC 1, data 0x00, CRC 0x0B25 = 000101100100101
    region = stuffed_region_bits(0x0C8, b"\x00", is_extended=False)
    assert region == bits_of("0 00011001000 000 0001 00000000 000101100100101")
    # SOF+000 (zeros:4) 11 00 1 | 000 + RTR IDE r0 + DLC 000 = 9 zeros: stuff #1 after
    # 5, then 4 zeros (zeros:4) | DLC 1 | data 8 zeros: stuff #2 after 5, 3 zeros left |
    # CRC 00 -> 3 + 2 = 5 zeros: stuff #3 | 0 1 0 11 00 1 00 1 0 1: none. 3 stuff bits.
    assert count_stuff_bits(region) == 3
    assert frame_length(0x0C8, b"\x00") == 42 + 3 + 13 == 58  # nostuff 55, worst 65


def test_remote_frame_has_no_data_bits_by_hand():
    # ID 0x123 = 00100100011, RTR 1, DLC 8 (requested), no data field, CRC 0x6F9A
    region = stuffed_region_bits(0x123, b"", is_extended=False, is_remote=True, dlc=8)
    assert region == bits_of("0 00100100011 100 1000 110111110011010")
    # runs: 000 1 00 1 000 111(ID 11 + RTR) 00 1 000 11 0 11111 -> stuff #1 (a 0),
    # which with the following 00 is a zero run of 3; 11 0 1 0. One stuff bit.
    assert count_stuff_bits(region) == 1
    assert frame_length(0x123, b"", is_remote=True, dlc=8) == 34 + 1 + 13 == 48
    assert frame_length(0x123, b"", is_remote=True, dlc=8, mode="nostuff") == 47
    assert frame_length(0x123, b"", is_remote=True, dlc=8, mode="worst") == 55


def test_extended_all_zero_id_by_hand():
    # SOF + base ID 0 = 12 zeros | SRR 1 IDE 1 | ID ext 18 zeros, RTR r1 r0, DLC 0000 =
    # 25 zeros | CRC 0x4610 = 100011000010000
    region = stuffed_region_bits(0, b"", is_extended=True)
    assert region == bits_of("0 00000000000 11 000000000000000000 000 0000 100011000010000")
    # 12 zeros: stuff after 5 and 10 (2); 11; 25 zeros: stuff after 5,10,15,20,25 (5);
    # CRC 1 000 11 0000 1 0000: none. 7 stuff bits; 54 + 7 + 13 = 74 (nostuff 67, worst 80)
    assert count_stuff_bits(region) == 7
    assert frame_length(0, b"", is_extended=True) == 74


@pytest.mark.parametrize("data,expected", [(bytes(8), 126), (b"\xff" * 8, 125)])
def test_eight_byte_traction_frames(data, expected):
    # both bounds differ: nostuff 111, worst 135
    assert frame_length(0x0C8, data) == expected
    assert reference_length(0x0C8, data, is_extended=False) == expected


# --------------------------------------------------------------------------- bounds, modes


def test_bound_formulas():
    for n in range(9):
        data = bytes(n)
        assert frame_length(0x100, data, mode="worst") == 55 + 10 * n
        assert frame_length(0x100, data, mode="nostuff") == 47 + 8 * n
        assert frame_length(0x100, data, is_extended=True, mode="worst") == 80 + 10 * n
        assert frame_length(0x100, data, is_extended=True, mode="nostuff") == 67 + 8 * n


def test_every_standard_id_within_bounds():
    # The stuffed region of a standard frame has 34 + 8n bits, so at most
    # floor((34 + 8n - 1) / 4) stuff bits: 47 + 8n + 8 + 2n = 55 + 10n.
    # Exhaustive over all 2048 IDs with DLC 0 and 1 (data 0x00 and 0xFF).
    for data in (b"", b"\x00", b"\xff"):
        n = len(data)
        lengths = [frame_length(i, data) for i in range(0x800)]
        assert 47 + 8 * n <= min(lengths) and max(lengths) <= 55 + 10 * n
        assert len(set(lengths)) > 1  # the exact length really depends on the ID


def test_rejects_fd_error_and_bad_frames():
    with pytest.raises(FrameLengthError, match="CAN FD"):
        message_length(can.Message(arbitration_id=0x10, data=bytes(12), is_fd=True,
                                   is_extended_id=False))
    with pytest.raises(FrameLengthError, match="error frame"):
        message_length(can.Message(is_error_frame=True))
    with pytest.raises(FrameLengthError, match="11 bits"):
        frame_length(0x800, b"")
    with pytest.raises(FrameLengthError, match="29 bits"):
        frame_length(1 << 29, b"", is_extended=True)
    with pytest.raises(FrameLengthError, match=r"0..8"):
        frame_length(0x10, bytes(9))
    with pytest.raises(FrameLengthError, match="does not match"):
        frame_length(0x10, bytes(3), dlc=4)
    with pytest.raises(FrameLengthError, match="unknown mode"):
        frame_length(0x10, b"", mode="fast")


def test_message_length_uses_message_fields():
    msg = can.Message(arbitration_id=0x0C8, data=b"\x00", is_extended_id=False)
    assert message_length(msg) == 58
    remote = can.Message(arbitration_id=0x123, is_remote_frame=True, dlc=8, is_extended_id=False)
    assert message_length(remote) == 48


# --------------------------------------------------------------------------- cross-check


def canframelen_style_length(arbitration_id: int, data: bytes, is_extended: bool,
                             is_remote: bool) -> int:
    """Independent re-derivation of can-utils canframelen.c ``cfl_exact``.

    Same method as the C code (written anew here, not copied): pack the frame
    into a byte bitmap in its documented layout (standard: SOF at bit 5 of byte
    0; extended: SOF at bit 1), CRC over the bitmap bits, append the CRC, then
    scan the bitmap with 5-bit windows alternating between looking for 0s and
    1s (4-bit windows right after a stuff bit). Only data frames (the C code
    counts a remote frame's DLC bytes as data; we do not, see docs).
    """
    n = len(data)
    bitmap = bytearray(16)
    if is_extended:
        bitmap[0] = arbitration_id >> 23
        bitmap[1] = (((arbitration_id >> 18) & 0x3F) << 3 | 3 << 1
                     | ((arbitration_id >> 17) & 1)) & 0xFF
        bitmap[2] = (arbitration_id >> 9) & 0xFF
        bitmap[3] = (arbitration_id >> 1) & 0xFF
        bitmap[4] = (arbitration_id & 1) << 7 | int(is_remote) << 6 | n
        bitmap[5:5 + n] = data
        start, end = 1, 40 + 8 * n
    else:
        bitmap[0] = arbitration_id >> 9
        bitmap[1] = (arbitration_id >> 1) & 0xFF
        bitmap[2] = ((arbitration_id << 7) & 0xFF) | int(is_remote) << 6 | n
        bitmap[3:3 + n] = data
        start, end = 5, 24 + 8 * n

    def bit(i: int) -> int:
        return (bitmap[i // 8] >> (7 - i % 8)) & 1

    crc = crc15_bits(bit(i) for i in range(start, end))
    crc_be = (crc << 1).to_bytes(2, "big")
    bitmap[end // 8:end // 8 + 2] = crc_be
    end += 15
    mask, lookfor, i, stuffed = 0x1F, 0, start, 0
    leading_zeros = [5, 4, 3, 3] + [2] * 4 + [1] * 8 + [0] * 16
    while i < end:
        window = sum(bit(i + k) << (4 - k) for k in range(5) if i + k < 128)
        lookfor = 0 if lookfor else mask
        change = (window & mask) ^ lookfor
        if change:
            i += leading_zeros[change]
            mask = 0x1F
        else:
            i += 5 if mask == 0x1F else 4
            if i <= end:
                stuffed += 1
                mask = 0x1E
    return end - start + stuffed + 13


frames = st.tuples(
    st.booleans(),  # extended
    st.integers(min_value=0, max_value=(1 << 29) - 1),
    st.binary(min_size=0, max_size=8),
)


@settings(max_examples=1500, deadline=None)
@given(frames)
def test_exact_agrees_with_reference_and_canframelen(frame):
    ext, arb, data = frame
    arb = arb if ext else arb & 0x7FF
    exact = frame_length(arb, data, is_extended=ext)
    assert exact == reference_length(arb, data, is_extended=ext)
    assert exact == canframelen_style_length(arb, data, ext, False)


@settings(max_examples=1500, deadline=None)
@given(frames, st.booleans(), st.integers(min_value=0, max_value=8))
def test_nostuff_le_exact_le_worst(frame, remote, remote_dlc):
    ext, arb, data = frame
    arb = arb if ext else arb & 0x7FF
    kwargs = {"is_extended": ext, "is_remote": remote, "dlc": remote_dlc if remote else None}
    payload = b"" if remote else data
    exact = frame_length(arb, payload, **kwargs)
    assert frame_length(arb, payload, mode="nostuff", **kwargs) <= exact
    assert exact <= frame_length(arb, payload, mode="worst", **kwargs)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(frames, st.booleans()), min_size=1, max_size=40))
def test_vectorised_equals_scalar(rows):
    ids, ext, rtr, dlc = [], [], [], []
    data = np.zeros((len(rows), 8), dtype=np.uint8)
    expected = []
    for k, ((is_ext, arb, payload), remote) in enumerate(rows):
        arb = arb if is_ext else arb & 0x7FF
        ids.append(arb)
        ext.append(is_ext)
        rtr.append(remote)
        dlc.append(len(payload))
        if not remote:
            data[k, :len(payload)] = list(payload)
        expected.append(frame_length(arb, b"" if remote else payload, is_extended=is_ext,
                                     is_remote=remote, dlc=len(payload)))
    for mode in ("exact", "worst", "nostuff"):
        got = frame_lengths_array(np.array(ids), np.array(ext), np.array(rtr), np.array(dlc),
                                  data, mode=mode)
        want = expected if mode == "exact" else [
            frame_length(i, b"" if r else bytes(data[k, :d]), is_extended=e, is_remote=r,
                         dlc=d, mode=mode)
            for k, (i, e, r, d) in enumerate(zip(ids, ext, rtr, dlc))]
        assert got.tolist() == want
