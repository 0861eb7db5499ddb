"""Test helpers: a simulated vehicle on its own thread, on free loopback ports."""

from __future__ import annotations

import contextlib
import os
import time

os.environ.setdefault("MAVLINK20", "1")  # pymavlink's mavutil: MAVLink 2, as PX4 speaks

from rcac_companion.flight.embedded_vehicle import free_instance  # noqa: E402
from sim.mavlink_vehicle import SimulatedVehicle, SimVehicleConfig  # noqa: E402
from sim.vehicles import X500  # noqa: E402

# first instance per pytest-xdist worker (gw0, gw1, ...): see first_test_instance
WORKER_FIRST_INSTANCE = (20, 35, 15, 40)


def first_test_instance() -> int:
    """The first simulated-vehicle instance of this test process (five per pytest-xdist
    worker: gw0 20-24, gw1 35-39, gw2 15-19, gw3 40-44). Instances 10, 30 or 40 apart share
    a port (one's ground-station port is the other's API or local port), so no two workers'
    ranges hold such a pair, and within one both are never started at once. The first three
    also keep clear of the instances a few tests pick themselves (60, 70, 75-95); gw3's
    meets them and relies on :func:`free_instance`, which skips an instance whose ports a
    running vehicle holds."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    n = int(worker[2:] or 0)
    if n >= len(WORKER_FIRST_INSTANCE):
        raise RuntimeError(f"worker {worker}: at most {len(WORKER_FIRST_INSTANCE)} workers "
                           "(pyproject.toml's --maxprocesses)")
    return WORKER_FIRST_INSTANCE[n]


@contextlib.contextmanager
def running_vehicle(parameters=None, **config):
    """A :class:`SimulatedVehicle` running on a thread; yields it (``.config.ports``).
    ``parameters``: PX4 parameters set on it before it starts (name -> value)."""
    first = first_test_instance()
    config.setdefault("instance", free_instance(first=first, last=first + 4))
    config.setdefault("vehicle", X500)
    vehicle = SimulatedVehicle(SimVehicleConfig(**config))
    for name, value in (parameters or {}).items():
        vehicle.table.set(name, value)
    vehicle.start()
    try:
        yield vehicle
    finally:
        vehicle.stop()


def api_url(vehicle) -> str:
    """The MAVSDK URL that listens where the vehicle's API link sends."""
    return f"udpin://127.0.0.1:{vehicle.config.ports['api'][1]}"


def wait_until(cond, timeout_s: float) -> bool:
    """Poll ``cond()`` every 50 ms of wall time until it is true (True) or ``timeout_s`` has
    passed (False)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.05)
    return False
