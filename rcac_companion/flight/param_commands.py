"""``params diff | upload | backup | restore`` on a connected vehicle: the steps of ``fly``
on their own. Each connects (or starts the embedded simulated vehicle when no URL is given),
waits for the vehicle, does its step and closes.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from pathlib import Path

from rcac_companion.errors import RcacError
from rcac_companion.flight.connection import Autopilot, connect, parse_connection_url
from rcac_companion.flight.parameters import VehicleParameters, mav_type, parameter_diff
from rcac_companion.flight.session import ParameterSource, write_backup


async def with_autopilot(url_text: str | None, vehicle, say,
                         work: Callable[[Autopilot], Awaitable[dict]],
                         connect_timeout_s: float = 20.0) -> dict:
    """Run ``work`` on a connected autopilot (the embedded simulated vehicle flying
    ``vehicle``, a profile, if no URL)."""

    from rcac_companion.flight.embedded_vehicle import EmbeddedVehicle

    embedded = None
    if url_text is None:
        embedded = EmbeddedVehicle.flying(vehicle, ["--boot-time", "0"], 1.0)
        say(f"no --connect: using a fresh simulated vehicle (instance {embedded.instance}); "
            "give --connect URL for a real one")
        await embedded.start_async(say)
        url_text = embedded.url
    ap = None
    try:
        ap = await connect(parse_connection_url(url_text), connect_timeout_s)
        ident = await ap.identify()
        say(f"connected on {url_text}: {ident.describe()}")
        doc = await work(ap)
        doc["connection"] = url_text
        doc["autopilot"] = ident.describe()
        return doc
    finally:
        if ap is not None:
            ap.close()
        if embedded is not None:
            embedded.stop()


async def diff(ap: Autopilot, source: ParameterSource) -> dict:
    params = VehicleParameters(ap.param, types=source.types)
    current = await params.read_many(list(source.values))
    return {"parameters": source.label, "diff": parameter_diff(current, source.values)}


async def upload(ap: Autopilot, source: ParameterSource, backup_file: Path, vehicle: str,
                 say) -> dict:
    params = VehicleParameters(ap.param, types=source.types)
    current = await params.read_many(list(source.values))
    write_backup(current, backup_file, vehicle, f"backup before params upload of {source.label}")
    say(f"backup of {len(current)} parameters: {backup_file}")
    report = await params.upload(source.values, current)
    return {"parameters": source.label, "uploaded": report.written, "retries": report.retries,
            "params_backup": str(backup_file), "diff": parameter_diff(current, source.values)}


async def backup(ap: Autopilot, names: list[str] | None, out: Path, vehicle: str) -> dict:
    """Back up ``names`` (None: every parameter the vehicle lists)."""
    if names is None:
        allp = await ap.param.get_all_params()
        values = {p.name: float(p.value) for p in allp.float_params}
        ints = {p.name: float(p.value) for p in allp.int_params}
        values.update(ints)
        types = {n: "INT32" for n in ints} | {n: "REAL32" for n in values if n not in ints}
    else:
        params = VehicleParameters(ap.param)
        values = await params.read_many(names)
        types = {n: mav_type(n) for n in names}
    if not values:
        raise RcacError("the vehicle listed no parameters")
    from rcac_companion.transfer.px4_mapping import write_qgc_params

    out.parent.mkdir(parents=True, exist_ok=True)
    write_qgc_params(values, out, vehicle, "backup by rcac-companion params backup", types)
    return {"params_backup": str(out), "count": len(values)}


async def restore(ap: Autopilot, source: ParameterSource) -> dict:
    params = VehicleParameters(ap.param, types=source.types)
    left = await params.restore(source.values)
    if left:
        raise RcacError(f"could not restore {', '.join(left)} (the rest was restored and "
                        "verified)")
    return {"restored": sorted(source.values), "from": str(source.path)}
