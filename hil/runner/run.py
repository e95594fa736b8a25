"""The one entry of a run: :func:`run` chooses the engine for the options and
runs it (``hil run``, ``hil timing``, the sweeps and the tests all come here).

* python-can's ``virtual`` bus (or none given): the embedded run, one
  simulated clock (``options.engine="threads"``: plant and controller threads
  at 1x); with a car, the embedded chain;
* any other bus (SocketCAN, ``udp_multicast`` in a private network
  namespace): the node processes; with a car, the chain as processes.

Before anything runs: the engine's refusals (:mod:`hil.runner.options`) and
the car emulator's rule (test buses only).
"""
from __future__ import annotations

from typing import Any

from hil.runner.options import OptionRefused, RunOptions

ENGINES = ("embedded", "threads", "processes")


def _in_process(options: RunOptions) -> bool:
    return (options.bus_config or {}).get("interface", "virtual") in (None, "virtual")


def choose_engine(options: RunOptions) -> str:
    """``embedded``, ``threads``, ``processes`` or ``chain`` (the embedded chain)."""
    engine = options.engine
    if engine is not None and engine not in ENGINES:
        raise OptionRefused(f"engine {engine!r}: one of {', '.join(ENGINES)}")
    interface = (options.bus_config or {}).get("interface")
    if engine is None:
        engine = "embedded" if _in_process(options) else "processes"
    elif engine in ("embedded", "threads") and not _in_process(options):
        raise OptionRefused(f"the {engine} run is on python-can's virtual bus, in this process; "
                            f"a {interface} bus runs the nodes as processes")
    elif engine == "processes" and _in_process(options):
        raise OptionRefused("the virtual bus is in-process only: node processes need a bus "
                            "between processes (socketcan, or udp_multicast in a private "
                            "network namespace)")
    if options.car and engine == "embedded":
        return "chain"
    return engine


def check_car_buses(options: RunOptions) -> None:
    """A run with a car includes the car emulator: test buses only. On a real car
    the gateway and the controller run on their own (docs/vehicle.md)."""
    from hil.common.bus import BusConfigError, is_test_bus

    for config in (options.car_bus_config, options.adas_bus_config):
        if config and not is_test_bus(config.get("interface"), config.get("channel")):
            raise BusConfigError(
                f"hil run --car emulates the car, on test buses only (virtual or vcan*), not "
                f"{config.get('interface')}:{config.get('channel')}; on a real car run "
                "'hil gateway --arm' and 'hil controller' (docs/vehicle.md)")


def run(options: RunOptions) -> dict[str, Any]:
    """Run ``options`` with the engine :func:`choose_engine` picks; returns the run
    info (run.json's content; the nodes' files are in ``options.run_dir``)."""
    engine = choose_engine(options)
    if options.car:
        check_car_buses(options)
    if engine == "embedded":
        from hil.runner.embedded import run_embedded as start
    elif engine == "threads":
        from hil.runner.threads import run_threads as start
    elif engine == "chain":
        from hil.runner.chain import run_chain as start
    else:
        from hil.runner.processes import run_processes as start
    return start(options)
