"""``hil router``: a zenoh-python session in router mode (no separate zenohd).

Several benches (``hil bridge``, the controller's ZenohSink) and monitors
connect to it as clients. It listens on ``tcp/127.0.0.1:7447`` unless told
otherwise (``--listen``, ``--config deploy/zenoh/router.json5``); a wildcard
listen address is refused (docs/telemetry.md).
"""
from __future__ import annotations

import logging
import signal
import sys
import threading
import time
from typing import TextIO

from .config import ZenohOptions, build_config, describe

logger = logging.getLogger(__name__)


def run(options: ZenohOptions, duration_s: float | None = None,
        out: TextIO = sys.stdout) -> int:
    import zenoh

    zenoh.try_init_log_from_env()  # RUST_LOG=debug etc. shows zenoh's own log
    config = build_config(options, "router")
    stop = threading.Event()
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, lambda *_: stop.set())
    try:
        session = zenoh.open(config)
    except Exception as exc:  # noqa: BLE001 - e.g. port in use: say so, exit 1
        why = (str(exc).strip().splitlines() or [type(exc).__name__])[0].split(" at /")[0]
        print(f"hil router: cannot start ({describe(config)}): {why}", file=sys.stderr)
        return 1
    try:
        out.write(f"hil router {session.info.zid()} up: {describe(config)}\n")
        out.flush()
        start = time.monotonic()
        while not stop.is_set():
            if duration_s is not None and time.monotonic() - start >= duration_s:
                break
            stop.wait(0.2)
    finally:
        session.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0
