"""Offline analysis: readers, definitions, agreement with the meter."""
from __future__ import annotations

import math

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.busload.meter import BusLoadMeter
from hil.busload.offline import (
    FrameTable,
    _read_candump_vectorised,
    analyse,
    load_frames,
    read_candump_log,
    read_log,
)
from hil.busload.synthetic import write_log
from hil.common.framelen import FrameLengthError, message_length

CLASSES = {0x0C8: "traction", 0x0C9: "steering", 0x100: "state"}


def classify(arbitration_id: int) -> str:
    return CLASSES.get(arbitration_id, "other")


def mixed_messages() -> list[can.Message]:
    msgs = []
    t = 1_700_000_000.0
    for k in range(300):
        t += 0.0037
        kind = k % 6
        if kind == 0:
            msgs.append(can.Message(timestamp=t, arbitration_id=0x0C8, is_extended_id=False,
                                    data=bytes([k & 0xFF, 1, 2, 3])))
        elif kind == 1:
            msgs.append(can.Message(timestamp=t, arbitration_id=0x1ABCDE0 + k,
                                    is_extended_id=True, data=bytes(k % 9)))
        elif kind == 2:
            msgs.append(can.Message(timestamp=t, arbitration_id=0x123, is_extended_id=False,
                                    is_remote_frame=True, dlc=k % 9))
        elif kind == 3:
            msgs.append(can.Message(timestamp=t, arbitration_id=0x100, is_extended_id=False,
                                    data=bytes([255] * 8)))
        elif kind == 4:
            msgs.append(can.Message(timestamp=t, arbitration_id=0x0C9, is_extended_id=False,
                                    data=b""))
        else:
            msgs.append(can.Message(timestamp=t, is_error_frame=True, arbitration_id=0x4,
                                    is_extended_id=True, data=bytes(8)))
    return msgs


def test_analysis_totals_match_per_message_lengths():
    msgs = mixed_messages()
    table = FrameTable.from_messages(msgs)
    result = analyse(table, 500_000, classify=classify)
    frames = [m for m in msgs if not m.is_error_frame]
    assert result.frames == len(frames) == 250
    assert result.error_frames == 50
    assert result.bits == sum(message_length(m) for m in frames)
    for mode in ("worst", "nostuff"):
        assert analyse(table, 500_000, mode=mode, classify=classify).bits == \
            sum(message_length(m, mode) for m in frames)
    doc = result.to_json()
    # duration: first to last frame timestamp (error frames excluded)
    assert doc["duration_s"] == pytest.approx(frames[-1].timestamp - frames[0].timestamp)
    assert doc["total"]["load"] == pytest.approx(result.bits / (500_000 * doc["duration_s"]))
    assert doc["by_id"]["0x0C8"]["frames"] == 50
    assert doc["by_id"]["0x0C8"]["class"] == "traction"
    assert doc["by_id"]["0x123"]["bits"] == sum(message_length(m) for m in frames
                                                if m.arbitration_id == 0x123)
    assert "0x%08X" % (0x1ABCDE0 + 1) in doc["by_id"]
    assert doc["by_class"]["traction"]["frames"] == 50
    assert sum(c["frames"] for c in doc["by_class"].values()) == 250
    assert doc["tst"]["traction"] == 50 and doc["tst"]["steering"] == 50


def test_explicit_and_zero_duration():
    table = FrameTable.from_messages(mixed_messages())
    explicit = analyse(table, 500_000, duration_s=10.0, classify=classify)
    assert explicit.duration_source == "explicit"
    assert explicit.load(explicit.bits) == pytest.approx(explicit.bits / 5_000_000)
    one = FrameTable.from_messages([can.Message(timestamp=3.0, arbitration_id=1,
                                                is_extended_id=False)])
    single = analyse(one, 500_000, classify=classify)
    assert single.duration_s == 0 and single.to_json()["total"]["load"] is None
    empty = analyse(FrameTable.from_messages([]), 500_000, classify=classify)
    assert empty.frames == 0 and empty.to_json()["total"]["load"] is None
    with pytest.raises(ValueError, match="duration"):
        analyse(table, 500_000, duration_s=-1.0)
    with pytest.raises(ValueError, match="bitrate"):
        analyse(table, 0)


def test_fd_frame_in_a_log_is_rejected_with_its_position():
    msgs = [can.Message(timestamp=1.0, arbitration_id=0x10, is_extended_id=False, data=b"\x01"),
            can.Message(timestamp=2.0, arbitration_id=0x11, is_extended_id=False, is_fd=True,
                        data=bytes(12))]
    with pytest.raises(FrameLengthError, match=r"frame 1 .*CAN FD"):
        FrameTable.from_messages(msgs)


def test_nan_timestamp_is_rejected():
    with pytest.raises(FrameLengthError, match="timestamp"):
        FrameTable.from_messages([can.Message(timestamp=math.nan, arbitration_id=1,
                                              is_extended_id=False)])


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_log_formats_give_the_same_analysis(tmp_path, suffix):
    msgs = mixed_messages()
    path = write_log(msgs, tmp_path / f"bus{suffix}")
    if suffix == ".log":
        # python-can's candump writer drops a remote frame's DLC ("123#R"): it reads back as 0
        for m in msgs:
            if m.is_remote_frame:
                m.dlc = 0
    reference = analyse(FrameTable.from_messages(msgs), 500_000, classify=classify)
    result = analyse(load_frames(path), 500_000, classify=classify)
    assert result.frames == reference.frames
    assert result.bits == reference.bits
    assert result.by_id.keys() == reference.by_id.keys()
    assert result.duration_s == pytest.approx(reference.duration_s, abs=1e-5)


def test_fast_candump_reader_equals_logreader(tmp_path):
    # data frames only: the vectorised path, with python-can's " R" flag and without
    msgs = [m for m in mixed_messages() if not m.is_remote_frame]
    path = write_log(msgs, tmp_path / "data.log")
    plain = tmp_path / "plain.log"
    plain.write_text("".join(" ".join(line.split()[:3]) + "\n"
                             for line in path.read_text().splitlines()))
    mixed = write_log(mixed_messages(), tmp_path / "mixed.log")  # remote frames: line by line
    assert _read_candump_vectorised(path.read_bytes(), "") is not None
    assert _read_candump_vectorised(plain.read_bytes(), "") is not None
    assert _read_candump_vectorised(mixed.read_bytes(), "") is None
    for source in (path, plain, mixed):
        fast, slow = read_candump_log(source), read_log(source)
        for column in ("timestamp", "arbitration_id", "is_extended", "is_remote", "dlc", "data"):
            assert np.array_equal(getattr(fast, column), getattr(slow, column)), column
        assert fast.error_frames == slow.error_frames


def test_candump_reader_errors_name_the_line(tmp_path):
    bad = tmp_path / "bad.log"
    bad.write_text("(1.000000) vcan0 0C8#0011\n(1.010000) vcan0 0C8#00G1\n")
    with pytest.raises(ValueError, match=":2: not a candump"):
        read_candump_log(bad)
    fd = tmp_path / "fd.log"
    fd.write_text("(1.000000) vcan0 0C8#0011\n(1.010000) vcan0 0C8##1001122\n")
    with pytest.raises(FrameLengthError, match=":2: CAN FD"):
        read_candump_log(fd)
    with pytest.raises(FileNotFoundError):
        read_candump_log(tmp_path / "missing.log")


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(min_value=0.0, max_value=5.0, allow_nan=False),
                          st.sampled_from([0x0C8, 0x0C9, 0x100, 0x3FF]),
                          st.binary(max_size=8)), min_size=1, max_size=80))
def test_offline_windows_equal_the_meter(rows):
    rows = sorted(rows)
    msgs = [can.Message(timestamp=100.0 + t, arbitration_id=i, is_extended_id=False, data=d)
            for t, i, d in rows]
    result = analyse(FrameTable.from_messages(msgs), 500_000, classify=classify)
    meter = BusLoadMeter(500_000, windows=(0.1, 1.0), classify=classify,
                         origin_s=result.first_s)
    closed = []
    for m in msgs:
        closed += meter.add(m.timestamp, m)
    closed += meter.flush()
    for w in (0.1, 1.0):
        ours = [(round(s["start_s"], 9), s["frames"], s["bits"], s["by_class"]["state"]["bits"])
                for s in closed if s["window_s"] == w]
        offline = [(round(s["start_s"], 9), s["frames"], s["bits"],
                    s["by_class"]["state"]["bits"]) for s in result.window_summaries(w)]
        assert ours == offline


def test_interface_filter_and_several_interfaces(tmp_path, caplog):
    lines = ["(1.000000) can0 0C8#00", "(1.010000) can1 0C8#0000", "(1.020000) can0 0C9#00"]
    path = tmp_path / "two.log"
    path.write_text("\n".join(lines) + "\n")
    both = read_candump_log(path)
    assert both.interfaces == ("can0", "can1") and len(both) == 3
    assert "several interfaces" in caplog.text
    can0 = load_frames(path, interface="can0")
    assert len(can0) == 2 and can0.interfaces == ("can0",)
    assert len(read_log(path, interface="can1")) == 1
    single = tmp_path / "one.log"
    single.write_text(lines[0] + "\n" + lines[2] + "\n")
    assert read_candump_log(single, interface="can0").interfaces == ("can0",)
    assert len(read_candump_log(single, interface="can1")) == 0


def _log_with(tmp_path, stamps: list[float]):
    path = tmp_path / "glitch.log"
    with open(path, "w") as handle:
        for t in stamps:
            handle.write(f"({t:.6f}) vcan0 100#0000000000000000\n")
    return path


@pytest.mark.parametrize("case", ["one frame at 1e7 s in a 50 s log",
                                  "a Unix-time log with one frame at 0"])
def test_a_timestamp_glitch_is_reported_and_costs_no_memory(tmp_path, case, caplog):
    """issue 20: one frame stamped 1e7 s in a 50 s log took 13 GB (one window a
    0.1 s of the span); a Unix-time log with one frame at 0 died with "Unable to
    allocate 127 GiB". The windows are now bounded by the frames; the jump is
    reported, with the right count of windows not listed."""
    base = 0.0 if case.startswith("one") else 1_700_000_000.0
    stamps = [base + 0.01 * k for k in range(5000)]  # 50 s at 100 Hz
    stamps.insert(2500, 1e7 if case.startswith("one") else 0.0)
    if not case.startswith("one"):
        stamps.sort()
    table = load_frames(_log_with(tmp_path, stamps))
    with caplog.at_level("WARNING"):
        analysis = analyse(table, 500_000, classify=classify)
    assert analysis.frames == 5001
    for _w, series in analysis.windows.items():
        assert series.start_s.size <= 10 * 5001 + 1000  # bounded by the frames, not the span
        assert int(series.frames.sum()) == 5001
    assert analysis.timestamp_jump_count == 1
    jump = analysis.timestamp_jumps[0]
    if case.startswith("one"):
        assert (jump["from_s"], jump["to_s"]) == pytest.approx((50.0, 1e7))
    else:
        assert jump["from_s"] == pytest.approx(0.1) and jump["to_s"] == pytest.approx(base)
    assert jump["windows_not_listed"] == round((jump["to_s"] - jump["from_s"]) / 0.1)
    assert "timestamps jump" in caplog.text
    # the peak 100 ms load is that of the real traffic: 10 frames a window (11 where
    # a stamp k·0.01 rounds onto the window's far boundary)
    bits = message_length(can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False))
    busiest = int(analysis.windows[0.1].frames.max())
    assert busiest in (10, 11)
    assert analysis.peak_load(0.1) == busiest * bits / (500_000 * 0.1)
    # and the command line says so in one line, exit 0
    from hil.cli import main

    assert main(["busload", str(tmp_path / "glitch.log"), "--bitrate", "500000"]) == 0
