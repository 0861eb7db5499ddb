"""The autopilot's own flight logs over MAVLink's log protocol, and PX4's logging profile.

API (for ``fly identify`` and anything else that wants the vehicle's ULog after a flight)::

    from rcac_companion.flight.log_download import (
        LogDownloadError, LogEntry, LoggingChange, download_log, list_logs, newest,
        reboot, restore_logging, set_identification_logging)

    change = await set_identification_logging(autopilot)   # before arming
    if change.reboot_required:        # PX4 reads SDLOG_PROFILE at boot only
        await reboot(autopilot)       # or fly with the old rates and say so
    ... fly, land, disarm ...
    path = await download_log(autopilot, out_dir)           # the newest log -> Path
    await restore_logging(autopilot, change)                # SDLOG_PROFILE as it was

- :func:`list_logs` ``(autopilot, timeout_s=15) -> list[LogEntry]``: LOG_REQUEST_LIST through
  MAVSDK's LogFiles plugin; each :class:`LogEntry` has ``id``, ``date`` (ISO 8601 UTC, from
  PX4's file time) and ``size_bytes``. PX4 lists the log being written too (with its size
  so far); its ids are its directory order, not time order.
- :func:`newest` ``(entries) -> LogEntry``: the latest date, ties to the highest id.
- :func:`download_log` ``(autopilot, dest_dir, entry=None, *, timeout_s=600, stall_s=10,
  show_progress=True, name=None, settle_s=2) -> Path``: downloads ``entry`` (a
  :class:`LogEntry`, an id, or None for the newest) into ``dest_dir`` (created) as
  ``log_<id>_<date>.ulg`` (or ``name``), with a progress bar on a terminal's stderr
  (:mod:`rcac_companion.progress`). It first lists again until the log's size holds still
  (PX4 closes the file just after disarming), for at most ``settle_s``: a log still being
  written (SDLOG_MODE 1 or 2) is downloaded as far as it is listed then.
  The file appears only when complete (written beside it, then renamed). One-line
  :class:`LogDownloadError` when the vehicle has no logs, does not answer, the id is not
  listed, the log is empty, no data came for ``stall_s`` seconds (stalled at N %), or the
  whole download took longer than ``timeout_s``; a partial file is removed.
- :func:`set_identification_logging` ``(autopilot) -> LoggingChange``: adds bits 8 (system
  identification: sensor_combined, vehicle_angular_velocity, vehicle_torque_setpoint at full
  rate) and 16 (high rate: actuator_motors, thrust/torque/rates/attitude setpoints,
  rate_ctrl_status at full rate) to SDLOG_PROFILE, written and read back.
  :class:`LoggingChange` has ``before``, ``after``, ``changed`` and ``reboot_required``
  (PX4 marks SDLOG_PROFILE ``@reboot_required``: a changed profile takes effect at the next
  boot, so the flight right after the write still logs with the old one unless the vehicle
  is rebooted) and :meth:`LoggingChange.describe` (one line for the user).
- :func:`restore_logging` ``(autopilot, change) -> None``: writes ``change.before`` back if
  it was changed (again effective after a reboot).
- :func:`reboot` ``(autopilot, timeout_s=60) -> None``: MAVSDK's reboot (command 246, param
  1 = 1, refused while armed), then waits until the vehicle answers parameter reads again
  (at least 2 s).

``autopilot`` is :class:`rcac_companion.flight.connection.Autopilot` (anything with
``.system``, MAVSDK's asyncio System, ``.param``, its ParamAsync, and ``.action``).

The simulated vehicle (``sim-vehicle``, :mod:`sim.flight_logger`, :mod:`sim.log_protocol`)
behaves as PX4 here: SDLOG_MODE 0 and SDLOG_PROFILE 1 by default, read at its boot; the
reboot command restarts its logger at once (and nothing else: the link stays up), so
``reboot_required`` is as true for it as for PX4.

The protocol (MAVLink common, as PX4 v1.15's ``mavlink_log_handler.cpp`` answers it and
MAVSDK 4's ``log_files_impl.cpp`` asks): LOG_REQUEST_LIST 0..0xffff -> one LOG_ENTRY per log
(``num_logs`` 0 when there is none); LOG_REQUEST_DATA (id, ofs, count) -> LOG_DATA of 90
bytes each, MAVSDK 4.1 asking 128 of them (11,520 bytes) at a time and re-asking missing ones
on its own timeout; LOG_REQUEST_END when done or cancelled. Over UDP loopback from the
simulated vehicle about 1 MB/s (``benchmarks/bench_sim_log.py``): a 90-s identification
flight logged at full rate (about 13 MB) takes some 15 s; over a 57,600-baud telemetry radio
(about 5 kB/s) the same log would take most of an hour, so download over USB, Wi-Fi or
Ethernet.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import re
import time
from dataclasses import dataclass
from pathlib import Path

from rcac_companion.errors import RcacError
from rcac_companion.flight.connection import destroy_plugin

SDLOG_DEFAULT, SDLOG_SYSID, SDLOG_HIGH_RATE = 1, 8, 16
IDENTIFICATION_BITS = SDLOG_SYSID | SDLOG_HIGH_RATE
PROFILE_PARAMETER = "SDLOG_PROFILE"


class LogDownloadError(RcacError):
    """The vehicle's logs could not be listed or downloaded, or its profile set (one line)."""


@dataclass(frozen=True)
class LogEntry:
    """One log the vehicle lists.

    Attributes:
        id: the log protocol's id (PX4: position in its directory listing).
        date: the file's time, ISO 8601 UTC (``2026-12-24T10:00:00Z``).
        size_bytes: its size when listed [bytes] (still growing if it is being written).
    """

    id: int
    date: str
    size_bytes: int


@dataclass(frozen=True)
class LoggingChange:
    """What :func:`set_identification_logging` did to SDLOG_PROFILE.

    Attributes:
        before, after: the bit masks before and after.
        changed: whether a value was written.
        reboot_required: the new profile takes effect only at the vehicle's next boot.
    """

    before: int
    after: int
    changed: bool
    reboot_required: bool

    def describe(self) -> str:
        if not self.changed:
            return (f"SDLOG_PROFILE is {self.after} (system identification and high rate "
                    "already on)")
        text = f"SDLOG_PROFILE {self.before} -> {self.after} (system identification + high rate)"
        if self.reboot_required:
            text += ": PX4 applies it after a reboot, until then the log keeps the old rates"
        return text


def newest(entries: list[LogEntry]) -> LogEntry:
    """The entry with the latest date (ties: the highest id)."""
    if not entries:
        raise LogDownloadError("the vehicle has no logs")
    return max(entries, key=lambda e: (e.date, e.id))


def _plugin(autopilot):
    from mavsdk.asyncio.plugins.log_files import LogFilesAsync

    return LogFilesAsync(autopilot.system)


async def list_logs(autopilot, timeout_s: float = 15.0) -> list[LogEntry]:
    """The vehicle's logs (LOG_REQUEST_LIST); one clear line if it has none or is silent."""
    from mavsdk.plugins.log_files import LogFilesError, LogFilesResult

    plugin = _plugin(autopilot)
    try:
        return await _entries(plugin, timeout_s, LogFilesError, LogFilesResult)
    finally:
        destroy_plugin(plugin)


async def _entries(plugin, timeout_s: float, LogFilesError, LogFilesResult) -> list[LogEntry]:
    try:
        raw = await asyncio.wait_for(plugin.get_entries(), timeout_s)
    except TimeoutError:
        raise LogDownloadError(f"the vehicle did not list its logs within {timeout_s:g} s "
                               "(no LOG_ENTRY answered LOG_REQUEST_LIST)") from None
    except LogFilesError as exc:
        if exc.result == LogFilesResult.NO_LOGFILES:
            raise LogDownloadError("the vehicle has no logs (LOG_ENTRY num_logs 0): was "
                                   "SDLOG_MODE -1, or were the logs erased?") from None
        if exc.result == LogFilesResult.TIMEOUT:
            raise LogDownloadError("the vehicle did not list its logs (no LOG_ENTRY answered "
                                   "LOG_REQUEST_LIST)") from None
        raise LogDownloadError(f"listing the vehicle's logs failed: {exc.result.name}") from None
    return sorted((LogEntry(int(e.id), str(e.date), int(e.size_bytes)) for e in raw),
                  key=lambda e: e.id)


def _file_name(entry: LogEntry) -> str:
    stamp = re.sub(r"[^0-9A-Za-z]+", "-", entry.date).strip("-") or "undated"
    return f"log_{entry.id}_{stamp}.ulg"


async def download_log(autopilot, dest_dir: Path, entry: LogEntry | int | None = None, *,
                       timeout_s: float = 600.0, stall_s: float = 10.0,
                       show_progress: bool = True, name: str | None = None,
                       settle_s: float = 2.0) -> Path:
    """Download one log (the newest by default) into ``dest_dir``; returns its path.

    See the module docstring for the errors. Timeouts are wall seconds."""
    from mavsdk.plugins.log_files import LogFilesError, LogFilesResult

    from rcac_companion.progress import progress_bar

    if not (stall_s > 0 and timeout_s > 0):
        raise ValueError("stall_s and timeout_s must be positive")
    dest_dir = Path(dest_dir)
    dest_dir.mkdir(parents=True, exist_ok=True)
    plugin = _plugin(autopilot)
    try:
        entries = await _entries(plugin, min(15.0, timeout_s), LogFilesError, LogFilesResult)
        if entry is None:
            chosen = newest(entries)
        else:
            want = entry.id if isinstance(entry, LogEntry) else int(entry)
            found = [e for e in entries if e.id == want]
            if not found:
                ids = ", ".join(str(e.id) for e in entries) or "none"
                raise LogDownloadError(f"the vehicle lists no log {want} (it has: {ids})")
            chosen = found[0]
        chosen = await _settled(plugin, chosen, settle_s, LogFilesError, LogFilesResult)
        if chosen.size_bytes <= 0:
            raise LogDownloadError(f"log {chosen.id} of the vehicle is empty (0 bytes)")
        final = dest_dir / (name or _file_name(chosen))
        partial = final.with_name(final.name + ".part")
        partial.unlink(missing_ok=True)
        await _download(plugin, chosen, partial, timeout_s, stall_s, show_progress,
                        progress_bar, LogFilesError, LogFilesResult)
        got = partial.stat().st_size
        if got != chosen.size_bytes:
            partial.unlink(missing_ok=True)
            raise LogDownloadError(f"log {chosen.id}: {got} of {chosen.size_bytes} bytes "
                                   "arrived")
        partial.replace(final)
        return final
    finally:
        destroy_plugin(plugin)


async def _settled(plugin, chosen: LogEntry, settle_s: float, LogFilesError,
                   LogFilesResult) -> LogEntry:
    """The entry once its size holds still between two listings half a second apart (PX4
    may still be closing the file just after disarming), or as listed after ``settle_s``
    (a log still being written: SDLOG_MODE 1 or 2)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < settle_s:
        await asyncio.sleep(0.5)
        again = [e for e in await _entries(plugin, 15.0, LogFilesError, LogFilesResult)
                 if e.id == chosen.id]
        if not again:
            raise LogDownloadError(f"log {chosen.id} went from the vehicle's list")
        if again[0].size_bytes == chosen.size_bytes:
            return again[0]
        chosen = again[0]
    return chosen


async def _download(plugin, entry: LogEntry, partial: Path, timeout_s: float, stall_s: float,
                    show_progress: bool, progress_bar, LogFilesError, LogFilesResult) -> None:
    from mavsdk.plugins.log_files import Entry

    size_mb = entry.size_bytes / 1e6
    fraction = 0.0
    t0 = time.monotonic()
    stream = plugin.download_log_file(Entry(entry.id, entry.date, entry.size_bytes),
                                      str(partial))
    ok = False
    try:
        with progress_bar(f"log {entry.id} ({size_mb:.1f} MB)", show_progress) as advance:
            while True:
                left = timeout_s - (time.monotonic() - t0)
                if left <= 0:
                    raise LogDownloadError(
                        f"log {entry.id} download took longer than {timeout_s:g} s "
                        f"({100 * fraction:.0f} % of {size_mb:.1f} MB)")
                try:
                    result, data = await asyncio.wait_for(anext(stream), min(stall_s, left))
                except StopAsyncIteration:
                    break
                except TimeoutError:
                    if time.monotonic() - t0 >= timeout_s:
                        continue  # the overall limit, said above
                    raise LogDownloadError(
                        f"log {entry.id} download stalled at {100 * fraction:.0f} % of "
                        f"{size_mb:.1f} MB (no data for {stall_s:g} s)") from None
                except LogFilesError as exc:
                    raise LogDownloadError(f"log {entry.id} download failed: "
                                           f"{exc.result.name}") from None
                p = float(data.progress)
                if math.isfinite(p):
                    fraction = p
                    advance(fraction, f"{fraction * size_mb:.1f} MB")
                if result == LogFilesResult.SUCCESS:
                    ok = True
                    break
    finally:
        if not ok:
            with contextlib.suppress(Exception):
                await plugin.cancel_download_log_file()
            with contextlib.suppress(Exception):
                await stream.aclose()
            partial.unlink(missing_ok=True)


def _parameters(autopilot):
    from rcac_companion.flight.parameters import VehicleParameters

    return VehicleParameters(autopilot.param, types={PROFILE_PARAMETER: "INT32"})


async def set_identification_logging(autopilot) -> LoggingChange:
    """Add the system-identification and high-rate bits (8 | 16) to SDLOG_PROFILE."""
    from rcac_companion.flight.parameters import ParameterError

    params = _parameters(autopilot)
    try:
        before = int(await params.read(PROFILE_PARAMETER))
    except ParameterError as exc:
        raise LogDownloadError(f"the vehicle's logging profile cannot be read ({exc}): not "
                               "PX4's logger?") from None
    after = before | IDENTIFICATION_BITS
    if after == before:
        return LoggingChange(before, after, False, False)
    try:
        await params.write(PROFILE_PARAMETER, after)
    except ParameterError as exc:
        raise LogDownloadError(str(exc)) from None
    return LoggingChange(before, after, True, True)


async def restore_logging(autopilot, change: LoggingChange) -> None:
    """Put SDLOG_PROFILE back to ``change.before`` (if it was changed)."""
    from rcac_companion.flight.parameters import ParameterError

    if not change.changed:
        return
    try:
        await _parameters(autopilot).write(PROFILE_PARAMETER, change.before)
    except ParameterError as exc:
        raise LogDownloadError(str(exc)) from None


async def reboot(autopilot, timeout_s: float = 60.0) -> None:
    """Reboot the autopilot (MAVSDK action.reboot: MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN 1) and
    wait until it answers a parameter read again (a real PX4 is gone for a few seconds)."""
    try:
        await asyncio.wait_for(autopilot.action.reboot(), 10.0)
    except TimeoutError:
        raise LogDownloadError("the vehicle did not answer the reboot command") from None
    except Exception as exc:  # noqa: BLE001 - ActionError: denied (armed) or unsupported
        reason = getattr(getattr(exc, "result", None), "name", None) or str(exc)
        raise LogDownloadError(f"the vehicle refused to reboot ({reason}): is it armed?"
                               ) from None
    t0 = time.monotonic()
    await asyncio.sleep(2.0)
    while True:
        try:
            await asyncio.wait_for(autopilot.param.get_param_int(PROFILE_PARAMETER), 3.0)
            return
        except Exception:  # noqa: BLE001 - still booting
            if time.monotonic() - t0 > timeout_s:
                raise LogDownloadError(f"the vehicle did not come back within {timeout_s:g} s "
                                       "of the reboot") from None
            await asyncio.sleep(1.0)
