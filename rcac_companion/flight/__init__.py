"""The flight: the companion computer's side of the MAVLink link, through MAVSDK.

Connect to an autopilot (PX4 on a vehicle, PX4 SITL, or the simulated vehicle of
:mod:`sim.mavlink_vehicle`), check it is healthy, back up and upload PX4 parameters with
read-back and rollback, and fly a mission in offboard mode with aborts. Only the URL tells a
real vehicle from a simulated one.

May import the shared top-level modules of :mod:`rcac_companion` (errors, paths, missions,
gains), :mod:`rcac_companion.learning` (the P-PI law and CT-RCAC, for in-flight learning),
:mod:`rcac_companion.transfer` (the PX4 mapping), :mod:`rcac_companion.records` and
:mod:`sim`; never the CLI.
"""
