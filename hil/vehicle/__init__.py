"""The vehicle side of the stack: opendbc's car ports behind a small interface.

Two segments (docs/vehicle.md): the controller talks to a vehicle gateway on
the project's own DBC, event-triggered; the gateway's **car side** (this
package) talks to the car on the car's own DBC, periodically, through
commaai's opendbc car ports (counters, checksums, cadence and limits are the
port's, never hand-written here).

Modules
-------
``hil.vehicle.cars``          the supported platforms and their static facts
``hil.vehicle.dbcview``       decode/check single frames with opendbc's DBC tables
``hil.vehicle.carport``       one opendbc ``CarInterface``: CarState in, CarControl
                          from the held T and δ, frames out, clamps counted
``hil.vehicle.estimator``     pose estimator (dead reckoning + bicycle observer), pure
``hil.vehicle.interface``     the Protocol the gateway's link side calls
``hil.vehicle.carside``       the car side node (python-can buses passed in)
``hil.vehicle.tesla``, ``hil.vehicle.ford``
                          per-car facts: sensors for the estimator, the
                          emulated ECUs (EPS, ACC) and the frames they send
``hil.vehicle.car_model``     the emulated car's motion: opendbc's linear single
                          track at every speed (exact low-speed integration), pure
``hil.vehicle.car_emulator``  a car that speaks its own CAN: the car's motion + the
                          emulated ECUs, pure core and a node shell
``hil.vehicle.closed_loop``   car side + emulator + the paper's controller on
                          two ends of a virtual bus (validation driver)

opendbc needs Python >= 3.11, < 3.13 (the ``car`` extra of pyproject.toml);
importing ``hil.vehicle.carport`` without it raises :class:`CarPortUnavailable`
with the install command.
"""
