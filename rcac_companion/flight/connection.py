"""Connecting to an autopilot through MAVSDK: URLs, discovery, identity and health.

MAVSDK 4.x (the ``mavsdk`` package on PyPI) is MAVSDK's C++ core through ctypes: there is no
``mavsdk_server``. URLs are MAVSDK's (``cli_arg.cpp``): ``udpin://HOST:PORT`` (listen; PX4
SITL sends its API link to 14540, so ``udpin://0.0.0.0:14540``), ``udpout://HOST:PORT``,
``tcpin://HOST:PORT``, ``tcpout://HOST:PORT``, ``serial:///dev/ttyAMA0:921600``,
``serial_flowcontrol://...``; the deprecated ``udp://`` and ``tcp://`` forms are accepted
too (MAVSDK maps them). The application identifies itself as MAVSDK's ground-station
component (system 245, component 190), as the recorded real session with PX4 did, so that PX4
counts its heartbeats for data-link-loss detection.

Health, as MAVSDK reads it from SYS_STATUS, GPS_RAW_INT and HOME_POSITION: gyro,
accelerometer and magnetometer calibration, local and global position, home position and the
pre-arm check ("armable"). Real PX4 SITL is healthy about 40 s after boot, so the default
wait is 90 s; when it runs out the missing items are named.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import ipaddress
import re
import threading
import time
from collections import deque
from dataclasses import dataclass

from rcac_companion.errors import RcacError

SCHEMES = ("udpin", "udpout", "tcpin", "tcpout", "udp", "tcp", "serial", "serial_flowcontrol")
HEALTH_ITEMS = (
    ("is_gyrometer_calibration_ok", "gyro calibration"),
    ("is_accelerometer_calibration_ok", "accelerometer calibration"),
    ("is_magnetometer_calibration_ok", "magnetometer calibration"),
    ("is_local_position_ok", "local position estimate"),
    ("is_global_position_ok", "global position (GPS)"),
    ("is_home_position_ok", "home position"),
    ("is_armable", "pre-arm checks (armable)"),
)
SIM_UID = int.from_bytes(b"rcac-sim", "little")  # sim.px4_telemetry marks the simulator so


class LinkError(RcacError):
    """The autopilot could not be reached, identified or found healthy."""


@dataclass(frozen=True)
class ConnectionUrl:
    """A parsed MAVSDK connection URL.

    Attributes:
        text: the URL as given.
        scheme: one of :data:`SCHEMES`.
        host: address (network schemes) or device path (serial).
        port: UDP/TCP port, or the baud rate for serial.
    """

    text: str
    scheme: str
    host: str
    port: int

    @property
    def is_loopback(self) -> bool:
        """True when the other end can only be on this machine (127.0.0.0/8, ::1,
        localhost). Listening on 0.0.0.0 accepts any host, so it is not loopback."""
        if self.scheme.startswith("serial"):
            return False
        if self.host == "localhost":
            return True
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return False


def parse_connection_url(text: str) -> ConnectionUrl:
    """Check a MAVSDK URL before MAVSDK sees it; a bad one raises one clear line."""
    m = re.fullmatch(r"([a-z_]+)://(.*)", text.strip())
    if not m or m.group(1) not in SCHEMES:
        raise LinkError(
            f"connection URL {text!r}: expected SCHEME://..., SCHEME one of "
            f"{', '.join(SCHEMES)} (e.g. udpin://0.0.0.0:14540, serial:///dev/ttyAMA0:921600)")
    scheme, rest = m.groups()
    if scheme.startswith("serial"):
        dm = re.fullmatch(r"(/[^:]+):(\d+)", rest)
        if not dm:
            raise LinkError(f"connection URL {text!r}: expected "
                                   f"{scheme}:///dev/DEVICE:BAUD")
        return ConnectionUrl(text, scheme, dm.group(1), int(dm.group(2)))
    hm = re.fullmatch(r"\[?([^\]]*?)\]?:(\d+)", rest)
    if not hm:
        raise LinkError(f"connection URL {text!r}: expected {scheme}://HOST:PORT")
    host, port = hm.group(1) or "0.0.0.0", int(hm.group(2))
    if not 1 <= port <= 65535:
        raise LinkError(f"connection URL {text!r}: port {port} outside 1-65535")
    if scheme in ("udpout", "tcpout") and host in ("0.0.0.0", "::"):
        raise LinkError(f"connection URL {text!r}: {scheme} needs the vehicle's "
                               "address, not 0.0.0.0")
    return ConnectionUrl(text, scheme, host, port)


@dataclass(frozen=True)
class VehicleIdentity:
    """What the autopilot says it is."""

    system_id: int
    autopilot: str
    version: str
    git_hash: str
    simulated: bool | None

    def describe(self) -> str:
        kind = {True: "the rcac-companion simulated vehicle", False: "not the simulator",
                None: "identity not confirmed"}[self.simulated]
        return (f"{self.autopilot} {self.version} (git {self.git_hash or '-'}), system "
                f"{self.system_id}: {kind}")


class DaemonThreadExecutor(concurrent.futures.ThreadPoolExecutor):
    """Runs each blocking MAVSDK call on a daemon thread of its own.

    MAVSDK's asyncio wrappers run blocking calls in the loop's default executor. A call the
    vehicle never answers, caught when MAVSDK is destroyed (a parameter read on a link that
    died), then waits forever, and ``asyncio.run`` would wait for it at exit. Daemon threads
    that nobody joins let the command end; set as the loop's default executor (asyncio wants
    a ThreadPoolExecutor: none of its own threads is ever started)."""

    def submit(self, fn, /, *args, **kwargs):
        future: concurrent.futures.Future = concurrent.futures.Future()

        def run() -> None:
            if not future.set_running_or_notify_cancel():
                return
            try:
                future.set_result(fn(*args, **kwargs))
            except BaseException as exc:  # noqa: BLE001 - handed to the awaiting coroutine
                future.set_exception(exc)

        threading.Thread(target=run, name="mavsdk-call", daemon=True).start()
        return future

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        """Nothing to wait for: a call still running is abandoned with its daemon thread."""


class MavsdkLog:
    """MAVSDK's own log lines, kept instead of printed (its INFO and DEBUG lines would bury
    the command's output); warnings and errors are kept for the flight's record."""

    def __init__(self, keep: int = 200) -> None:
        self.lines: deque[tuple[float, str, str]] = deque(maxlen=keep)
        self._lock = threading.Lock()

    def install(self) -> None:
        from mavsdk.logging import LogLevel, log_subscribe

        def handler(level, message, file, line) -> bool:
            if level >= LogLevel.WARN:
                with self._lock:
                    self.lines.append((time.time(), level.name.lower(), message))
            return True  # suppress MAVSDK's own printing

        log_subscribe(handler)

    def drain(self) -> list[tuple[float, str, str]]:
        with self._lock:
            out = list(self.lines)
            self.lines.clear()
        return out


class Autopilot:
    """A connected autopilot and the MAVSDK plugins the flight uses.

    Use :func:`connect`; close with :meth:`close` (or ``async with``).
    """

    def __init__(self, mavsdk, system, url: ConnectionUrl, log: MavsdkLog) -> None:
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.info import InfoAsync
        from mavsdk.asyncio.plugins.param import ParamAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
        from mavsdk.plugins.offboard import Offboard

        self.mavsdk, self.system, self.url, self.log = mavsdk, system, url, log
        self.telemetry = TelemetryAsync(system)
        self.action = ActionAsync(system)
        self.param = ParamAsync(system)
        self.info = InfoAsync(system)
        # The synchronous plugin: setpoints only queue a message, so they are sent from the
        # event loop without a thread hop each; start/stop (which wait) go to a thread.
        self.offboard = Offboard(system._system)
        self.identity: VehicleIdentity | None = None

    async def identify(self, attempts: int = 3) -> VehicleIdentity:
        """Ask the autopilot what it is (AUTOPILOT_VERSION); on a lossy link a few times.
        ``simulated`` is None when it could not be told."""
        system_id = await self.system.get_system_id()
        kind = await self.system.autopilot_type()
        autopilot = {"PX4": "PX4", "ARDUPILOT": "ArduPilot"}.get(getattr(kind, "name", ""),
                                                               str(kind))
        version, git_hash, simulated = "(version unknown)", "", None
        for _ in range(attempts):
            try:
                v = await asyncio.wait_for(self.info.get_version(), 5.0)
                ident = await asyncio.wait_for(self.info.get_identification(), 5.0)
            except Exception:  # noqa: BLE001 - MavsdkError or TimeoutError: ask again
                continue
            version = f"{v.flight_sw_major}.{v.flight_sw_minor}.{v.flight_sw_patch}"
            git_hash = str(v.flight_sw_git_hash).strip("0") and str(v.flight_sw_git_hash)
            simulated = int(ident.legacy_uid) == SIM_UID
            break
        self.identity = VehicleIdentity(system_id, autopilot, version, git_hash, simulated)
        return self.identity

    async def is_connected(self) -> bool:
        return await self.system.is_connected()

    def close(self) -> None:
        for plugin in (self.telemetry, self.action, self.param, self.info, self.offboard):
            try:
                destroy_plugin(plugin)
            except Exception:  # noqa: BLE001 - closing must not fail
                pass
        self.mavsdk.destroy()


_LATE_CALLBACKS: list = []
"""The ctypes callbacks of destroyed MAVSDK plugins, kept for the process's life."""


def destroy_plugin(plugin) -> None:
    """Destroy a MAVSDK plugin (the asyncio wrapper or the plugin itself) without freeing the
    callbacks of its one-shot calls (``*_async``: a log download, a listing).
    The binding's ``destroy`` releases them at once. MAVSDK's own thread may still call one
    later: a cancelled or stalled download's timeout. That call then jumps into freed memory.
    A worker of the test suite died so (Segmentation fault, no Python frame, during the
    next ``close``), once in about 16 log downloads that stalled on a cut link. Kept alive, such a
    late call lands in the binding's handler, which catches what it raises."""
    inner = getattr(plugin, "_plugin", plugin)
    _LATE_CALLBACKS.extend(getattr(inner, "_callbacks", ()))
    plugin.destroy()


async def connect(url: ConnectionUrl, timeout_s: float = 20.0) -> Autopilot:
    """Open the connection and wait for an autopilot to be discovered (any message from a
    component 1 with a PX4 heartbeat); one clear line when none answers in time."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkConnectionError

    asyncio.get_running_loop().set_default_executor(DaemonThreadExecutor())
    log = MavsdkLog()
    log.install()
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    mavsdk = Mavsdk(config)
    try:
        await mavsdk.add_any_connection(url.text)
    except MavsdkConnectionError as exc:
        mavsdk.destroy()
        raise LinkError(f"cannot open {url.text}: {exc}") from None
    system = await mavsdk.first_autopilot(timeout_s)
    if system is None:
        mavsdk.destroy()
        hint = (" (PX4 SITL sends to 14540: udpin://0.0.0.0:14540)"
                if url.scheme.startswith("udp") else "")
        raise LinkError(f"no autopilot answered on {url.text} within {timeout_s:g} s"
                               f"{hint}")
    return Autopilot(mavsdk, system, url, log)


async def wait_healthy(autopilot: Autopilot, timeout_s: float) -> None:
    """Wait until every health item is good; on timeout name the ones that are not."""
    last = None

    async def watch():
        nonlocal last
        async for health in autopilot.telemetry.subscribe_health():
            last = health
            if all(getattr(health, attr) for attr, _ in HEALTH_ITEMS):
                return

    try:
        await asyncio.wait_for(watch(), timeout_s)
    except TimeoutError:
        if last is None:
            missing = "no health report (SYS_STATUS) received"
        else:
            missing = ", ".join(label for attr, label in HEALTH_ITEMS
                                if not getattr(last, attr))
        raise LinkError(f"vehicle not ready after {timeout_s:g} s: {missing}") from None
