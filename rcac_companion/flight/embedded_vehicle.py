"""The simulated vehicle ``fly`` starts when no ``--connect`` is given: a child process running
``rcac-companion sim-vehicle`` on the first free instance (ports 14540 + N, 14580 + N,
14550 + N, 18570 + N), so that a PX4 SITL or another simulated vehicle on this machine is
never disturbed. The child stops with the flight, and by itself if the parent dies.

Starting waits until the child says ``ready``: its physics is then compiled and it answers,
so the connect timeout that follows never runs into a compile. Where the physics was not
precompiled at install (:mod:`sim.aot`), the child compiles it first (10-30 s, once per
machine); the wait says so, with a spinner on a terminal, and how long it took.
"""

from __future__ import annotations

import asyncio
import os
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable

from rcac_companion.errors import RcacError
from rcac_companion.progress import waiting

API_REMOTE, API_LOCAL, GCS_REMOTE, GCS_LOCAL = 14540, 14580, 14550, 18570
PORT_RETRIES = 3
READY_TIMEOUT_S = 900.0
"""Longest wait for ``ready`` [s]: a just-in-time compile of the physics takes 10-30 s here
and machines differ by up to 5x; the wait is shown, so a long bound costs nothing."""


class _PortTaken(Exception):
    """The child could not bind its ports: another process took them first."""


def _udp_free(port: int) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def free_instance(first: int = 0, last: int = 100) -> int:
    """The first instance number whose four ports are free on loopback and that no other
    vehicle's traffic reaches: instance N's API port (14540 + N) is instance N - 10's
    ground-station port (14550 + N - 10), so a vehicle at N - 10 (its own ports bound)
    rules N out; the other overlaps (N + 10, N - 30, N - 40) show as one of N's ports bound."""
    for n in range(first, last + 1):
        if all(_udp_free(p + n) for p in (API_REMOTE, API_LOCAL, GCS_REMOTE, GCS_LOCAL)) and \
                (n < 10 or all(_udp_free(p + n - 10) for p in (API_LOCAL, GCS_LOCAL))):
            return n
    raise RcacError(f"no free simulated-vehicle instance in {first}-{last} (UDP ports 14540+N, "
                    "14580+N, 14550+N, 18570+N all taken)")


class EmbeddedVehicle:
    """A ``sim-vehicle`` child process.

    Args:
        args: extra ``sim-vehicle`` arguments (``--vehicle``, ``--seed``, faults ...).
        speed_factor: vehicle seconds per wall second.
        instance: port offset (None: the first free one).
    """

    def __init__(self, args: list[str], speed_factor: float, instance: int | None = None
                 ) -> None:
        self.instance = free_instance() if instance is None else instance
        self.speed_factor = speed_factor
        self.args = args
        self.proc: subprocess.Popen | None = None
        self.banner = ""
        self._log = tempfile.TemporaryFile(mode="w+")
        self._files: list[str] = []

    @classmethod
    def flying(cls, vehicle, args: list[str], speed_factor: float,
               instance: int | None = None) -> EmbeddedVehicle:
        """The simulated vehicle flying ``vehicle`` (a :class:`sim.vehicle_profile.
        VehicleProfile`): a built-in by its name, any other profile (a user's vehicle file,
        one ``identify`` wrote) through a temporary copy of it, removed at :meth:`stop`."""
        from sim.vehicle_files import BUILTIN_NAMES, load_builtin, write_vehicle

        if vehicle.name in BUILTIN_NAMES and load_builtin(vehicle.name) == vehicle:
            return cls(["--vehicle", vehicle.name, *args], speed_factor, instance)
        fd, name = tempfile.mkstemp(prefix="rcac-vehicle-", suffix=".toml")
        os.close(fd)
        write_vehicle(vehicle, name)
        embedded = cls(["--vehicle", name, *args], speed_factor, instance)
        embedded._files.append(name)
        return embedded

    @property
    def url(self) -> str:
        """Where ``fly`` listens for the vehicle (its API link sends there)."""
        return f"udpin://127.0.0.1:{API_REMOTE + self.instance}"

    def start(self, say: Callable[[str], None] | None = None) -> EmbeddedVehicle:
        """Start the child and wait until it answers (blocking). ``say`` hears when its
        physics must be compiled first, and how long that took. An instance whose ports
        another process took between the choice and the child's bind (two ``fly`` started at
        once) is given up for the next free one, up to :data:`PORT_RETRIES` times."""
        for attempt in range(PORT_RETRIES + 1):
            try:
                return self._start_once(say)
            except _PortTaken:
                if attempt == PORT_RETRIES:
                    raise RcacError(f"the simulated vehicle found its ports taken "
                                    f"{PORT_RETRIES + 1} times (instances up to "
                                    f"{self.instance})") from None
                self.instance = free_instance(first=self.instance + 1)
                self._log = tempfile.TemporaryFile(mode="w+")
        raise AssertionError("unreachable")

    def _start_once(self, say: Callable[[str], None] | None) -> EmbeddedVehicle:
        say = say or (lambda line: None)
        cmd = [sys.executable, "-m", "rcac_companion.cli", "sim-vehicle", "--instance",
               str(self.instance), "--speed-factor", repr(self.speed_factor), *self.args]
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        t0 = time.monotonic()
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=self._log, text=True,
                                     env=env)
        compiling = None
        try:
            while time.monotonic() < t0 + READY_TIMEOUT_S:
                line = self.proc.stdout.readline()
                if line.startswith("compiling:"):
                    say("compiling the simulated vehicle's physics, first run only (numba; "
                        "cached afterwards) ...")
                    compiling = waiting("compiling the simulated vehicle's physics")
                    compiling.__enter__()
                elif line.startswith("physics:") and compiling is not None:
                    compiling.__exit__(None, None, None)
                    compiling = None
                    say(f"compiled; the simulated vehicle answered after "
                        f"{time.monotonic() - t0:.1f} s (next time it starts at once)")
                elif line.startswith("ready"):
                    self.banner = line.strip()
                    return self
                elif not line and self.proc.poll() is not None:
                    break
        finally:
            if compiling is not None:
                compiling.__exit__(None, None, None)
        code = self.proc.poll()
        cause = self.last_error()
        self.stop()
        if code is not None and "Address already in use" in cause:
            raise _PortTaken(cause)
        if code is None:
            raise RcacError(f"the simulated vehicle did not answer within {READY_TIMEOUT_S:g} "
                            "s" + (f": {cause}" if cause else ""))
        raise RcacError(f"the simulated vehicle exited while starting (status {code}): "
                        f"{cause or 'no message'}")

    async def start_async(self, say: Callable[[str], None] | None = None) -> EmbeddedVehicle:
        """:meth:`start` without blocking the event loop; cancelled (Ctrl-C), it stops the
        child, which ends the wait."""
        try:
            return await asyncio.get_running_loop().run_in_executor(None, self.start, say)
        except BaseException:
            self.stop()
            raise

    def last_error(self) -> str:
        self._log.seek(0)
        lines = [ln.strip() for ln in self._log.read().splitlines() if ln.strip()]
        return lines[-1] if lines else ""

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self.proc is not None and self.proc.stdout:
            self.proc.stdout.close()
        self._log.close()
        for name in self._files:
            try:
                os.unlink(name)
            except OSError:
                pass
        self._files.clear()

    def __enter__(self) -> EmbeddedVehicle:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
