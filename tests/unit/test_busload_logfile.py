"""Cut and damaged logs (hil/busload/logfile.py): a truncated BLF, ASC or candump
log is reported as truncated, random bytes as not a log; nothing is ever
analysed as a shorter clean run, nothing raises anything else."""
from __future__ import annotations

import gzip
import random
import shutil
import struct

import can
import pytest

from hil.busload.logfile import LogFileError, LogTruncatedError, check_complete, iter_log
from hil.busload.offline import load_frames

N = 3000


def messages(n: int = N) -> list[can.Message]:
    return [can.Message(timestamp=1000.0 + 0.001 * k, arbitration_id=0x100 + k % 5,
                        is_extended_id=False, data=bytes([k % 256] * (1 + k % 8)),
                        channel="vcan0") for k in range(n)]


def write(path, msgs) -> bytes:
    with can.Logger(str(path)) as writer:
        for msg in msgs:
            writer.on_message_received(msg)
    return path.read_bytes()


@pytest.fixture(scope="module", params=["log", "asc", "blf"])
def good(request, tmp_path_factory):
    path = tmp_path_factory.mktemp("logs") / f"good.{request.param}"
    return path, write(path, messages())


def test_a_complete_log_passes(good) -> None:
    path, _ = good
    check_complete(path)
    assert sum(1 for _ in iter_log(path)) == N
    assert len(load_frames(path)) == N


@pytest.mark.parametrize("keep", [0.999, 0.9, 0.5, 0.1])
def test_a_cut_log_is_truncated_for_every_reader(good, keep, tmp_path) -> None:
    path, data = good
    cut = tmp_path / path.name
    cut.write_bytes(data[:int(len(data) * keep) + 1])
    if path.suffix == ".log" and cut.read_bytes().endswith(b"\n"):
        pytest.skip("cut exactly at a line end: a shorter candump log (no footer to miss)")
    for read in (check_complete, lambda p: list(iter_log(p)), load_frames,
                 lambda p: load_frames(p, fast=False)):
        with pytest.raises(LogTruncatedError, match="truncated"):
            read(cut)


def test_python_can_alone_would_read_a_cut_blf_and_asc_as_a_short_run(good, tmp_path) -> None:
    """Why the checks exist: python-can yields what it has and stops."""
    path, data = good
    if path.suffix == ".log":
        return
    cut = tmp_path / path.name
    cut.write_bytes(data[:len(data) // 2])
    assert 0 < sum(1 for _ in can.LogReader(str(cut))) < N


def test_candump_cut_inside_the_data_is_not_a_shorter_frame(tmp_path) -> None:
    data = write(tmp_path / "a.log", messages(50))
    cut = tmp_path / "cut.log"
    cut.write_bytes(data[:data.index(b"\n", 500) - 3])  # in the hex data of a frame
    line = data[:data.index(b"\n", 500)].count(b"\n") + 1
    with pytest.raises(LogTruncatedError, match=f"line {line} has no line end.*"
                       f"the {line - 1} lines before it are complete"):
        load_frames(cut)


def test_candump_cut_at_a_line_end_is_a_shorter_log(tmp_path) -> None:
    """The documented limit: candump has no footer, so nothing can tell."""
    data = write(tmp_path / "a.log", messages(100))
    cut = tmp_path / "cut.log"
    cut.write_bytes(b"".join(data.splitlines(keepends=True)[:40]))
    assert len(load_frames(cut)) == 40


def test_asc_without_its_end_is_truncated(tmp_path) -> None:
    data = write(tmp_path / "a.asc", messages(100))
    cut = tmp_path / "cut.asc"
    cut.write_bytes(data[:data.lower().rindex(b"end triggerblock")])  # cut at a line end
    with pytest.raises(LogTruncatedError, match="End TriggerBlock"):
        load_frames(cut)


def test_blf_of_a_killed_writer_is_truncated(tmp_path) -> None:
    """The writer flushed whole containers but never rewrote the header."""
    path = tmp_path / "live.blf"
    writer = can.BLFWriter(str(path))
    for msg in messages(20000):  # > one 128 kB container
        writer.on_message_received(msg)
    writer.file.flush()
    killed = tmp_path / "killed.blf"
    shutil.copy(path, killed)
    writer.stop()
    assert 0 < sum(1 for _ in can.LogReader(str(killed))) < 20000  # python-can: short run
    with pytest.raises(LogTruncatedError, match="never closed"):
        load_frames(killed)


def _patch_file_size(data: bytes, size: int) -> bytes:
    return data[:16] + struct.pack("<Q", size) + data[24:]


def test_blf_object_stream_cut_mid_object_with_a_consistent_header(tmp_path) -> None:
    """The header check alone is not all: a file cut and its header size
    rewritten (or damaged in place) is caught by the object walk."""
    data = write(tmp_path / "big.blf", messages(20000))
    # the second container starts after the first one: cut in it, and at its start
    first_size = struct.unpack_from("<L", data, 144 + 8)[0]
    second = 144 + first_size + first_size % 4
    assert data[second:second + 4] == b"LOBJ"
    for cut, message in ((second + 100, "object at byte"), (second, "middle of an object")):
        damaged = tmp_path / f"cut{cut}.blf"
        damaged.write_bytes(_patch_file_size(data[:cut], cut))
        with pytest.raises(LogTruncatedError, match=message):
            load_frames(damaged)
    # a container whose compressed stream is damaged in place
    broken = bytearray(data)
    broken[144 + 32:144 + 40] = b"\x00" * 8
    (tmp_path / "broken.blf").write_bytes(bytes(broken))
    with pytest.raises(LogFileError):
        load_frames(tmp_path / "broken.blf")


def test_gzip_log_cut_is_truncated(tmp_path) -> None:
    data = write(tmp_path / "a.log", messages(2000))
    packed = gzip.compress(data)
    (tmp_path / "cut.log.gz").write_bytes(packed[:len(packed) // 2])
    with pytest.raises(LogTruncatedError, match="truncated after"):
        list(iter_log(tmp_path / "cut.log.gz"))


@pytest.mark.parametrize("suffix", ["log", "asc", "blf", "csv", "trc"])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_random_bytes_are_not_a_log(tmp_path, suffix, seed) -> None:
    rng = random.Random(seed)
    path = tmp_path / f"noise.{suffix}"
    path.write_bytes(bytes(rng.getrandbits(8) for _ in range(5000)))
    with pytest.raises(LogFileError) as refused:
        load_frames(path)
    assert str(path) in str(refused.value)
    if suffix in ("log", "asc", "blf"):
        assert not isinstance(refused.value, LogTruncatedError)  # "not a log", not "cut"


def test_a_damaged_line_in_the_middle_names_it(tmp_path) -> None:
    data = write(tmp_path / "a.log", messages(100)).splitlines(keepends=True)
    data[50] = b"(1000.05) vcan0 1G3#00\n"
    (tmp_path / "bad.log").write_bytes(b"".join(data))
    with pytest.raises(ValueError, match=r"bad.log:51"):
        load_frames(tmp_path / "bad.log")
    with pytest.raises(LogFileError, match="at frame 50"):
        list(iter_log(tmp_path / "bad.log"))
