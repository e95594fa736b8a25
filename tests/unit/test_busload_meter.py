"""BusLoadMeter: windows, per ID / channel, gaps, bad input."""
from __future__ import annotations

import json
import math

import can
import pytest

from hil.busload.meter import BusLoadMeter
from hil.common.framelen import frame_length

CLASSES = {0x0C8: "traction", 0x0C9: "steering", 0x100: "state"}


def classify(arbitration_id: int) -> str:
    return CLASSES.get(arbitration_id, "other")


def std(arbitration_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)


def test_window_totals_by_hand():
    meter = BusLoadMeter(500_000, windows=(0.1,), classify=classify)
    closed = []
    # ten 1-byte 0x00 traction frames (58 bits each, hand-worked in test_framelen) in [0, 0.1)
    for k in range(10):
        closed += meter.add(0.005 + 0.01 * k, std(0x0C8, b"\x00"))
    assert closed == []
    closed += meter.add(0.15, std(0x100, bytes(8)))  # next window: closes the first
    assert len(closed) == 1
    first = closed[0]
    assert (first["start_s"], first["end_s"], first["window_s"]) == (0.0, 0.1, 0.1)
    assert first["frames"] == 10 and first["bits"] == 580
    assert first["load"] == pytest.approx(580 / (500_000 * 0.1))
    assert first["by_class"]["traction"] == {"frames": 10, "bits": 580,
                                               "load": pytest.approx(580 / 50_000)}
    assert first["by_class"]["steering"]["frames"] == 0
    assert set(first["by_class"]) == {"traction", "steering", "heartbeat", "state", "status",
                                            "authenticator", "sync", "other"}
    assert first["by_id"] == {"0x0C8": {"frames": 10, "bits": 580,
                                        "load": pytest.approx(580 / 50_000)}}
    assert first["partial"] is False
    json.dumps(first)  # ready for JSON
    (last,) = meter.flush()
    assert last["partial"] is True and last["bits"] == frame_length(0x100, bytes(8))


def test_two_window_lengths_and_extended_id_key():
    meter = BusLoadMeter(250_000, windows=(0.1, 1.0), classify=classify)
    out = []
    for k in range(25):  # 100 Hz for 0.25 s, then one frame at 1.05 s
        out += meter.add(0.01 * k, can.Message(arbitration_id=0x0C8, data=b"\x01\x02",
                                               is_extended_id=True))
    out += meter.add(1.05, std(0x0C9, b"\x00"))
    short = [w for w in out if w["window_s"] == 0.1]
    longw = [w for w in out if w["window_s"] == 1.0]
    # windows 0.0-0.1, 0.1-0.2, 0.2-0.3 with frames, then 0.3 .. 1.0 empty
    assert [round(w["start_s"], 6) for w in short] == [round(0.1 * k, 6) for k in range(10)]
    assert [w["frames"] for w in short] == [10, 10, 5, 0, 0, 0, 0, 0, 0, 0]
    assert len(longw) == 1 and longw[0]["frames"] == 25
    assert list(longw[0]["by_id"]) == ["0x000000C8"]
    # extended IDs are never classed from the (standard-ID) matrix
    assert longw[0]["by_class"]["other"]["frames"] == 25
    assert longw[0]["by_class"]["traction"]["frames"] == 0


def test_gap_is_reported_as_empty_windows_up_to_a_cap():
    meter = BusLoadMeter(500_000, windows=(1.0,), classify=classify, max_gap_windows=5)
    meter.add(0.5, std(0x100, bytes(8)))
    out = meter.add(100.5, std(0x100, bytes(8)))
    assert out[0]["frames"] == 1
    assert [w["frames"] for w in out[1:]] == [0] * 5
    assert out[-1]["start_s"] == 99.0
    assert meter.skipped_windows == 99 - 5


def test_out_of_order_frames_count_in_the_open_window():
    meter = BusLoadMeter(500_000, windows=(1.0,), classify=classify)
    meter.add(5.2, std(0x100, bytes(8)))
    assert meter.add(4.9, std(0x100, bytes(8))) == []
    assert meter.out_of_order == 1
    (window,) = meter.flush()
    assert window["frames"] == 2 and window["start_s"] == 5.0


def test_error_and_fd_frames_are_counted_without_bits():
    meter = BusLoadMeter(500_000, windows=(1.0,), classify=classify)
    meter.add(0.1, can.Message(is_error_frame=True))
    meter.add(0.2, can.Message(arbitration_id=0x10, data=bytes(16), is_fd=True,
                               is_extended_id=False))
    meter.add(0.3, std(0x0C8, b"\x00"))
    (window,) = meter.flush()
    assert window["frames"] == 1 and window["bits"] == 58
    assert window["error_frames"] == 1 and window["unsupported_frames"] == 1
    assert meter.totals()["unsupported_frames"] == 1


def test_advance_closes_windows_on_a_silent_bus():
    meter = BusLoadMeter(500_000, windows=(0.1,), classify=classify)
    assert meter.advance(10.0) == []  # nothing seen yet: nothing to report
    meter.add(0.05, std(0x100, bytes(8)))
    out = meter.advance(0.35)
    assert [w["frames"] for w in out] == [1, 0, 0]
    assert meter.advance(0.36) == []


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_timestamp_is_rejected(bad):
    meter = BusLoadMeter(500_000, classify=classify)
    with pytest.raises(ValueError, match="finite"):
        meter.add(bad, std(0x100, bytes(8)))


@pytest.mark.parametrize("kwargs", [{"bitrate": 0}, {"bitrate": -1}, {"bitrate": math.nan},
                                    {"bitrate": 500_000, "mode": "fast"},
                                    {"bitrate": 500_000, "windows": (0.0,)},
                                    {"bitrate": 500_000, "windows": ()}])
def test_bad_configuration_is_rejected(kwargs):
    with pytest.raises(ValueError):
        BusLoadMeter(classify=classify, **kwargs)


def test_default_classifier_uses_the_dbc():
    meter = BusLoadMeter(500_000, windows=(1.0,))
    meter.add(0.1, std(0x0C8, bytes(4)))
    meter.add(0.2, std(0x0C9, bytes(4)))
    meter.add(0.3, std(0x7FF, b""))
    (window,) = meter.flush()
    assert window["by_class"]["traction"]["frames"] == 1
    assert window["by_class"]["steering"]["frames"] == 1
    assert window["by_class"]["other"]["frames"] == 1


def test_frames_on_a_10ms_grid_fill_100ms_windows_evenly():
    # a simulated clock: two frames per 10 ms sample exactly on the grid, epoch time base
    meter = BusLoadMeter(500_000, windows=(0.1,), classify=classify, origin_s=1_700_000_000.0)
    closed = []
    for k in range(1000):
        t = 1_700_000_000.0 + k * 0.01
        closed += meter.add(t, std(0x100, bytes(8)))
        closed += meter.add(t, std(0x101, bytes(8)))
    assert len(closed) == 99
    assert {w["frames"] for w in closed} == {20}
