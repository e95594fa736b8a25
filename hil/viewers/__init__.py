"""Where users look: runs and live telemetry in Foxglove.

* :mod:`hil.viewers.mcap_export` — a run folder (or a bus log) as an MCAP file:
  raw CAN frames, the DBC-decoded signals of every frame, the live bridge's
  topics, the controller's samples, internals and trigger events, events as
  ``foxglove.Log``, the metrics (``hil export``, ``hil run --mcap``).
* :mod:`hil.viewers.live` — a Foxglove WebSocket server fed by the Zenoh key
  space ``<prefix>/<vehicle>/...``; every sample is validated before it is
  forwarded (``hil foxglove``).
* :mod:`hil.viewers.layout` — the Foxglove layout shipped in ``deploy/foxglove/``.
* :mod:`hil.viewers.overview` — a PNG of the layout's plots from an MCAP file.

Channels of the file and of the live view share their names
(``/<prefix>/<vehicle>/<topic>``) and their payloads, so one layout serves
both. docs/viewers.md lists them.
"""
