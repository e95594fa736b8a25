"""Reading CAN logs that may be cut or damaged (``hil busload``, ``hil bridge --replay``).

A log whose writer was killed, or that was cut while being copied, must be
reported as *truncated*, never analysed as a shorter clean run; a file that
is not a log must be one clear error, never a traceback. python-can's readers
do neither: on a BLF whose object stream ends mid-object, or an ASC without
its ``End TriggerBlock``, they yield the frames they have and stop; on random
bytes they raise whatever their parser hits (``BLFParseError``,
``struct.error``, ``UnicodeDecodeError``, ``ValueError``).

:func:`check_complete` decides from the file alone, per format:

* candump ``.log``: every line ends with a newline; a last line without one
  was cut. (A log cut exactly at a line end cannot be told from a shorter
  log: the format has no footer.)
* ``.asc``: the last non-empty line is ``End TriggerBlock``.
* ``.blf``: the header's file size is the file's size (python-can's writer
  and Vector's write it when they close the file; a writer that was killed
  leaves the header's own size there), every object fits in the file, every
  zlib container is a complete stream of the size its header states, and the
  object stream inside the containers ends at an object boundary.
* other formats (``.csv``, ``.trc``, ``.mf4``, ...): no check of their own;
  a ``.gz`` log's end-of-stream marker is checked by ``gzip`` while reading.

:func:`iter_log` checks, then yields python-can's messages, turning any
parser failure into :class:`LogFileError` naming the file and the frame.
"""
from __future__ import annotations

import re
import struct
import zlib
from collections.abc import Generator
from pathlib import Path
from typing import Any

from hil.common.errors import InputError

# BLF layout (Vector binlog): file header "LOGG", then objects "LOBJ"
_BLF_HEAD = struct.Struct("<4sL")  # signature, header size
_BLF_SIZES = struct.Struct("<QQL")  # file size, uncompressed size, object count (offset 16)
_OBJ_BASE = struct.Struct("<4sHHLL")  # signature, header size, version, object size, type
_CONTAINER = struct.Struct("<H6xL4x")  # compression method, uncompressed size
_LOG_CONTAINER = 10
_NO_COMPRESSION, _ZLIB_DEFLATE = 0, 2


_FORMAT_NAMES = {"log": "candump", "asc": "ASC", "blf": "BLF"}


class LogFileError(InputError):
    """A log that cannot be read: not a log of its format, or damaged."""


class LogTruncatedError(LogFileError):
    """A log that was cut (or never closed by its writer)."""


def log_format(path: str | Path) -> str:
    """The format python-can's ``LogReader`` picks (the suffix, without .gz)."""
    suffixes = [s.lower() for s in Path(path).suffixes]
    if suffixes and suffixes[-1] == ".gz":
        suffixes.pop()
    return suffixes[-1].lstrip(".") if suffixes else ""


def check_complete(path: str | Path) -> None:
    """Raise :class:`LogTruncatedError` / :class:`LogFileError` if the log is
    cut or structurally damaged (see the module docstring); formats without
    a check pass."""
    path = Path(path)
    if Path(path).suffix.lower() == ".gz":
        return  # gzip checks its own end marker while reading (EOFError)
    kind = log_format(path)
    if kind == "log":
        check_candump_complete(path)
    elif kind == "asc":
        _check_asc(path)
    elif kind == "blf":
        _check_blf(path)


def _last_line(data: bytes) -> str:
    return data.rsplit(b"\n", 1)[-1][:60].decode("ascii", "replace")


def candump_truncation(data: bytes, path: str | Path) -> LogTruncatedError | None:
    """The error for candump bytes whose last line has no newline, else None."""
    if not data or data.endswith(b"\n"):
        return None
    line = data.count(b"\n") + 1
    return LogTruncatedError(
        f"{path}: truncated: line {line} has no line end, the log was cut while being "
        f"written ({_last_line(data)!r}); the {line - 1} lines before it are complete "
        f"(head -n {line - 1} keeps them)")


_CANDUMP_LINE = re.compile(rb"^\(\d+(\.\d*)?\)\s+\S+\s+[0-9A-Fa-f]+#")


def check_candump_head(data: bytes, path: str | Path) -> None:
    """The first line that is not blank or a ``#`` comment is a candump line."""
    for line in data[:4096].split(b"\n")[:50]:
        stripped = line.strip()
        if not stripped or stripped.startswith(b"#"):
            continue
        if not _CANDUMP_LINE.match(stripped):
            raise LogFileError(f"{path}: not a candump log: its first line is "
                               f"{stripped[:60].decode('ascii', 'replace')!r}")
        return


def check_candump_complete(path: Path) -> None:
    size = path.stat().st_size
    if size == 0:
        return
    with path.open("rb") as handle:
        check_candump_head(handle.read(4096), path)
        handle.seek(size - 1)
        if handle.read(1) == b"\n":
            return
        handle.seek(0)
        data = handle.read()
    error = candump_truncation(data, path)
    if error is not None:
        raise error


def _check_asc(path: Path) -> None:
    size = path.stat().st_size
    with path.open("rb") as handle:
        head = handle.read(4096)
        handle.seek(max(0, size - 4096))
        tail = handle.read()
    try:
        head.decode("utf-8")
    except UnicodeDecodeError as exc:
        if exc.start < len(head) - 4:  # not a character cut by the 4 KiB boundary
            raise LogFileError(f"{path}: not an ASC log (byte {exc.start} is not text)") \
                from None
    first = next((line.strip() for line in head.splitlines()
                  if line.strip() and not line.strip().startswith(b"//")), b"")
    if not first.lower().startswith((b"date", b"base")):
        raise LogFileError(f"{path}: not an ASC log: it starts with "
                           f"{first[:60].decode('utf-8', 'replace')!r}, not 'date' or 'base'")
    lines = [line.strip() for line in tail.splitlines() if line.strip()]
    if not lines or lines[-1].lower() != b"end triggerblock":
        last = lines[-1][:60].decode("ascii", "replace") if lines else ""
        raise LogTruncatedError(
            f"{path}: truncated: no 'End TriggerBlock' at the end (the log was cut, or its "
            f"writer never closed it); last line {last!r}")


def _check_blf(path: Path) -> None:
    size = path.stat().st_size
    with path.open("rb") as handle:
        head = handle.read(_BLF_HEAD.size + 8 + _BLF_SIZES.size)
        if len(head) < len(b"LOGG") or head[:4] != b"LOGG":
            raise LogFileError(f"{path}: not a BLF file (no LOGG signature)")
        if len(head) < _BLF_HEAD.size + 8 + _BLF_SIZES.size:
            raise LogTruncatedError(f"{path}: truncated: the BLF file header is cut "
                                    f"({size} bytes)")
        _, header_size = _BLF_HEAD.unpack_from(head)
        file_size, _, _ = _BLF_SIZES.unpack_from(head, 16)
        if header_size < _BLF_HEAD.size + 8 + _BLF_SIZES.size or header_size > size:
            raise LogFileError(f"{path}: damaged BLF header (header size {header_size}, "
                               f"file {size} bytes)")
        if file_size == header_size and size > header_size:
            raise LogTruncatedError(
                f"{path}: truncated: the BLF writer never closed the file (its header still "
                f"says {file_size} bytes, the file has {size}); the last objects are missing")
        if file_size > size:
            raise LogTruncatedError(f"{path}: truncated: the BLF header says {file_size} "
                                    f"bytes, the file has {size}")
        handle.seek(header_size)
        _walk_blf_objects(handle, path, header_size, size)


def _walk_blf_objects(handle: Any, path: Path, offset: int, size: int) -> None:
    tail = b""  # inner object stream not yet complete (objects span containers)
    inner_objects = 0
    while True:
        base = handle.read(_OBJ_BASE.size)
        if not base:
            break
        if len(base) < _OBJ_BASE.size:
            raise LogTruncatedError(f"{path}: truncated: the object header at byte {offset} "
                                    f"is cut ({len(base)} of {_OBJ_BASE.size} bytes)")
        signature, _, _, obj_size, obj_type = _OBJ_BASE.unpack(base)
        if signature != b"LOBJ" or obj_size < _OBJ_BASE.size:
            raise LogFileError(f"{path}: damaged BLF: no object at byte {offset}")
        body = handle.read(obj_size - _OBJ_BASE.size)
        if len(body) < obj_size - _OBJ_BASE.size:
            raise LogTruncatedError(
                f"{path}: truncated: the object at byte {offset} has {obj_size} bytes, the "
                f"file ends after {len(body) + _OBJ_BASE.size}")
        handle.read(obj_size % 4)  # padding (absent after the last object: harmless)
        if obj_type == _LOG_CONTAINER:
            if len(body) < _CONTAINER.size:
                raise LogFileError(f"{path}: damaged BLF container at byte {offset}")
            method, expected = _CONTAINER.unpack_from(body)
            packed = body[_CONTAINER.size:]
            if method == _ZLIB_DEFLATE:
                inflater = zlib.decompressobj()
                try:
                    data = inflater.decompress(packed)
                except zlib.error as exc:
                    raise LogFileError(f"{path}: damaged BLF container at byte {offset}: "
                                       f"{exc}") from None
                if not inflater.eof:
                    raise LogTruncatedError(f"{path}: truncated: the compressed container "
                                            f"at byte {offset} is cut")
            elif method == _NO_COMPRESSION:
                data = packed
            else:
                data = b""  # unknown compression: python-can skips it too
                expected = 0
            if len(data) != expected:
                raise LogFileError(f"{path}: damaged BLF container at byte {offset}: "
                                   f"{len(data)} bytes, its header says {expected}")
            tail, count = _inner_objects(tail + data, path, offset)
            inner_objects += count
        offset += obj_size + obj_size % 4
    if tail.strip(b"\0"):
        raise LogTruncatedError(
            f"{path}: truncated: the object stream ends in the middle of an object "
            f"({len(tail)} bytes of it; {inner_objects} complete objects before)")


def _inner_objects(data: bytes, path: Path, offset: int) -> tuple[bytes, int]:
    """Walk the complete objects of the inner stream; return the incomplete
    rest and the number of complete objects."""
    pos = 0
    count = 0
    n = len(data)
    while pos < n:
        found = data.find(b"LOBJ", pos, pos + 8)  # objects are padded to 4 (or 8) bytes
        if found < 0:
            if n - pos < 8:
                break  # padding, or the start of an object in the next container
            raise LogFileError(f"{path}: damaged BLF: no object in the container at byte "
                               f"{offset}")
        if found + _OBJ_BASE.size > n:
            pos = found
            break
        obj_size = _OBJ_BASE.unpack_from(data, found)[3]
        if obj_size < _OBJ_BASE.size:
            raise LogFileError(f"{path}: damaged BLF: object of {obj_size} bytes in the "
                               f"container at byte {offset}")
        if found + obj_size > n:
            pos = found
            break
        pos = found + obj_size
        count += 1
    return data[pos:], count


def iter_log(path: str | Path, check: bool = True) -> Generator[Any, None, None]:
    """python-can's messages of the log at ``path`` (``can.LogReader``), after
    :func:`check_complete` (unless ``check`` is false); any failure of the
    reader is a :class:`LogFileError` naming the file and the frame."""
    import can

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"bus log not found: {path}")
    if check:
        check_complete(path)
    kind = _FORMAT_NAMES.get(log_format(path), log_format(path).upper() or "?")
    try:
        reader = can.LogReader(str(path))
    except NotImplementedError as exc:  # python-can: the format's package is missing
        raise LogFileError(f"{path}: cannot read this format here ({exc}); MF4 needs "
                           "pip install asammdf") from None
    except Exception as exc:  # noqa: BLE001 - any parser failure on foreign bytes
        raise LogFileError(f"{path}: not a readable {kind} log: {_why(exc)}") from None
    index = 0
    try:
        iterator = iter(reader)
        while True:
            try:
                msg = next(iterator)
            except StopIteration:
                break
            except EOFError as exc:  # gzip: the compressed stream was cut
                raise LogTruncatedError(f"{path}: truncated after {index} frames: "
                                        f"{_why(exc)}") from None
            except Exception as exc:  # noqa: BLE001 - any parser failure on bad bytes
                raise LogFileError(f"{path}: not a valid {kind} log at frame {index}: "
                                   f"{_why(exc)}") from None
            index += 1
            yield msg
    finally:
        stop = getattr(reader, "stop", None)
        if stop is not None:
            try:
                stop()
            except Exception:  # noqa: BLE001 - closing a broken file: nothing to add
                pass


def _why(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return text.splitlines()[0][:200]

