"""A bench process for the Zenoh tests: an embedded ``hil run`` (plant,
controller, recorder on a private virtual bus) with the Zenoh part (bridge
+ controller ZenohSink) — the virtual bus is in-process only, so the bridge
runs inside the bench's process, as in ``hil run --zenoh``.

    python zenoh_bench_harness.py ENDPOINT VEHICLE RUN_DIR DURATION_S [--realtime] [--car NAME]

With ``--car NAME`` the bench is the chain (controller, gateway, car emulator:
``hil run --car``), embedded on the simulated clock.

Waits (up to 20 s) for a subscriber to <prefix>/<vehicle>/state before the
plant starts, prints one JSON line with the run info when done.
"""
from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

from hil.runner.chain import run_chain
from hil.runner.embedded import run_embedded
from hil.runner.options import RunOptions
from hil.telemetry.config import ZenohOptions
from hil.telemetry.keys import KeySpace
from hil.telemetry.runpart import make_part_factory


def main() -> int:
    logging.basicConfig(level=logging.WARNING)
    endpoint, vehicle, run_dir, duration = sys.argv[1:5]
    realtime = "--realtime" in sys.argv[5:]
    car = sys.argv[sys.argv.index("--car") + 1] if "--car" in sys.argv[5:] else None
    keys = KeySpace("hil", vehicle)
    part = make_part_factory(keys, ZenohOptions(connect=(endpoint,)),
                             lossless=not realtime, wait_subscriber_s=20.0)
    options = RunOptions(scenario="round", controller="et-acc", run_dir=Path(run_dir),
                         duration_s=float(duration), realtime=realtime, parts=(part,),
                         car=car)
    info = run_chain(options) if car else run_embedded(options)
    print(json.dumps({"done": True, "fault": info.get("controller_fault"),
                      "wall_s": info.get("wall_s"),
                      "log_time_offset_s": info.get("log_time_offset_s")}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
