"""hil-can-stack: a networked hardware-in-the-loop stack over CAN for the
event-triggered adaptive neural tracking controller (ET-ACC).

The libraries live in the subpackages (``hil.common``, ``hil.link``,
``hil.runner``, ``hil.simulation``, ``hil.busload``, ``hil.telemetry``,
``hil.vehicle``, ``hil.viewers``, ``hil.sweep``, ``hil.studies``); the
``hil`` command is :func:`hil.cli.main`. The law and the plant emulator are
the top-level packages ``controller_app`` and ``plant_emulator``.
"""
__version__ = "0.2.0"
