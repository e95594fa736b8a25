"""MF4 (ASAM MDF 4) bus logs: written by the recorder (``hil run --log-format
mf4``, ``hil record --log-format mf4``), read back by ``can.LogReader`` and by
``hil busload``. Round trips compare every frame exactly: timestamp, ID,
ID type, flags, DLC and data."""
from __future__ import annotations

import json
import threading
import time
import uuid
from pathlib import Path

import can
import pytest

from hil.busload.offline import load_frames, read_log
from hil.cli import main
from hil.common.recorder import MF4_BLOCK, BusRecorder, LogFormatError, open_log_writer, run_time_s
from hil.common.runfolder import log_time_offset_of
from tests.waiting import wait_until

pytest.importorskip("asammdf")

pytestmark = pytest.mark.timeout(300)


def _key(msg: can.Message) -> tuple:
    return (msg.timestamp, msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame,
            msg.is_error_frame, msg.is_fd, msg.dlc, bytes(msg.data))


def _frames(t0: float) -> list[can.Message]:
    """More than one block of data frames of every length, plus an extended-ID,
    a remote, an error and an FD frame in the middle (through python-can's own
    per-frame path), strictly increasing timestamps."""
    msgs = []
    n = MF4_BLOCK + 1500
    for i in range(n):
        t = t0 + i * 0.001 + (i % 7) * 1e-7
        msgs.append(can.Message(timestamp=t, arbitration_id=0x0C8 + i % 9, is_extended_id=False,
                                data=bytes((i + j) & 0xFF for j in range(i % 9)),
                                channel="virtual0"))
        if i == 3000:
            t += 0.0002
            msgs.append(can.Message(timestamp=t, arbitration_id=0x18FF00C8, is_extended_id=True,
                                    data=b"\x01\x02\x03", channel="virtual0"))
            msgs.append(can.Message(timestamp=t + 0.0001, arbitration_id=0x0C9, dlc=8,
                                    is_remote_frame=True, is_extended_id=False,
                                    channel="virtual0"))
            msgs.append(can.Message(timestamp=t + 0.0002, arbitration_id=0x20,
                                    is_error_frame=True, is_extended_id=False,
                                    channel="virtual0"))
            msgs.append(can.Message(timestamp=t + 0.0003, arbitration_id=0x123, is_fd=True,
                                    data=bytes(range(12)), is_extended_id=False,
                                    channel="virtual0"))
    return msgs


@pytest.mark.parametrize("t0", [0.0, 1797132670.123456], ids=["simulated-clock", "wall-clock"])
def test_mf4_writer_round_trips_every_frame_exactly(tmp_path: Path, t0: float) -> None:
    msgs = _frames(t0)
    path = tmp_path / "bus.mf4"
    writer = open_log_writer(path)
    for msg in msgs:
        writer.on_message_received(msg)
    writer.stop()
    back = list(can.LogReader(str(path)))
    assert len(back) == len(msgs)
    assert [_key(m) for m in back] == [_key(m) for m in msgs]

    from asammdf import MDF

    mdf = MDF(str(path))
    try:  # the file's start time: the whole second of the first frame (module doc)
        assert mdf.header.start_time.timestamp() == float(int(t0))
    finally:
        mdf.close()


def test_python_can_default_mf4_writer_is_not_exact_on_the_simulated_clock(tmp_path) -> None:
    """Why the recorder rebases the start time: python-can's own writer stores
    times relative to the moment it was created, and frames at 0..6 s come back
    off by up to a float64 step at 1.8e9 s (2.4e-7 s)."""
    msgs = [can.Message(timestamp=k * 0.001 + 1e-6 * (k % 3), arbitration_id=0x100,
                        data=bytes(8), is_extended_id=False) for k in range(2000)]
    with can.Logger(str(tmp_path / "x.mf4")) as writer:
        for msg in msgs:
            writer.on_message_received(msg)
    back = list(can.LogReader(str(tmp_path / "x.mf4")))
    errors = [abs(a.timestamp - b.timestamp) for a, b in zip(msgs, back)]
    assert len(back) == len(msgs)
    assert max(errors) > 0.0  # sensitive: the default writer does lose the timestamps
    assert max(errors) <= 2.0 ** -22  # ulp(1.8e9 s) = 2.4e-7 s: one rounding each way


def test_embedded_run_with_mf4_log_equals_the_candump_run(tmp_path: Path) -> None:
    """The same deterministic run written as bus.log and as bus.mf4: the same
    frames, and ``hil busload`` gives the same figures from both."""
    dirs = {}
    for fmt in ("log", "mf4"):
        run_dir = tmp_path / fmt
        # E2E only: an authenticated run draws its key, so its MAC bytes differ
        assert main(["run", "--scenario", "round", "--duration", "4", "--no-plots",
                     "--no-busload", "--log-format", fmt, "--out", str(run_dir),
                     "--no-secoc"]) == 0
        dirs[fmt] = run_dir
    log_frames = list(can.LogReader(str(dirs["log"] / "bus.log")))
    mf4_frames = list(can.LogReader(str(dirs["mf4"] / "bus.mf4")))
    recorded = json.loads((dirs["mf4"] / "recorder_summary.json").read_text())["frames"]
    assert len(mf4_frames) == len(log_frames) == recorded > 1000
    # candump text keeps 6 decimals ("%.6f"); MF4 keeps the float64 itself; both are
    # epoch times, offset + t (the runs started at their own wall seconds)
    offsets = {fmt: log_time_offset_of(dirs[fmt]) for fmt in dirs}
    assert all(value is not None and value > 1.7e9 for value in offsets.values())
    assert [(run_time_s(m.timestamp, offsets["mf4"]), *_key(m)[1:]) for m in mf4_frames] == \
        [(run_time_s(m.timestamp, offsets["log"]), *_key(m)[1:]) for m in log_frames]
    # the first frame (t = 0) is at the offset itself, in both formats
    assert (mf4_frames[0].timestamp, log_frames[0].timestamp) == (offsets["mf4"], offsets["log"])
    table_log, table_mf4 = load_frames(dirs["log"] / "bus.log"), read_log(dirs["mf4"] / "bus.mf4")
    for column in ("arbitration_id", "is_extended", "is_remote", "dlc", "data"):
        assert (getattr(table_log, column) == getattr(table_mf4, column)).all(), column

    reports = {}
    for fmt in ("log", "mf4"):
        out = tmp_path / f"{fmt}.json"
        assert main(["busload", str(dirs[fmt] / f"bus.{fmt}"), "--json", str(out)]) == 0
        reports[fmt] = json.loads(out.read_text())
    assert reports["mf4"]["source"].endswith("bus.mf4")
    for doc in reports.values():
        doc.pop("source")
    assert reports["log"]["total"]["frames"] == len(log_frames)
    # every count is the same; times and loads agree to the candump's 1 µs rounding
    assert _counts(reports["log"]) == _counts(reports["mf4"])
    assert reports["log"]["duration_s"] == pytest.approx(reports["mf4"]["duration_s"], abs=1e-6)


def _counts(doc: dict) -> dict:
    """The frame and bit counts of a ``hil busload --json`` document."""
    return {"total": (doc["total"]["frames"], doc["total"]["bits"]),
            "by_id": {k: (v["frames"], v["bits"]) for k, v in doc["by_id"].items()},
            "by_class": {k: (v["frames"], v["bits"]) for k, v in doc["by_class"].items()},
            "tst": doc["tst"], "error_frames": doc["error_frames"],
            "windows": {w: (v["frames"], v["bits"]) for w, v in doc["windows"].items()}}


def test_hil_run_cli_writes_mf4_and_its_busload_report(tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert main(["run", "--scenario", "round", "--duration", "2", "--no-plots",
                 "--log-format", "mf4", "--out", str(out)]) == 0
    frames = list(can.LogReader(str(out / "bus.mf4")))
    summary = json.loads((out / "recorder_summary.json").read_text())
    assert len(frames) == summary["frames"] > 0
    counts: dict[str, int] = {}
    for msg in frames:
        key = f"0x{msg.arbitration_id:03X}"
        counts[key] = counts.get(key, 0) + 1
    assert counts == summary["frames_by_id"]
    report = json.loads((out / "busload.json").read_text())  # the run's bus-load report
    assert report["total"]["frames"] == len(frames)


@pytest.mark.parametrize("suffix", [".mf4", ".blf"])
def test_recorder_notifier_writes_the_log(tmp_path: Path, suffix: str) -> None:
    """The path ``hil record`` takes (a can.Notifier thread), into MF4 (and BLF,
    whose writer fails when stopped twice)."""
    # a name that ends in a letter: python-can's BLF writer takes a channel
    # name's trailing digits as its (16-bit) channel number, and a random hex
    # tail of five or more digits overflowed it (the test failed ~5 % of runs)
    channel = f"mf4-{uuid.uuid4().hex[:8]}-x"
    rx = can.Bus(interface="virtual", channel=channel)
    tx = can.Bus(interface="virtual", channel=channel)
    try:
        recorder = BusRecorder(rx, tmp_path / f"rec{suffix}")
        recorder.start_notifier()
        sent = [can.Message(arbitration_id=0x100 + k % 3, data=bytes([k & 0xFF] * (k % 9)),
                            is_extended_id=False) for k in range(500)]
        for msg in sent:
            tx.send(msg)
        assert wait_until(lambda: recorder.summary()["frames"] >= len(sent), 30.0)
        recorder.stop()
    finally:
        rx.shutdown()
        tx.shutdown()
    back = list(can.LogReader(str(tmp_path / f"rec{suffix}")))
    assert [(m.arbitration_id, bytes(m.data)) for m in back] == \
        [(m.arbitration_id, bytes(m.data)) for m in sent]
    stamps = [m.timestamp for m in back]
    assert stamps == sorted(stamps) and abs(stamps[0] - time.time()) < 600  # wall clock


def test_hil_record_cli_log_format_mf4(tmp_path: Path) -> None:
    """``hil record`` in this thread (it installs signal handlers); a sender thread
    waits for its ready file, then sends 50 frames within its 4 s."""
    channel = f"rec-{uuid.uuid4().hex[:8]}"
    ready = tmp_path / "ready"
    out = tmp_path / "bus.mf4"
    sent: list[int] = []

    def send() -> None:
        wait_until(ready.exists, 30.0)
        tx = can.Bus(interface="virtual", channel=channel)
        try:
            for k in range(50):
                tx.send(can.Message(arbitration_id=0x0C8, data=bytes([k]), is_extended_id=False))
                sent.append(k)
        finally:
            tx.shutdown()

    sender = threading.Thread(target=send)
    sender.start()
    code = main(["record", "-i", "virtual", "-c", channel, "--log-format", "mf4",
                 "--out", str(out), "--duration", "4", "--ready-file", str(ready)])
    sender.join(30)
    assert code == 0 and len(sent) == 50
    assert [bytes(m.data) for m in can.LogReader(str(out))] == [bytes([k]) for k in range(50)]


def test_hil_record_refuses_a_suffix_that_is_not_the_format(tmp_path, capsys) -> None:
    code = main(["record", "-i", "virtual", "-c", "x", "--log-format", "mf4",
                 "--out", str(tmp_path / "bus.log"), "--duration", "0.1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert "does not end in .mf4" in err[0] and not (tmp_path / "bus.log").exists()


def test_mf4_without_asammdf_is_a_clear_error(tmp_path: Path, monkeypatch) -> None:
    from can.io import mf4

    with can.Logger(str(tmp_path / "ok.mf4")) as writer:  # a valid file to read
        writer.on_message_received(can.Message(timestamp=1.0, arbitration_id=1, data=b"x"))
    monkeypatch.setattr(mf4, "asammdf", None)
    with pytest.raises(LogFormatError, match="asammdf"):
        open_log_writer(tmp_path / "new.mf4")
    with pytest.raises(ValueError, match="asammdf"):
        read_log(tmp_path / "ok.mf4")
