"""The simulated world: vehicles, physics, sensors, wind and the simulated PX4 on MAVLink.

Frames (as in PX4): world NED (x north, y east, z down), body FRD (x forward, y right,
z down). Quaternions are Hamilton, scalar first, ``q = (w, x, y, z)``, rotating body FRD
vectors into world NED. SI units throughout.

``sim`` never imports ``rcac_companion``.
"""
