"""Bus load on the wire: exact/worst/no-stuffing CAN frame lengths, a windowed
meter (live listener, Zenoh bridge), offline analysis of any python-can log,
reports (Markdown + PNG + JSON) and the cross-check with can-utils canbusload.

Main entry points::

    from hil.busload import BusLoadMeter, frame_length, write_run_report
    meter = BusLoadMeter(500_000)                     # 100 ms and 1 s windows
    closed = meter.add(msg.timestamp, msg)            # list of window summaries (dicts)
    write_run_report(run_dir, 500_000, compare_dir)   # run_dir/busload.md (+ .json, PNGs)
"""
from hil.common.framelen import FrameLengthError, frame_length, message_length

from .meter import BusLoadMeter

__all__ = ["BusLoadMeter", "FrameLengthError", "frame_length", "message_length",
           "write_run_report"]


def write_run_report(run_dir, bitrate, compare_dir=None, **kwargs):
    """See :func:`hil.busload.report.write_run_report` (imported lazily: matplotlib)."""
    from .report import write_run_report as _write_run_report

    return _write_run_report(run_dir, bitrate, compare_dir, **kwargs)
