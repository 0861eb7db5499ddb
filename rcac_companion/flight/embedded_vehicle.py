"""The simulated vehicle ``fly`` starts when no ``--connect`` is given: a child process running
``rcac-companion sim-vehicle`` on the first free instance (ports 14540 + N, 14580 + N,
14550 + N, 18570 + N), so that a PX4 SITL or another simulated vehicle on this machine is
never disturbed. The child stops with the flight, and by itself if the parent dies.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import tempfile
import time

from rcac_companion.errors import RcacError

API_REMOTE, API_LOCAL, GCS_REMOTE, GCS_LOCAL = 14540, 14580, 14550, 18570
READY_TIMEOUT_S = 180.0  # the first start compiles the physics (numba, cached afterwards)


def _udp_free(port: int) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def free_instance(first: int = 0, last: int = 60) -> int:
    """The first instance number whose four ports are free on loopback."""
    for n in range(first, last + 1):
        if all(_udp_free(p + n) for p in (API_REMOTE, API_LOCAL, GCS_REMOTE, GCS_LOCAL)):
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

    @property
    def url(self) -> str:
        """Where ``fly`` listens for the vehicle (its API link sends there)."""
        return f"udpin://127.0.0.1:{API_REMOTE + self.instance}"

    def start(self) -> EmbeddedVehicle:
        cmd = [sys.executable, "-m", "rcac_companion.cli", "sim-vehicle", "--instance",
               str(self.instance), "--speed-factor", repr(self.speed_factor), *self.args]
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=self._log, text=True,
                                     env=env)
        deadline = time.monotonic() + READY_TIMEOUT_S
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if line.startswith("ready"):
                self.banner = line.strip()
                return self
            if not line and self.proc.poll() is not None:
                break
        self.stop()
        raise RcacError(f"the simulated vehicle did not start: {self.last_error() or 'timeout'}")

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

    def __enter__(self) -> EmbeddedVehicle:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
