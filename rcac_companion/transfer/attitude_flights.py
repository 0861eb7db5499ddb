"""Predicting an attitude-setpoint flight (``fly identify``'s): the vehicle profile checked
against the flight it came from.

An identification flight is flown on offboard attitude setpoints, not on a position mission,
so ``validate --against`` predicts it the way it was flown: every stretch of attitude
setpoints (a *span*: setpoints closer than :data:`SPAN_GAP_S` together, at least
:data:`MIN_SPAN_S` long) is replayed in the simulated vehicle's physics
(:class:`sim.vehicle_model.VehicleModel`: the target plant under the PX4-like cascade with
the parameters the flight flew, on the profile and environment asked for), starting from the
state the flight's estimate had at the span's start (position, velocity, attitude, body
rates; rotors at hover), fed the recorded setpoints (quaternion and collective thrust, held
from one to the next, as PX4 holds them) frame by frame. The replay is open loop in
position: the companion's own position hold under the excitation is replayed as the
setpoints it produced, so what is compared is the attitude response, not where the vehicle
drifted.

Scored over the spans, on the estimate (what PX4's controller saw) in both: roll and pitch
standard deviation, the largest tilt, roll-, pitch- and yaw-rate RMS (the keys of
:data:`ATTITUDE_KEYS`), and the time-history fit of roll, pitch and yaw rate
(:func:`fit_percent`: 100 % = the prediction is the flight; 0 % = no better than the
flight's mean; none for an axis the flight did not excite, :data:`MIN_ANGLE_STD_DEG`).
Nothing of the flight enters the prediction but its setpoints, its parameters and each
span's initial state.

The app's MCAP recordings carry the setpoints sent (``/samples/attitude_setpoint``); a PX4
ULog of the same flight does not say which attitude setpoints came from offboard, and is
refused with that said. Times are the recording's seconds; angles [rad] inside, [deg] in the
figures that say so; body FRD, NED.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rcac_companion.errors import RcacError
from sim.px4_parameters import CONTROL_PARAMETERS

ATTITUDE_SP_TOPIC = "/samples/attitude_setpoint"
SETPOINT_KEYS = ("t_s", "qw", "qx", "qy", "qz", "roll_rate_rad_s", "pitch_rate_rad_s",
                 "yaw_rate_rad_s", "thrust")
SPAN_GAP_S = 0.2  # attitude setpoints farther apart than this end a span [s]
MIN_SPAN_S = 1.0  # shorter spans are not replayed [s]
ATTITUDE_KEYS = ("roll_std_deg", "pitch_std_deg", "tilt_max_deg", "roll_rate_rms",
                 "pitch_rate_rms", "yaw_rate_rms")
FIT_KEYS = ("roll_fit_pct", "pitch_fit_pct", "yaw_rate_fit_pct")
# below these standard deviations an axis was not excited: no fit is reported for it
MIN_ANGLE_STD_DEG, MIN_RATE_STD_RAD_S = 0.5, 0.05


@dataclass
class AttitudeFlight:
    """An attitude-setpoint flight prepared for the prediction (times: the recording's [s]).

    Attributes:
        path, label: the file and its name in tables.
        spans: [(t0, t1)] the replayed stretches of attitude setpoints.
        setpoint_t: (n,) send times; setpoint_q: (n, 4) quaternions (w, x, y, z) body FRD ->
            NED; setpoint_thrust: (n,) normalized collective thrust [0, 1].
        parameters: the PX4 control parameters flown (name -> value).
        t, position, velocity: the estimate, NED [m], [m/s].
        attitude_t, euler: roll, pitch, yaw [rad] of the estimate; rates_t, rates: body rates
            [rad/s, FRD].
        real: the flight's figures over the spans (:data:`ATTITUDE_KEYS`).
    """

    path: Path
    label: str
    spans: list[tuple[float, float]]
    setpoint_t: np.ndarray
    setpoint_q: np.ndarray
    setpoint_thrust: np.ndarray
    parameters: dict[str, float]
    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    attitude_t: np.ndarray
    euler: np.ndarray
    rates_t: np.ndarray
    rates: np.ndarray
    real: dict[str, float | None] = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        """Seconds of flight replayed (the spans together)."""
        return float(sum(b - a for a, b in self.spans))


def setpoint_spans(t: np.ndarray, gap_s: float = SPAN_GAP_S, min_s: float = MIN_SPAN_S
                   ) -> list[tuple[float, float]]:
    """Stretches of a setpoint stream sent at times ``t`` [s] (sorted): consecutive setpoints
    at most ``gap_s`` apart; stretches shorter than ``min_s`` left out."""
    t = np.asarray(t, dtype=float)
    if t.size < 2:
        return []
    breaks = np.flatnonzero(np.diff(t) > gap_s)
    starts = np.concatenate(([0], breaks + 1))
    ends = np.concatenate((breaks, [t.size - 1]))
    return [(float(t[a]), float(t[b])) for a, b in zip(starts, ends) if t[b] - t[a] >= min_s]


def fit_percent(measured: np.ndarray, predicted: np.ndarray, min_std: float = 0.0
                ) -> float | None:
    """Normalized-RMS fit [%] of a prediction: 100 (1 - |pred - meas| / |meas - mean(meas)|),
    as system identification reports it (MATLAB's ``compare``); None for a signal whose
    standard deviation is at most ``min_std`` (not excited: its fit would score noise)."""
    m, p = np.asarray(measured, dtype=float), np.asarray(predicted, dtype=float)
    ok = np.isfinite(m) & np.isfinite(p)
    if ok.sum() < 3:
        return None
    spread = np.linalg.norm(m[ok] - m[ok].mean())
    if spread <= 1e-12 or np.std(m[ok]) <= min_std:
        return None
    return float(100.0 * (1.0 - np.linalg.norm(p[ok] - m[ok]) / spread))


def attitude_figures(euler: np.ndarray, rates: np.ndarray) -> dict[str, float | None]:
    """The figures of :data:`ATTITUDE_KEYS` of attitude samples (roll, pitch, yaw [rad]) and
    body rates [rad/s] on one time base (equal weights: uniform sampling is assumed)."""
    if euler.shape[0] < 3:
        return dict.fromkeys(ATTITUDE_KEYS)
    roll, pitch = euler[:, 0], euler[:, 1]
    tilt = np.degrees(np.arccos(np.clip(np.cos(roll) * np.cos(pitch), -1.0, 1.0)))
    return {"roll_std_deg": float(np.degrees(np.std(roll))),
            "pitch_std_deg": float(np.degrees(np.std(pitch))),
            "tilt_max_deg": float(tilt.max()),
            "roll_rate_rms": float(np.sqrt(np.mean(rates[:, 0] ** 2))),
            "pitch_rate_rms": float(np.sqrt(np.mean(rates[:, 1] ** 2))),
            "yaw_rate_rms": float(np.sqrt(np.mean(rates[:, 2] ** 2)))}


def _interp(t_new: np.ndarray, t: np.ndarray, v: np.ndarray, angular: bool = False
            ) -> np.ndarray:
    if angular:
        v = np.unwrap(v, axis=0)
    out = np.column_stack([np.interp(t_new, t, v[:, i]) for i in range(v.shape[1])])
    if angular:
        out = (out + np.pi) % (2.0 * np.pi) - np.pi
    return out


def load_attitude_flight(path: Path) -> AttitudeFlight | None:
    """The attitude-setpoint flight recorded at ``path``, or None when the recording has no
    span of attitude setpoints (a mission flight: :mod:`real_flights` predicts those).

    Raises:
        RcacError: a PX4 ULog (it does not tell offboard attitude setpoints from the position
            controller's), or a recording without the estimate the replay starts from.
    """
    from rcac_companion.records.mcap_reader import sample_columns
    from rcac_companion.records.mcap_scan import scan_mcap
    from rcac_companion.records.read_log import read_flight_log

    path = Path(path)
    log = read_flight_log(path)
    if log.kind != "mcap":
        return None
    scan = scan_mcap(path, {ATTITUDE_SP_TOPIC})
    if not scan.messages.get(ATTITUDE_SP_TOPIC):
        return None
    sp = sample_columns(scan, ATTITUDE_SP_TOPIC, SETPOINT_KEYS)
    t = sp["t_s"]
    q = np.column_stack([sp[k] for k in ("qw", "qx", "qy", "qz")])
    thrust = sp["thrust"]
    ok = np.isfinite(t) & np.all(np.isfinite(q), axis=1) & np.isfinite(thrust)
    t, q, thrust = t[ok], q[ok], thrust[ok]
    spans = setpoint_spans(t)
    if not spans:
        return None
    if log.attitude is None or log.rates is None:
        raise RcacError(f"{path}: attitude setpoints but no attitude or body rates recorded: "
                        "nothing to compare the prediction with")
    params = dict(log.parameters)
    first = spans[0][0]
    for tc, name, value in log.parameter_changes:
        if tc <= first:
            params[name] = value
    flight = AttitudeFlight(
        path=path, label=path.name.split(".")[0], spans=spans, setpoint_t=t, setpoint_q=q,
        setpoint_thrust=thrust,
        parameters={n: params[n] for n in CONTROL_PARAMETERS if n in params},
        t=log.t, position=log.position, velocity=log.velocity, attitude_t=log.attitude.t,
        euler=log.attitude.value, rates_t=log.rates.t, rates=log.rates.value)
    euler, rates = flight_samples(flight, frame_s=0.01)
    flight.real = attitude_figures(euler, rates)
    return flight


def span_times(span: tuple[float, float], frame_s: float) -> np.ndarray:
    """The frame times of a span's replay [s]: from its start, ``frame_s`` apart."""
    # a span of a whole number of frames keeps its last one (1.05-1.45 s at 0.01 s: 41
    # frames; the float quotient 39.999... floored to 39 dropped it)
    n = int(math.floor((span[1] - span[0]) / frame_s + 1e-9)) + 1
    return span[0] + frame_s * np.arange(n)


def flight_samples(flight: AttitudeFlight, frame_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The flight's own estimate (euler (m, 3) [rad], rates (m, 3) [rad/s]) on the replay's
    frame times, the spans concatenated."""
    times = np.concatenate([span_times(s, frame_s) for s in flight.spans])
    return (_interp(times, flight.attitude_t, flight.euler, angular=True),
            _interp(times, flight.rates_t, flight.rates))


def replay_span(flight: AttitudeFlight, span: tuple[float, float], vehicle, environment,
                seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One span flown by the model: (t (m,), euler (m, 3) [rad], rates (m, 3) [rad/s]) of its
    estimate at the frame times :func:`span_times` (10-ms frames)."""
    from rcac_companion.records.attitude import euler321_to_quaternion, quaternion_to_euler321
    from sim.px4_parameters import px4_defaults
    from sim.vehicle_model import Setpoint, VehicleModel

    t0 = span[0]
    pos = _interp(np.array([t0]), flight.t, flight.position)[0]
    vel = _interp(np.array([t0]), flight.t, flight.velocity)[0]
    e0 = _interp(np.array([t0]), flight.attitude_t, flight.euler, angular=True)[0]
    w0 = _interp(np.array([t0]), flight.rates_t, flight.rates)[0]
    model = VehicleModel(vehicle, environment, seed=seed, start_ned_m=tuple(pos),
                         yaw_rad=float(e0[2]))
    model.ground_z_m = float(pos[2]) + 1e3  # in the air: no ground within reach of a span
    r = vehicle.rotors
    model.x[0:3], model.x[3:6] = pos, vel
    model.x[6:10] = euler321_to_quaternion(np.asarray(e0, dtype=float)[None, :])[0]
    model.x[10:13] = w0
    model.x[13:] = r.state_for_thrust(vehicle.hover_thrust_n / r.count)
    model.line[:, :13] = model.x[:13]
    model.meas[:] = model.x[:13]
    model.set_parameters(px4_defaults(vehicle.px4_airframe) | flight.parameters)
    model.set_active(True)
    times = span_times(span, model.frame_s)
    quats = np.empty((times.size, 4))
    rates = np.empty((times.size, 3))
    idx = np.searchsorted(flight.setpoint_t, times, side="right") - 1
    for k in range(times.size):
        i = max(int(idx[k]), 0)
        q = flight.setpoint_q[i]
        model.set_setpoint(Setpoint(position_ned_m=tuple(pos), attitude_q=tuple(q),
                                    thrust=float(flight.setpoint_thrust[i])))
        est = model.estimate
        quats[k] = est[6:10]
        rates[k] = est[10:13]
        if k + 1 < times.size:
            model.advance_frame()
    euler = quaternion_to_euler321(quats)
    if not (np.all(np.isfinite(euler)) and np.all(np.isfinite(rates))):
        raise RcacError(f"{flight.path}: the replay of {t0:.1f}-{span[1]:.1f} s diverged")
    return times, euler, rates


def predict_attitude_flight(flight: AttitudeFlight, vehicle, environment, seeds: int = 3
                            ) -> dict:
    """The model's figures for ``flight`` (mean over seeds 0..seeds-1), keys
    :data:`ATTITUDE_KEYS` and :data:`FIT_KEYS` (the fit of its time histories to the
    flight's), plus ``"unstable"`` (messages) for seeds whose replay diverged."""
    real_euler, real_rates = flight_samples(flight, frame_s=0.01)
    rows, unstable = [], []
    for seed in range(seeds):
        try:
            parts = [replay_span(flight, s, vehicle, environment, seed) for s in flight.spans]
        except RcacError as exc:
            unstable.append(f"seed {seed}: {exc}")
            continue
        euler = np.vstack([p[1] for p in parts])
        rates = np.vstack([p[2] for p in parts])
        row = attitude_figures(euler, rates)
        row |= {"roll_fit_pct": fit_percent(np.degrees(real_euler[:, 0]),
                                            np.degrees(euler[:, 0]), MIN_ANGLE_STD_DEG),
                "pitch_fit_pct": fit_percent(np.degrees(real_euler[:, 1]),
                                             np.degrees(euler[:, 1]), MIN_ANGLE_STD_DEG),
                "yaw_rate_fit_pct": fit_percent(real_rates[:, 2], rates[:, 2],
                                                MIN_RATE_STD_RAD_S)}
        rows.append(row)
    out: dict = {}
    for k in (*ATTITUDE_KEYS, *FIT_KEYS):
        vals = [r[k] for r in rows if r.get(k) is not None]
        out[k] = float(np.mean(vals)) if vals else None
    if unstable:
        out["unstable"] = unstable
    return out
