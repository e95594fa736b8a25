"""canbusload output parser and the cross-check against our 1 s windows."""
from __future__ import annotations

import pytest

from hil.busload.canbusload import (
    CanbusloadFormatError,
    compare_with_canbusload,
    format_comparison,
    parse_canbusload,
)
from hil.busload.canbusload import simulate_canbusload_output as simulated_canbusload
from hil.busload.offline import FrameTable, analyse
from hil.busload.synthetic import synthetic_run

# can-utils 2020.11-style output: " %*s@%-*d %5d %7d %6d %3d%%", -t header with the mode
OLD_FORMAT = """\
canbusload 2026-12-13 03:10:01 (exact bitstuffing)
 vcan0@500000   210   23521  13280   4%

canbusload 2026-12-13 03:10:02 (exact bitstuffing)
 vcan0@500000   221   24986  14032   4%

"""

# 2024+ style: abbreviated bitrate, extra "bits at data bitrate" column, bargraph, colour
NEW_FORMAT = (
    "canbusload 2024-08-08 16:30:05 (worst case bitstuffing)\n"
    "\x1b[34m can0@100k      192   21980    9136       0  21% |TTTT................|\x1b[0m\n"
    "\x1b[31m can1@500k/2M  2651  475500  234448  131825  74% |XXXXXXXXXXXXXX......|\x1b[0m\n"
    "\n"
)


def test_parse_old_format_with_timestamps():
    samples = parse_canbusload(OLD_FORMAT)
    assert [(s.index, s.interface, s.bitrate, s.frames, s.bits, s.payload_bits, s.percent)
            for s in samples] == [(0, "vcan0", 500000, 210, 23521, 13280, 4),
                                  (1, "vcan0", 500000, 221, 24986, 14032, 4)]
    assert samples[0].time == "2026-12-13 03:10:01"
    assert samples[1].mode == "exact bitstuffing"


def test_parse_new_format_colour_bargraph_and_abbreviated_bitrates():
    samples = parse_canbusload(NEW_FORMAT)
    assert [(s.interface, s.bitrate, s.frames, s.bits, s.percent) for s in samples] == [
        ("can0", 100_000, 192, 21980, 21), ("can1", 500_000, 2651, 475500, 74)]
    assert all(s.index == 0 for s in samples)


def test_parse_without_timestamps_counts_blocks_by_blank_lines():
    text = " vcan0@500000     0       0      0   0%\n\n vcan0@500000    10    1110    640   0%\n\n"
    samples = parse_canbusload(text)
    assert [s.index for s in samples] == [0, 1] and samples[0].time is None


def test_unknown_line_is_an_error():
    with pytest.raises(CanbusloadFormatError, match="line 2"):
        parse_canbusload(" vcan0@500000  1 2 3 0%\nsocket: Address family not supported\n")


@pytest.mark.parametrize("phase_s", [0.0, 0.37, 0.93])
def test_agreement_with_simulated_canbusload(phase_s):
    messages = synthetic_run(duration_s=12.0, trigger_mode="periodic", seed=3)
    ours = analyse(FrameTable.from_messages(messages), 500_000).window_summaries(1.0)
    report = compare_with_canbusload(simulated_canbusload(messages, 500_000, phase_s), ours)
    assert report["within_tolerance"], format_comparison(report)
    assert len(report["pairs"]) >= 8
    assert report["max_abs_diff_points"] <= 1
    assert report["warnings"] == []
    if phase_s == 0.0:  # same window phase: same frames, same exact bits
        assert all(p["bits_ours"] == p["bits_canbusload"] for p in report["pairs"])


def test_disagreement_is_reported():
    messages = synthetic_run(duration_s=8.0, trigger_mode="periodic", seed=4)
    ours = analyse(FrameTable.from_messages(messages), 500_000).window_summaries(1.0)
    text = simulated_canbusload(messages, 500_000, 0.2, percent_bias=3,
                                mode="worst case bitstuffing")
    report = compare_with_canbusload(text, ours)
    assert not report["within_tolerance"]
    assert report["max_abs_diff_points"] >= 3
    assert any("not in exact mode" in w for w in report["warnings"])
    assert "DISAGREE" in format_comparison(report)


def test_too_short_capture_cannot_agree():
    report = compare_with_canbusload(OLD_FORMAT, [{"frames": 210, "bits": 23521}])
    assert not report["within_tolerance"] and report["warnings"]


def test_log_comparison_percent_and_bit_exact():
    from hil.busload.canbusload import compare_log_with_canbusload

    messages = synthetic_run(duration_s=10.0, trigger_mode="event", seed=5)
    text = simulated_canbusload(messages, 500_000, phase_s=0.4321)
    report = compare_log_with_canbusload(text, FrameTable.from_messages(messages))
    assert report["within_tolerance"] and report["max_abs_diff_points"] == 0
    assert report["phase_s"] is not None
    # canbusload's seconds as runs of the log's frames: every busy second bit-exact
    seq = report["sequence"]
    assert seq["offset"] == 0 and seq["seconds"] >= 10
    assert seq["bit_exact_seconds"] == seq["seconds"]
    assert seq["frames_canbusload"] == seq["frames_log"] == len(messages)


def test_frame_sequence_match_is_bit_exact_despite_drifting_seconds():
    from hil.busload.canbusload import match_frame_sequence

    messages = synthetic_run(duration_s=8.0, trigger_mode="event", seed=6)
    # canbusload's seconds drift: each "second" here lasts 1.013 s
    start = messages[0].timestamp - 0.3
    blocks: dict[int, list] = {}
    for m in messages:
        blocks.setdefault(int((m.timestamp - start) // 1.013), []).append(m)
    from hil.common.framelen import message_length
    text = "".join(f" vcan0@500000 {len(blocks.get(k, [])):5d} "
                   f"{sum(message_length(m) for m in blocks.get(k, [])):7d}      0   0%\n\n"
                   for k in range(max(blocks) + 1))
    table = FrameTable.from_messages(messages)
    result = match_frame_sequence(text, table)
    assert result["offset"] == 0
    assert result["seconds"] == len(blocks) and result["bit_exact_seconds"] == len(blocks)
    # a log missing its first frame no longer matches at offset 0, but the rest does
    shifted = match_frame_sequence(text, FrameTable.from_messages(messages[1:]))
    assert shifted["offset"] == -1 and shifted["bit_exact_seconds"] == len(blocks) - 1
    # wrong bits are found, second by second
    wrong = text.replace(" vcan0@500000", " vcan0@500000", 1)
    first_bits = str(sum(message_length(m) for m in blocks[0]))
    wrong = wrong.replace(first_bits, str(int(first_bits) + 1), 1)
    assert match_frame_sequence(wrong, table)["bit_exact_seconds"] == len(blocks) - 1
