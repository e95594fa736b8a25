"""The recorder's stop keeps every frame the bus received before it: the
notifier's thread is stopped first and what it had not read yet is drained
(a threads run's bus.log missed the last 0x101 frame now and then)."""
from __future__ import annotations

import uuid

import can

from hil.common.recorder import BusRecorder


def test_stop_right_after_a_burst_logs_every_frame(tmp_path):
    channel = f"drain-{uuid.uuid4().hex[:8]}"
    with can.Bus(interface="virtual", channel=channel) as tx, \
            can.Bus(interface="virtual", channel=channel) as rx:
        recorder = BusRecorder(rx, tmp_path / "bus.log")
        recorder.start_notifier()
        for k in range(2000):
            tx.send(can.Message(arbitration_id=0x101, is_extended_id=False,
                                data=k.to_bytes(2, "little")))
        recorder.stop()  # at once: most of the burst is still queued on rx
        logged = [int.from_bytes(m.data, "little")
                  for m in can.LogReader(str(tmp_path / "bus.log"))]
    assert logged == list(range(2000))
    assert recorder.summary()["frames"] == 2000
