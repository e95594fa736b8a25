"""The worker plugin that warms every Dask worker of a sweep once
(:func:`hil.sweep.execute.warm_up`), also one that starts later. A module of
its own: importing distributed's plugin base costs ~0.5 s, which the serial
path does not pay."""
from __future__ import annotations

import gc
import signal
import sys
import threading
from typing import Any

from distributed.diagnostics.plugin import WorkerPlugin

from hil.sweep.execute import warm_up


class WarmWorker(WorkerPlugin):
    """:func:`~hil.sweep.execute.warm_up` in every worker when it starts.
    ``own_cluster`` (the sweep's local cluster, whose workers run nothing
    else): SIGINT ignored, Ctrl-C is the client's, which stops the cluster (a
    worker would print a traceback); python-can without asammdf/pandas (its
    MF4 support: no run logs MF4), a second less of start-up."""

    name = "hil-sweep-warm-up"

    def __init__(self, controllers: tuple[str, ...], engines: tuple[str, ...],
                 own_cluster: bool = False) -> None:
        self.controllers = tuple(controllers)
        self.engines = tuple(engines)
        self.own_cluster = own_cluster
        self.seconds: float | None = None

    def setup(self, worker: Any) -> None:
        if self.own_cluster:
            if threading.current_thread() is threading.main_thread():
                signal.signal(signal.SIGINT, signal.SIG_IGN)
            # an import of it raises ImportError (None in sys.modules is the documented
            # import blocker; typeshed types the values as modules only)
            sys.modules.setdefault("asammdf", None)  # type: ignore[arg-type]
        self.seconds = warm_up(self.controllers, self.engines)
        # what the worker holds now (distributed, the imports: ~150,000 objects)
        # lives as long as the worker: out of every later collection's scan,
        # as the serial path does for its runs (hil.sweep.execute.frozen_heap)
        gc.collect()
        gc.freeze()


def warm_workers(client, controllers: tuple[str, ...], engines: tuple[str, ...],
                 own_cluster: bool) -> dict[str, float]:
    """Register the plugin (it runs on every worker now and on later ones);
    returns each worker's warm-up seconds."""
    client.register_plugin(WarmWorker(controllers, engines, own_cluster))

    def seconds(dask_worker) -> float:
        return dask_worker.plugins[WarmWorker.name].seconds

    return client.run(seconds)
