"""Where users look: runs and live telemetry in Foxglove.

* :mod:`hil.viewers.mcap_export` — a run folder (or a bus log) as an MCAP file:
  raw CAN frames, the DBC-decoded signals of every frame, the live bridge's
  topics, the controller's samples, internals and trigger events, events as
  ``foxglove.Log``, the metrics; a chain run's car buses (decoded with the
  car's opendbc DBC, :mod:`hil.viewers.dbcdecode`) and ground truth
  (``hil export``, ``hil run --mcap``).
* :mod:`hil.viewers.scene` — the vehicle, the truth, the reference and their
  paths on Foxglove's 3D panel, in Foxglove's own schemas
  (:mod:`hil.viewers.foxglove_schemas`: the JSON Schemas of foxglove-sdk's
  definitions).
* :mod:`hil.viewers.live` — a Foxglove WebSocket server fed by the Zenoh key
  space ``<prefix>/<vehicle>/...``; every sample is validated before it is
  forwarded (``hil foxglove``).
* :mod:`hil.viewers.layout` — the Foxglove layouts shipped in ``deploy/foxglove/``
  (a bench run; a chain run per car).
* :mod:`hil.viewers.overview` — a PNG of the layout's plots from an MCAP file.

Channels of the file and of the live view share their names
(``/<prefix>/<vehicle>/<topic>``) and their payloads, so one layout serves
both. docs/viewers.md lists them.
"""
