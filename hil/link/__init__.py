"""The two ends of the project's CAN link (``dbc/hil_vehicle.dbc``), as parts
the nodes are built from.

* :mod:`hil.link.vehicle_end` -- the vehicle side (plant emulator, vehicle
  gateway): commands and heartbeat in, checked and supervised; state and
  status out.
* :mod:`hil.link.controller_end` -- the controller side: state samples in,
  checked (E2E validity, pairing, ψ unwrapping, physics); commands and
  heartbeat out.
* :mod:`hil.link.supervision` -- the vehicle side's supervision of the controller
  (arming, fresh commands, the latched safe state); pure.
* :mod:`hil.link.safety` -- the controller side's rules (arming, command limits,
  state plausibility); pure but for the test-bus rule.
"""
