"""Per-ID counters stay bounded whatever the bus carries (issue 20, item 4:
200,000 extended IDs gave every node 200,003 counters and a 3.26 MB summary)."""
from __future__ import annotations

import json

import can

from hil.common.idcounts import DEFAULT_DISTINCT_CAP, DEFAULT_SPARE, IdCounts
from hil.common.port import BusPort


def test_known_ids_exact_the_rest_one_bucket_with_a_capped_distinct_count() -> None:
    counts = IdCounts(known={0x0C8, 0x100}, spare=2, distinct_cap=100)
    for k in range(1000):
        counts.add(0x1000 + k)  # 1000 foreign IDs, once each
        counts.add(0x0C8)
    counts.add(0x100, 5)
    assert counts[0x0C8] == 1000 and counts[0x100] == 5
    assert len(counts) == 4  # the two known + the two spare
    assert counts.other_frames == 998 and counts.total == 1000 + 5 + 1000
    assert counts.other_summary() == {"frames": 998, "distinct_ids": 100,
                                      "distinct_ids_capped": True}


class _FloodBus(can.BusABC):
    """Receives ``ids`` extended frames, one per ID, then nothing."""

    def __init__(self, ids: int) -> None:
        self._ids = iter(range(ids))
        self.channel_info = "flood"
        super().__init__(channel="flood")

    def _recv_internal(self, timeout):
        n = next(self._ids, None)
        if n is None:
            return None, False
        return can.Message(arbitration_id=0x100000 + n, is_extended_id=True, data=b""), False

    def send(self, msg, timeout=None) -> None:
        pass


def test_a_port_flooded_by_200000_ids_keeps_a_bounded_summary() -> None:
    from hil.common.codec import Codec

    codec = Codec()
    port = BusPort(_FloodBus(200_000), "plant", realtime=False)
    port.know(codec.frame_id(n) for n in codec.message_names)
    assert sum(1 for _ in port.receive(0.0)) == 200_000
    assert len(port.received) == DEFAULT_SPARE  # the first foreign IDs, then the bucket
    summary = port.summary()
    assert summary["frames_received_other"] == {
        "frames": 200_000 - DEFAULT_SPARE, "distinct_ids": DEFAULT_DISTINCT_CAP,
        "distinct_ids_capped": True}
    assert len(json.dumps(summary)) < 10_000  # was 3.26 MB


def test_the_recorder_and_the_meter_bucket_a_flood_too(tmp_path) -> None:
    from hil.busload.meter import MAX_IDS_PER_WINDOW, BusLoadMeter
    from hil.common.recorder import BusRecorder

    recorder = BusRecorder(_FloodBus(20_000), tmp_path / "flood.log")
    recorder.poll()
    recorder.stop()
    summary = recorder.summary()
    assert summary["frames"] == 20_000 and len(summary["frames_by_id"]) == DEFAULT_SPARE
    assert summary["frames_other"]["frames"] == 20_000 - DEFAULT_SPARE
    meter = BusLoadMeter(500_000, windows=(0.1,))
    for k in range(5_000):
        meter.add(0.001 * k / 100, can.Message(arbitration_id=0x100000 + k, is_extended_id=True,
                                               data=b""))
    window = meter.add(1.0, can.Message(arbitration_id=0x100, data=bytes(8),
                                        is_extended_id=False))[0]
    assert window["frames"] == 5_000
    assert len(window["by_id"]) == MAX_IDS_PER_WINDOW + 1
    assert window["by_id"]["other"]["frames"] == 5_000 - MAX_IDS_PER_WINDOW
