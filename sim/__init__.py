"""The simulated world: rigid-body physics and vehicle profiles.

Frames (as in PX4): world NED (x north, y east, z down), body FRD (x forward, y right,
z down). Quaternions are Hamilton, scalar first, ``q = (w, x, y, z)``, rotating body FRD
vectors into world NED. SI units throughout.

``sim`` never imports ``rcac_companion``.
"""

# The vehicle profiles first: sim.vehicles reads its built-in profiles through
# sim.vehicle_files, which needs sim.vehicles' classes; this order serves either import.
import sim.vehicles  # noqa: E402, F401
