"""PX4 parameters on a vehicle: read, back up, upload with read-back, roll back, restore.

Every write goes through MAVSDK's parameter client (PARAM_SET, success only when a
PARAM_VALUE echoes the value and type), and is then **read back** by name
(PARAM_REQUEST_READ) and compared: REAL32 values as float32 (what PX4 stores), INT32 exactly.
A write that fails or reads back wrong (after ``attempts`` tries: packet loss costs a retry,
not the flight) stops the upload, and every parameter of the upload is put back to its
backed-up value, each read back again. Only if that restore itself fails are parameters left
changed, and the error then says which, with the command that restores them.

Types come from the PX4 table (:mod:`sim.px4_parameters`); a name PX4 does not have there is
read as a float unless a ``.params`` file says otherwise.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rcac_companion.errors import RcacError
from sim.px4_parameters import PX4_PARAMETERS


class ParameterError(RcacError):
    """A parameter could not be read, written or verified."""


def mav_type(name: str, types: dict[str, str] | None = None) -> str:
    """``"REAL32"`` or ``"INT32"`` for a PX4 parameter name."""
    if types and name in types:
        return types[name]
    p = PX4_PARAMETERS.get(name)
    return p.mav_type if p is not None else "REAL32"


def stored_value(value: float, kind: str) -> float:
    """What PX4 keeps of ``value``: the nearest float32, or the integer."""
    return float(int(value)) if kind == "INT32" else float(np.float32(value))


def same_value(a: float, b: float, kind: str) -> bool:
    return stored_value(a, kind) == stored_value(b, kind)


@dataclass
class UploadReport:
    """What an upload did.

    Attributes:
        written: name -> value on the vehicle: read back after writing, or as the backup
            read it (``unchanged``).
        retries: extra write or read attempts that packet loss cost.
        unchanged: names already at the target value (not written: the backup read them at
            that value just before; a write would cost a round trip and a flash write on the
            vehicle for nothing).
    """

    written: dict[str, float] = field(default_factory=dict)
    retries: int = 0
    unchanged: list[str] = field(default_factory=list)


class VehicleParameters:
    """Parameter access on one connected autopilot.

    Args:
        param: MAVSDK's ``ParamAsync`` plugin of the system.
        attempts: tries per read or write before giving up (each try is MAVSDK's own
            PARAM_SET / PARAM_REQUEST_READ with its retries).
        types: name -> MAVLink type for names outside the PX4 table.
    """

    def __init__(self, param, attempts: int = 3, types: dict[str, str] | None = None) -> None:
        self.param = param
        self.attempts = attempts
        self.types = dict(types or {})
        self.retries = 0

    async def read(self, name: str) -> float:
        kind = mav_type(name, self.types)
        last = None
        for attempt in range(self.attempts):
            try:
                if kind == "INT32":
                    return float(await self.param.get_param_int(name))
                return float(await self.param.get_param_float(name))
            except Exception as exc:  # noqa: BLE001 - MavsdkError and its kin, reported below
                last = exc
                if attempt + 1 < self.attempts:
                    self.retries += 1
        raise ParameterError(f"{name}: could not be read from the vehicle "
                             f"({_reason(last)})")

    async def read_many(self, names, progress: Callable[[float], None] | None = None
                        ) -> dict[str, float]:
        out = {}
        for i, name in enumerate(names):
            out[name] = await self.read(name)
            if progress:
                progress((i + 1) / len(names))
        return out

    async def write(self, name: str, value: float) -> float:
        """Write and read back; returns the value read back. Raises ParameterError naming
        the parameter when the vehicle does not take the value."""
        kind = mav_type(name, self.types)
        if not math.isfinite(value):
            raise ParameterError(f"{name} = {value!r}: not a finite number, not sent")
        last = None
        for attempt in range(self.attempts):
            try:
                if kind == "INT32":
                    await self.param.set_param_int(name, int(value))
                else:
                    await self.param.set_param_float(name, float(value))
                back = await self.read(name)
                if same_value(back, value, kind):
                    return back
                last = f"it reads back {back:.6g}"
            except ParameterError:
                raise
            except Exception as exc:  # noqa: BLE001
                last = _reason(exc)
            if attempt + 1 < self.attempts:
                self.retries += 1
        current = None
        try:
            current = await self.read(name)
        except ParameterError:
            pass
        now = f"; the vehicle reads {current:.6g}" if current is not None else ""
        raise ParameterError(f"{name}: the vehicle did not take {value:.6g} ({last}){now}")

    async def upload(self, values: dict[str, float], backup: dict[str, float],
                     progress: Callable[[float], None] | None = None,
                     should_stop: Callable[[], bool] | None = None) -> UploadReport:
        """Write ``values`` one by one, each read back; a name whose ``backup`` (read just
        before) already holds its value is not written. On any failure (or ``should_stop()``
        turning true between two writes) put every name written back to ``backup``
        (verified), then raise the failure, saying the restore was verified (or, if it was
        not, which parameters are left changed)."""
        missing = [n for n in values if n not in backup]
        if missing:
            raise ParameterError(f"no backup of {', '.join(missing)}: not uploading")
        report = UploadReport()
        start_retries = self.retries
        try:
            for i, (name, value) in enumerate(values.items()):
                if should_stop is not None and should_stop():
                    raise ParameterError("interrupted during the upload")
                if same_value(backup[name], value, mav_type(name, self.types)):
                    report.unchanged.append(name)
                    report.written[name] = backup[name]
                    continue
                report.written[name] = await self.write(name, value)
                if progress:
                    progress((i + 1) / len(values))
        except (ParameterError, asyncio.CancelledError) as exc:
            failure = str(exc) if isinstance(exc, ParameterError) else "upload interrupted"
            left = await self.restore({n: backup[n] for n in values
                                       if n not in report.unchanged})
            if left:
                raise ParameterError(
                    f"{failure}; RESTORE FAILED, left changed on the vehicle: "
                    f"{', '.join(left)} (run `rcac-companion params restore BACKUP`)") from None
            raise ParameterError(f"{failure}; every parameter of the upload was restored to "
                                 "its previous value and verified") from None
        report.retries = self.retries - start_retries
        return report

    async def restore(self, backup: dict[str, float]) -> list[str]:
        """Write back ``backup``, each read back; returns the names that could not be
        restored (empty when all were)."""
        left = []
        for name, value in backup.items():
            try:
                await self.write(name, value)
            except ParameterError:
                left.append(name)
        return left


def _reason(exc) -> str:
    if exc is None:
        return "no answer"
    result = getattr(exc, "result", None)
    if result is not None and hasattr(result, "name"):
        return {"TIMEOUT": "no answer in time", "WRONG_TYPE": "wrong type",
                "PARAM_NAME_TOO_LONG": "name too long", "NO_SYSTEM": "no vehicle",
                "CONNECTION_ERROR": "connection error"}.get(result.name, result.name.lower())
    return str(exc) or type(exc).__name__


def parameter_diff(current: dict[str, float], target: dict[str, float]) -> list[dict]:
    """Rows ``{name, current, target, changes}`` for every target name, in order."""
    rows = []
    for name, value in target.items():
        kind = mav_type(name)
        cur = current.get(name)
        rows.append({"name": name, "current": cur, "target": stored_value(value, kind),
                     "changes": cur is None or not same_value(cur, value, kind)})
    return rows


def backup_path_for(stem: Path) -> Path:
    """The backup file beside a flight's outputs (``<stem>-backup.params``)."""
    return stem.with_name(stem.name + "-backup.params")
