"""One ``fly``: from the parameter set to a landed vehicle and a summary.

1. Resolve what to upload, before any connection: a gains file mapped to PX4 parameters
   exactly as ``validate`` maps them (matched mapping, x/y mean; out-of-range values refused
   unless ``clamp``, which brings them in with compensation as ``validate`` does), or a PX4
   parameter set (``baseline``: PX4 v1.15 defaults of the vehicle profile's airframe;
   ``degraded``: every default gain x 0.5; or a ``.params`` / ``.json`` file). Check the
   mission against the geofence.
2. Start the embedded simulated vehicle unless a URL is given; connect; name the vehicle;
   wait until it is healthy.
3. Read every parameter the flight will change and write the backup (QGC ``.params``) beside
   the flight's outputs; print the diff. ``dry_run`` stops here.
4. Upload with read-back; on any failure restore the backup (verified) and stop.
5. Fly (:class:`rcac_companion.flight.offboard_flight.OffboardFlight`), recorded. A flight
   that fell behind its clock (:mod:`rcac_companion.flight.flight_timing`: the vehicle slower
   than its speed factor, setpoint or telemetry gaps, the scored seconds affected) ends with
   a WARNING line, in the summary's ``timing`` and in the recording (``/timing``, metadata
   ``timing``, the line in ``/log``).
6. Put back the flight parameters (always) and, with ``restore_after``, the gains. A flight
   that ended in the ringing abort (:mod:`rcac_companion.flight.ringing`) had its gains put
   back in the air already, verified (``restored_in_air``), before the landing.

Flight parameters, set for the flight only (backed up, uploaded and verified with the gains,
restored after landing): MIS_TAKEOFF_ALT, the mission's start altitude (PX4's take-off
height), and the link-loss action. With ``link_loss="land"`` (default) NAV_DLL_ACT = 3, so
that a lost link ends in PX4's "hold, then land" (offboard loss after COM_OF_LOSS_T: with no
RC, Position mode holds; data link loss after COM_DL_LOSS_T: Hold for COM_FAIL_ACT_T, then
Land); ``"hold"`` sets 1 (hold until the link returns); ``"keep"`` leaves the vehicle's.
"""

from __future__ import annotations

import asyncio
import json
import math
import signal
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

from rcac_companion.errors import RcacError
from rcac_companion.flight.connection import (
    Autopilot,
    connect,
    parse_connection_url,
    wait_healthy,
)
from rcac_companion.flight.offboard_flight import FlightOutcome, FlightPlan, OffboardFlight
from rcac_companion.flight.parameters import (
    ParameterError,
    VehicleParameters,
    mav_type,
    parameter_diff,
)
from rcac_companion.flight.ringing import RingingLimits, check_mission_tilt
from sim.px4_parameters import GAIN_PARAMETERS, PX4_PARAMETERS, px4_defaults
from sim.vehicle_profile import VehicleProfile

LINK_LOSS_ACTIONS = {"land": 3, "hold": 1}
PARAMETER_SETS = ("baseline", "degraded")


@dataclass
class ParameterSource:
    """What a flight uploads: ``kind`` "gains" (a gains file), "set" (baseline / degraded) or
    "file" (.params / .json); ``values`` the PX4 parameters; ``notes`` the mapping report."""

    kind: str
    label: str
    values: dict[str, float]
    path: Path | None = None
    notes: list[str] = field(default_factory=list)
    types: dict[str, str] = field(default_factory=dict)


def gains_parameters(path: Path, vehicle: VehicleProfile, clamp: bool,
                     mapping: str = "matched", xy: str = "mean",
                     min_phase_margin_deg: float = 45.0) -> ParameterSource:
    """A gains file mapped as ``validate`` maps it (the attitude loops' phase margin
    enforced on the vehicle profile); out of PX4's ranges refused without ``clamp`` (the
    error lists every value and says to use --clamp)."""
    from rcac_companion.gains import load_gains
    from rcac_companion.transfer.px4_mapping import (
        Mapping,
        gains_to_px4,
        sign_warnings,
        with_phase_margin,
    )

    gains = load_gains(path)
    mapped = with_phase_margin(gains_to_px4(gains.values, vehicle, Mapping.parse(mapping), xy,
                                            clamp=clamp),
                               vehicle, None, min_phase_margin_deg)
    return ParameterSource("gains", f"learned ({path.name})", dict(mapped.values), path,
                           mapped.report() + sign_warnings(mapped))


def named_parameters(name: str, vehicle: VehicleProfile) -> ParameterSource:
    """``baseline`` (PX4 v1.15 defaults with the airframe's values) or ``degraded`` (every
    gain of GAIN_PARAMETERS x 0.5), over the names a learned upload sets."""
    defaults = px4_defaults(vehicle.px4_airframe)
    names = [*GAIN_PARAMETERS, "MC_ROLLRATE_K", "MC_PITCHRATE_K", "MC_YAWRATE_K"]
    values = {n: defaults[n] for n in names}
    if name == "degraded":
        values.update({n: 0.5 * defaults[n] for n in GAIN_PARAMETERS})
    return ParameterSource("set", name, values)


def file_parameters(path: Path) -> ParameterSource:
    """A QGroundControl ``.params`` file, or the JSON ``params export`` writes."""
    from rcac_companion.transfer.px4_mapping import read_qgc_params_typed

    if path.suffix == ".json":
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise RcacError(f"{path}: not a readable JSON parameter file ({exc})") from None
        values = doc.get("parameters", doc) if isinstance(doc, dict) else None
        if not isinstance(values, dict) or not values:
            raise RcacError(f"{path}: expected {{\"parameters\": {{NAME: value}}}}")
        out = {}
        for k, v in values.items():
            if not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(v):
                raise RcacError(f"{path}: {k} = {v!r} is not a finite number")
            out[str(k)] = float(v)
        return ParameterSource("file", path.name, out, path)
    values, types = read_qgc_params_typed(path)
    return ParameterSource("file", path.name, values, path, types=types)


async def check_airframe(params: VehicleParameters, vehicle: VehicleProfile) -> list[str]:
    """Compare the vehicle's control allocation (CA_*) and MPC_THR_HOVER with the profile
    the gains are mapped for, before anything is changed: a different rotor count refuses
    (RcacError), a different mixer or hover thrust warns (the torque per unit and the thrust
    scale of the mapping would be off). Returns the lines to say."""
    import dataclasses

    import numpy as np

    from sim.vehicle_profile import Allocation

    r = vehicle.rotors
    params.types.setdefault("CA_ROTOR_COUNT", "INT32")
    try:
        count = int(await params.read("CA_ROTOR_COUNT"))
    except ParameterError:
        return ["the vehicle reports no CA_ROTOR_COUNT: its control allocation is not "
                f"checked against the profile {vehicle.name!r}"]
    if count != r.count:
        raise RcacError(f"the vehicle has {count} rotors (CA_ROTOR_COUNT), the profile "
                        f"{vehicle.name!r} {r.count}: give its profile with --vehicle PATH; "
                        "nothing was changed")
    names = [f"CA_ROTOR{i}_{k}" for i in range(count) for k in ("PX", "PY", "KM")]
    got = await params.read_many(names)
    alloc = Allocation(tuple((got[f"CA_ROTOR{i}_PX"], got[f"CA_ROTOR{i}_PY"])
                             for i in range(count)),
                       tuple(got[f"CA_ROTOR{i}_KM"] for i in range(count)))
    lines = []
    try:
        theirs = dataclasses.replace(r, allocation=alloc).normalized_mixer()
    except ValueError as exc:
        return [f"the vehicle's CA_* allocation cannot be used ({exc}): not checked"]
    diff = float(np.max(np.abs(theirs[:, 1:] - r.normalized_mixer()[:, 1:])))
    if diff > 0.05:
        lines.append(f"WARNING the vehicle's control allocation (CA_ROTORi_PX/PY/KM) mixes "
                     f"differently from the profile {vehicle.name!r} (up to {diff:.2f} per "
                     "unit command): the mapping's torque per unit would be off; give the "
                     "vehicle's own profile with --vehicle PATH")
    hover = await params.read("MPC_THR_HOVER")
    expected = vehicle.hover_thrust_fraction
    if abs(hover - expected) > 0.15 * expected:
        lines.append(f"WARNING MPC_THR_HOVER is {hover:.3g} on the vehicle, the profile "
                     f"{vehicle.name!r} hovers at {expected:.3g}: its mass or thrust may be off")
    return lines


def ringing_warnings(source: ParameterSource, vehicle: VehicleProfile) -> list[str]:
    """One line per axis whose attitude loop has less than 30 deg of phase margin with these
    parameters on the vehicle profile (it would ring: rcac_companion.transfer.loop_margins)."""
    from rcac_companion.transfer.loop_margins import margins

    if vehicle.rotors is None:
        return []
    from sim.environment import TargetEnvironment

    return [f"WARNING {m.describe()}: below 30 deg, these parameters will ring on "
            f"{vehicle.name}" for m in margins(source.values, vehicle,
                                               TargetEnvironment()).values() if m.ringing]


def check_values(source: ParameterSource, allow_out_of_range: bool = False, say=None) -> None:
    """Refuse values outside PX4's ranges of the parameters we know, before anything is sent;
    with ``allow_out_of_range`` say each one instead (PX4 itself stores them: its ranges are
    what ground stations enforce)."""
    problems = []
    for name, value in source.values.items():
        p = PX4_PARAMETERS.get(name)
        if p is None:
            continue  # a parameter of the vehicle this project does not model: sent as is
        if not p.in_range(value):
            problems.append(f"{name} = {value:.6g} outside [{p.minimum}, {p.maximum}] {p.unit}")
    if problems and not allow_out_of_range:
        hint = ("--clamp brings them into range, compensated; " if source.kind == "gains"
                else "")
        raise RcacError(f"{source.label}: {len(problems)} value(s) outside PX4 ranges ({hint}"
                        "--allow-out-of-range sends them as they are): " + "; ".join(problems))
    for problem in problems:
        if say is not None:
            say(f"OUT OF RANGE, sent as it is (--allow-out-of-range): {problem}")


@dataclass
class FlyRequest:
    """Everything one ``fly`` needs (the CLI fills it)."""

    plan: FlightPlan
    source: ParameterSource
    vehicle: VehicleProfile
    connect_url: str | None = None
    out_stem: Path = Path("logs/flights/flight")
    record: bool = True
    record_path: Path | None = None
    rerun: str | None = None
    dry_run: bool = False
    restore_after: bool = False
    allow_out_of_range: bool = False
    link_loss: str = "land"
    ringing: RingingLimits | None = field(default_factory=RingingLimits)  # None: not watched
    health_timeout_s: float = 90.0
    connect_timeout_s: float = 20.0
    sim_args: list[str] = field(default_factory=list)
    say: object = print
    # another flight than OffboardFlight, called with the same arguments (fly identify)
    flight_factory: object = None
    learning: object = None  # InFlightLearning (flight.inflight_learning): fly --learn-in-flight


def flight_stem(logs: Path, mission_name: str) -> Path:
    """``logs/flights/<UTC time>-<mission>`` (the recording adds .mcap, the backup
    -backup.params); ``-2``, ``-3``... if a flight of that second exists already."""
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    stem = logs / "flights" / f"{stamp}-{mission_name}"
    n = 1
    while any(stem.parent.glob(f"{stem.name}.*")) or any(stem.parent.glob(f"{stem.name}-b*")):
        n += 1
        stem = logs / "flights" / f"{stamp}-{mission_name}-{n}"
    return stem


def flight_parameters(link_loss: str, start_altitude_m: float) -> dict[str, float]:
    """The parameters a flight sets for itself (see the module docstring)."""
    values = {"MIS_TAKEOFF_ALT": float(start_altitude_m)}
    if link_loss != "keep":
        values["NAV_DLL_ACT"] = float(LINK_LOSS_ACTIONS[link_loss])
    return values


def write_backup(values: dict[str, float], path: Path, vehicle: str, comment: str) -> None:
    from rcac_companion.transfer.px4_mapping import write_qgc_params

    path.parent.mkdir(parents=True, exist_ok=True)
    write_qgc_params(values, path, vehicle, comment,
                     types={n: mav_type(n) for n in values})


class _Signals:
    """Ctrl-C and SIGTERM set the flight's stop event (the vehicle is then brought down
    safely); a second Ctrl-C ends at once."""

    def __init__(self, stop: asyncio.Event, flight_ref: list) -> None:
        self.stop, self.flight_ref, self.count = stop, flight_ref, 0

    def install(self) -> None:
        loop = asyncio.get_running_loop()
        for sig, name in ((signal.SIGINT, "interrupted (Ctrl-C)"),
                          (signal.SIGTERM, "terminated (SIGTERM)")):
            loop.add_signal_handler(sig, self._handler, name)

    def _handler(self, reason: str) -> None:
        self.count += 1
        if self.count > 1:
            raise KeyboardInterrupt
        if self.flight_ref:
            self.flight_ref[0].stop_reason = reason
        self.stop.set()

    def remove(self) -> None:
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)


async def fly_session(req: FlyRequest) -> dict:
    """Run one flight; returns the summary (the ``--json`` document). Raises RcacError for
    what stops it before take-off (bad input, no vehicle, refused parameters)."""
    from rcac_companion.flight.embedded_vehicle import EmbeddedVehicle

    say = req.say
    req.plan.check_geofence()
    check_mission_tilt(req.plan.reference, req.plan.duration_s, req.ringing,
                       req.plan.mission.name)
    check_values(req.source, req.allow_out_of_range, say)
    for line in ringing_warnings(req.source, req.vehicle):
        say(line)
    embedded = None
    url_text = req.connect_url
    if url_text is None:
        embedded = EmbeddedVehicle.flying(req.vehicle, list(req.sim_args),
                                          req.plan.speed_factor)
        say(f"no --connect: starting the simulated vehicle (instance {embedded.instance}, "
            f"speed x{req.plan.speed_factor:g})")
        await embedded.start_async(say)
        url_text = embedded.url
    try:
        url = parse_connection_url(url_text)
        return await _with_vehicle(req, url, embedded is not None)
    finally:
        if embedded is not None:
            embedded.stop()


async def _with_vehicle(req: FlyRequest, url, embedded: bool) -> dict:
    say = req.say
    stop = asyncio.Event()
    flight_ref: list = []
    signals = _Signals(stop, flight_ref)
    signals.install()
    ap: Autopilot | None = None
    try:
        ap = await connect(url, req.connect_timeout_s)
        ident = await ap.identify()
        say(f"connected on {url.text}: {ident.describe()}")
        if not embedded and ident.simulated is False:
            say("this is not the rcac-companion simulator: flying a real vehicle or PX4 SITL")
        say("waiting for the vehicle to be healthy ...")
        await wait_healthy(ap, req.health_timeout_s)
        if await ap.telemetry.armed() or await ap.telemetry.in_air():
            raise RcacError("the vehicle is armed or in the air: fly starts from a vehicle "
                            "disarmed on the ground; nothing was changed")
        params = VehicleParameters(ap.param, types=req.source.types)
        for line in await check_airframe(params, req.vehicle):
            say(line)
        safety = flight_parameters(req.link_loss, req.plan.mission.start_altitude_m)
        targets = {**req.source.values, **safety}
        current = await params.read_many(list(targets))
        backup_file = req.out_stem.with_name(req.out_stem.name + "-backup.params")
        write_backup(current, backup_file, req.vehicle.name,
                     f"backup before fly {req.plan.mission.name} from {url.text}")
        diff = parameter_diff(current, targets)
        changes = [r for r in diff if r["changes"]]
        say(f"parameter backup: {backup_file} ({len(current)} parameters); "
            f"{len(changes)} to change")
        summary = _summary_base(req, ident, url, backup_file, diff)
        if req.dry_run:
            summary.update(result="dry-run", reason="--dry-run: nothing uploaded, not flown")
            return summary
        if stop.is_set():
            raise RcacError("interrupted before the upload; nothing changed")
        report = await params.upload(targets, current, should_stop=stop.is_set)
        say(f"uploaded and verified {len(report.written) - len(report.unchanged)} parameters"
            + (f" ({len(report.unchanged)} already at their value, not written)"
               if report.unchanged else "")
            + (f" ({report.retries} retries)" if report.retries else ""))
        summary["uploaded"] = report.written
        summary["upload_retries"] = report.retries
        try:
            outcome = await _fly(req, ap, stop, flight_ref, current, report.written, summary)
        except Exception:
            # failed before the flight could start (a recording that cannot be opened, a
            # live view that cannot start): the vehicle never took off; put it all back
            left = await params.restore(current)
            say("not flown: every uploaded parameter restored" + (
                f" except {', '.join(left)}" if left else " (verified)"))
            raise
        summary.update(_outcome_json(outcome))
        await _restore_after(req, params, current, safety, outcome, summary, say)
        if req.learning is not None:
            from rcac_companion.flight.inflight_learning import finish_learning

            await finish_learning(req, params, outcome, summary, say)
        return summary
    finally:
        signals.remove()
        if ap is not None:
            ap.close()


async def _fly(req: FlyRequest, ap: Autopilot, stop, flight_ref, backup, flown, summary
               ) -> FlightOutcome:
    from rcac_companion.flight.display import FlightDisplay
    from rcac_companion.flight.flight_timing import warning_line

    observers = []
    recorder = live = None
    if req.record:
        recorder = _open_recorder(req, summary, backup, flown)
        observers.append(recorder)
    if req.rerun:
        live = _LiveAdapter(req.rerun, req.plan, gains=req.learning is not None)
        observers.append(live)
    display = FlightDisplay(enabled=req.say is not None)
    if req.learning is not None:
        from rcac_companion.flight.inflight_learning import learning_flight

        flight = await learning_flight(req, ap, observers, stop, display.update)
    else:
        flight = (req.flight_factory or OffboardFlight)(ap, req.plan, observers, stop,
                                                        display.update)
    flight_ref.append(flight)

    async def restore_gains():  # after ringing, in the air: the backup of what was flown
        values = {n: backup[n] for n in req.source.values}
        return values, await VehicleParameters(ap.param, types=req.source.types).restore(values)

    flight.watch_attitude(req.ringing, restore_gains)
    try:
        with display:
            outcome = await flight.run()
    finally:
        if recorder is not None:
            recorder.scoring(*flight.scoring_window)
        warnings = ap.log.drain()
        summary["mavsdk_warnings"] = len(warnings)
        summary["mavsdk_resends"] = sum("sending again" in text for _, _, text in warnings)
        if recorder is not None:
            for _t, level, text in warnings:  # MAVSDK's WARN, ERR: the log's levels
                level = {"warn": "warning", "err": "error"}.get(level, level)
                recorder.event(flight.now(), level if level in ("debug", "info", "warning",
                                                                 "error", "fatal")
                               else "warning", f"mavsdk: {text}")
        if live is not None:
            summary["rerun"] = live.close()
    late = warning_line(outcome.timing)
    if recorder is not None:
        if outcome.timing is not None:
            recorder.timing(outcome.timing, flight.timing.windows())
        if late:
            recorder.event(flight.now(), "warning", late)
        path = recorder.close("completed" if outcome.result == "completed" else "aborted")
        summary["recording"] = str(path)
    for t, level, text in outcome.events:
        if level in ("warning", "error") or text.startswith(("abort", "vehicle:", "ringing")):
            req.say(f"  [{t:6.1f} s] {text}")
    if late:
        req.say(late)
    return outcome


class _LiveAdapter:
    """The Rerun live view as a flight observer: opened once the mission origin is known (so
    that it can draw the reference path in place), fed every scored sample and every event."""

    def __init__(self, spec: str, plan: FlightPlan, gains: bool = False) -> None:
        from rcac_companion.records.rerun_sinks import import_rerun

        self.spec, self.plan, self.view, self.gains = spec, plan, None, gains
        import_rerun()  # half a second: now, not while the vehicle waits for the flight

    def origin(self, origin_ned_m) -> None:
        import numpy as np

        from rcac_companion.records.live import LiveView

        ts = np.linspace(0.0, self.plan.duration_s, int(self.plan.duration_s * 10) + 1)
        path = np.array([self.plan.reference(t)[0] for t in ts]) + origin_ned_m
        self.view = LiveView.open(self.spec, name=f"fly {self.plan.mission.name}",
                                  reference_path_ned_m=path, gains=self.gains)

    def sample(self, *args) -> None:
        if self.view is not None:
            self.view.sample(*args)

    def outer_gains(self, t_s: float, values) -> None:  # a learning flight's 9 outer gains
        if self.view is not None:
            self.view.gains(t_s, values)

    def event(self, t_s: float, level: str, text: str) -> None:
        if self.view is not None:
            self.view.event(t_s, f"{level}: {text}")

    def close(self) -> dict | None:
        return self.view.close() if self.view is not None else None


def _open_recorder(req: FlyRequest, summary: dict, backup: dict, flown: dict):
    from rcac_companion.records.recorder import FlightRecorder

    path = req.record_path or req.out_stem.with_suffix(".mcap")
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {k: summary[k] for k in ("mission", "vehicle", "parameters", "connection",
                                    "autopilot", "feedforward", "speed_factor") if k in summary}
    rec = FlightRecorder(path, mission_name=req.plan.mission.name, metadata=meta)
    rec.parameters(0.0, "backup", backup)
    rec.parameters(0.0, "flown", flown)
    try:
        rec.attachment("mission.toml", Path(req.plan.mission.source).read_bytes(),
                       "application/toml")
    except OSError:
        pass
    if req.source.path is not None:
        try:
            rec.attachment(req.source.path.name, req.source.path.read_bytes(),
                           "application/toml" if req.source.kind == "gains" else "text/plain")
        except OSError:
            pass
    return rec


def _summary_base(req: FlyRequest, ident, url, backup_file: Path, diff: list) -> dict:
    return {
        "result": None, "reason": None,
        "rms": None,
        "recording": None,
        "params_backup": str(backup_file),
        "uploaded": {},
        "mission": req.plan.mission.name,
        "duration_s": req.plan.duration_s,
        "settle_s": req.plan.settle_s,
        "feedforward": req.plan.feedforward,
        "speed_factor": req.plan.speed_factor,
        "vehicle": req.vehicle.name,
        "parameters": req.source.label,
        "parameter_notes": req.source.notes,
        "connection": url.text,
        "autopilot": ident.describe(),
        "simulated": ident.simulated,
        "diff": diff,
    }


def _outcome_json(o: FlightOutcome) -> dict:
    return {
        "result": o.result, "reason": o.reason, "phase": o.phase,
        "rms": o.rms, "stats": o.stats,
        "landed": o.landed, "disarmed": o.disarmed, "link_lost": o.link_lost,
        "setpoints_sent": o.setpoints_sent, "origin_ned_m": o.origin_ned_m,
        "timing": o.timing,
        "ringing": o.ringing, "restored_in_air": o.restored_in_air,
        "events": [{"t_s": round(t, 3), "level": lv, "text": tx} for t, lv, tx in o.events],
        **getattr(o, "extra", {}),
    }


async def _restore_after(req: FlyRequest, params: VehicleParameters, backup: dict,
                         safety: dict, outcome: FlightOutcome, summary: dict, say) -> None:
    """Put back the flight parameters (always) and the gains (``restore_after``), when the
    link allows; say what is left on the vehicle."""
    names = list(safety) + ([n for n in req.source.values] if req.restore_after else [])
    if not names:
        summary["restored"] = []
        return
    if outcome.link_lost:
        summary["restored"] = []
        summary["left_changed"] = sorted(names)
        say(f"link lost: parameters NOT restored ({', '.join(sorted(names))}); restore them "
            f"with `rcac-companion params restore {summary['params_backup']} --connect URL`")
        return
    left = await params.restore({n: backup[n] for n in names})
    summary["restored"] = [n for n in names if n not in left]
    if left:
        summary["left_changed"] = left
        say(f"could not restore {', '.join(left)}: run `rcac-companion params restore "
            f"{summary['params_backup']} --connect URL`")
    else:
        what = "gains and flight parameters" if req.restore_after else "flight parameters"
        say(f"restored the {what} from the backup (verified)")
