"""The simulated vehicle that ``fly`` and ``params`` start without ``--connect``: started only
once it answers, however long its physics takes to compile, and a start that fails is one
line with its cause (issue 16)."""

from __future__ import annotations

import asyncio
import os
import re
import subprocess
import sys

import pytest

from rcac_companion.errors import RcacError
from rcac_companion.flight.connection import connect, parse_connection_url
from rcac_companion.flight.embedded_vehicle import EmbeddedVehicle


def test_a_vehicle_slower_to_start_than_the_connect_timeout_still_connects():
    heard: list[str] = []
    vehicle = EmbeddedVehicle(["--boot-time", "0", "--prepare-delay", "3"], 1.0)

    async def start_and_connect():
        await vehicle.start_async(heard.append)
        ap = await connect(parse_connection_url(vehicle.url), timeout_s=1.0)
        try:
            return await ap.identify()
        finally:
            ap.close()

    try:
        ident = asyncio.run(start_and_connect())
    finally:
        vehicle.stop()
    assert ident.simulated is True
    assert heard[0].startswith("compiling the simulated vehicle's physics, first run only")
    waited = float(re.search(r"answered after ([0-9.]+) s", heard[1]).group(1))
    assert waited >= 3.0, heard


def test_a_vehicle_that_exits_while_starting_is_one_line_with_its_cause(tmp_path):
    missing = tmp_path / "no-such-frame.toml"
    vehicle = EmbeddedVehicle(["--vehicle", str(missing)], 1.0)
    with pytest.raises(RcacError) as err:
        vehicle.start()
    message = str(err.value)
    assert message.startswith("the simulated vehicle exited while starting (status ")
    assert "no-such-frame.toml" in message and "\n" not in message


@pytest.mark.slow
def test_a_cold_just_in_time_compile_outlasting_the_connect_timeout_still_flies(tmp_path):
    # the real first run without precompiled kernels: numba compiles the vehicle's physics
    # (10-60 s on these machines) while the connect timeout is 2 s
    env = dict(os.environ, RCAC_COMPANION_JIT="1", NUMBA_CACHE_DIR=str(tmp_path / "numba"),
               RCAC_COMPANION_LOGS=str(tmp_path / "logs"))
    done = subprocess.run([sys.executable, "-m", "rcac_companion.cli", "fly", "helix",
                           "--params", "baseline", "--dry-run", "--connect-timeout", "2",
                           "--speed-factor", "10"], capture_output=True, text=True,
                          timeout=600, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    out = done.stdout + done.stderr
    assert "compiling the simulated vehicle's physics, first run only" in out
    assert re.search(r"answered after [0-9.]+ s", out) and "connected on" in out


def test_ports_taken_between_the_choice_and_the_bind_move_it_to_the_next_instance():
    # two `fly` started at once can both find instance N free; the second child's bind fails
    import socket

    from rcac_companion.flight.embedded_vehicle import GCS_LOCAL, free_instance

    n = free_instance(first=70)
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", GCS_LOCAL + n))
    try:
        vehicle = EmbeddedVehicle(["--boot-time", "0"], 1.0, instance=n)
        try:
            vehicle.start()
            assert vehicle.instance > n and vehicle.proc.poll() is None
        finally:
            vehicle.stop()
    finally:
        taken.close()


def test_an_instance_whose_api_port_another_vehicle_streams_to_is_not_chosen():
    # instance N's API port 14540 + N is where the vehicle at N - 10 sends its ground-station
    # stream: fly listening there would hear two vehicles
    import socket

    from rcac_companion.flight.embedded_vehicle import API_LOCAL, GCS_LOCAL, free_instance

    n = free_instance(first=75, last=85)
    below = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    try:
        for s, port in zip(below, (API_LOCAL + n, GCS_LOCAL + n)):  # a vehicle at n
            s.bind(("127.0.0.1", port))
        assert free_instance(first=n + 10, last=n + 10 + 5) != n + 10
    finally:
        for s in below:
            s.close()
