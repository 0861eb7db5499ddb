"""Identification flights of the project's own target plant, for the identification tests.

A vehicle profile is flown by the PX4-like cascade (:func:`sim.px4_autopilot.px4_update`,
PX4 v1.15 defaults, hover thrust at the profile's) on the target plant
(:func:`sim.target_plant.plant_step`, RK4 at 1 kHz, rate loop 500 Hz), holding a position
while an excitation is added to its torque and thrust commands, as PX4's autotune adds its
signal to the torque setpoint: per axis 3-2-1-1 multi-steps of three widths, thrust
multi-steps, altitude steps and horizontal moves of 3 m (for drag). What a sysid logging
profile records is returned at 250 Hz (the raw gyro and accelerometer with white noise, the
filtered rates the controller used, the torque and thrust asked of the allocation, the motor
commands, the attitude), the position estimate at 50 Hz; :func:`write_ulog` writes it as a
PX4 ULog (with the CA_* of the profile's allocation), :func:`write_mcap` as the app's
recording. The truth is only in the returned profile.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from sim.px4_autopilot import S_SIZE, S_THRUST, S_TORQUE, parameter_vector, px4_update
from sim.px4_parameters import px4_defaults
from sim.rotations import quat_to_rotation
from sim.sensors import biquad
from sim.target_plant import (
    hover_state,
    plant_derivative,
    plant_parameters,
    plant_step,
    rotor_command,
)
from sim.vehicle_profile import Allocation, Drag, Rotors, VehicleProfile

LOG_HZ = 250.0
START_US = 1_000_000  # the logs' start [us of the vehicle clock]
POSITION_HZ = 50.0


def multistep(t: float, start: float, width: float) -> float:
    """A 3-2-1-1 multi-step (+1 for 3 widths, -1 for 2, +1, -1) starting at ``start``."""
    k = (t - start) / width
    if k < 0 or k >= 7:
        return 0.0
    return 1.0 if k < 3 else -1.0 if k < 5 else 1.0 if k < 6 else -1.0


def schedule(t: float, amplitude=(0.08, 0.08, 0.15, 0.08)):
    """(roll, pitch, yaw, thrust) excitation and the position setpoint offset at time t."""
    exc = [0.0, 0.0, 0.0, 0.0]
    widths = (0.06, 0.1, 0.16)
    for axis, t0 in enumerate((2.0, 11.0, 20.0, 29.0)):
        for i, w in enumerate(widths):
            exc[axis] += amplitude[axis] * multistep(t, t0 + 3.0 * i, w * (2.0 if axis == 3
                                                                          else 1.0))
    offset = [0.0, 0.0, 0.0]
    if 35.0 <= t < 38.0:
        offset[2] = -0.6
    elif 38.0 <= t < 41.0:
        offset[2] = 0.4
    moves = ((3.0, 0.0), (0.0, 0.0), (0.0, 3.0), (0.0, 0.0), (3.0, 3.0), (0.0, 0.0))
    if 41.0 <= t < 59.0:
        offset[0], offset[1] = moves[int((t - 41.0) // 3.0)]
    return exc, offset


def random_profile(rng: np.random.Generator, name: str = "drawn") -> VehicleProfile:
    """A quadrotor drawn at random: mass 0.5-5 kg, inertia from the mass and arm, thrust per
    rotor for a thrust-to-weight of 1.6-3, motor time constant 0.01-0.1 s, angular damping,
    linear drag, quadratic or linear thrust model; PX4 configured with its own geometry."""
    mass = float(rng.uniform(0.5, 5.0))
    arm = float(0.12 + 0.1 * (mass - 0.5) / 4.5 + rng.uniform(-0.02, 0.04))
    k_j = rng.uniform(0.6, 1.6)
    jxx = float(k_j * 0.3 * mass * arm ** 2)
    jyy = float(jxx * rng.uniform(0.9, 1.2))
    jzz = float((jxx + jyy) * rng.uniform(0.8, 1.0))
    twr = float(rng.uniform(1.6, 3.0))
    f_max = twr * mass * 9.81 / 4.0
    tau = float(rng.uniform(0.01, 0.1))
    model = str(rng.choice(["linear", "quadratic"]))
    c = arm / math.sqrt(2.0)
    positions = ((c, c), (-c, -c), (c, -c), (-c, c))
    km = float(rng.uniform(0.012, 0.025))
    if model == "linear":
        rotors = Rotors(positions, (1, 1, -1, -1), None, km, None, None, tau, tau, "linear",
                        thrust_max_n=f_max, command_min=0.0)
    else:
        w_max = float(rng.uniform(800.0, 1500.0))
        rotors = Rotors(positions, (1, 1, -1, -1), f_max / w_max ** 2, km, 0.1 * w_max, w_max,
                        tau, tau, "quadratic")
    lin = float(rng.uniform(0.1, 0.6)) * mass
    drag = Drag(linear_n_per_m_s=(lin, lin * float(rng.uniform(0.8, 1.2)), 0.5 * lin),
                angular_nm_per_rad_s=tuple(float(v) for v in
                                           np.array((jxx, jyy, jzz)) * rng.uniform(0.2, 2.0)))
    hover = min(max(mass * 9.81 / (4 * f_max), 0.1), 0.8)
    return VehicleProfile(name=name, mass_kg=mass, inertia_kg_m2=(jxx, jyy, jzz),
                          gravity_m_s2=9.81, rotors=rotors, drag=drag,
                          px4_airframe={"MPC_THR_HOVER": round(hover, 4)})


def fly_identification(vehicle: VehicleProfile, seed: int = 0, duration_s: float = 60.0,
                       gyro_noise: float = 0.01, accel_noise: float = 0.2,
                       amplitude=(0.08, 0.08, 0.15, 0.08)) -> dict:
    """Fly the identification (module docstring); arrays of what the log holds."""
    rng = np.random.default_rng(seed)
    plant, rotor_xy, rotor_dir = plant_parameters(vehicle)
    n = vehicle.rotors.count
    mixer = vehicle.rotors.normalized_mixer()
    prm = parameter_vector(px4_defaults(vehicle.px4_airframe))
    h, rate_every = 0.001, 2
    dt = h * rate_every
    gyro_coef = np.array(_butter(40.0, 1.0 / dt))
    gyro_state = np.zeros((3, 2))
    x = hover_state(vehicle, (0.0, 0.0, -5.0))
    mem = np.zeros(S_SIZE)
    u = np.zeros(n)
    w_cmd = np.zeros(n)
    work = np.empty((5, x.size))
    dx = np.empty(x.size)
    meas = np.zeros(13)
    ref = np.zeros(7)
    wind = np.zeros(3)
    nsteps = int(round(duration_s / h))
    log_every = int(round(1.0 / (LOG_HZ * h)))
    pos_every = int(round(1.0 / (POSITION_HZ * h)))
    rows: dict[str, list] = {k: [] for k in ("t", "gyro", "accel", "rates", "torque", "thrust",
                                             "motors", "q")}
    pos_rows: dict[str, list] = {"t": [], "pos": [], "vel": []}
    torque = np.zeros(3)
    thrust = 0.0
    for k in range(nsteps):
        t = k * h
        if k % rate_every == 0:
            tick = k // rate_every
            meas[:10] = x[:10]
            for i in range(3):
                meas[10 + i] = biquad(gyro_coef, gyro_state, i, x[10 + i])
            exc, offset = schedule(t, amplitude)
            ref[0:3] = (offset[0], offset[1], -5.0 + offset[2])
            px4_update(tick, 5, 2, dt, meas, ref, prm, mixer, mem, u)
            torque = mem[S_TORQUE:S_TORQUE + 3] + np.array(exc[:3])
            thrust = mem[S_THRUST] + exc[3]
            u[:] = np.clip(thrust * mixer[:, 0] + mixer[:, 1:4] @ torque, 0.0, 1.0)
            for i in range(n):
                w_cmd[i] = rotor_command(u[i], plant)
        if k % log_every == 0:
            plant_derivative(x, w_cmd, wind, plant, rotor_xy, rotor_dir, dx)
            r = np.array(quat_to_rotation(x[6], x[7], x[8], x[9])).reshape(3, 3)
            f_body = r.T @ (dx[3:6] - np.array([0.0, 0.0, vehicle.gravity_m_s2]))
            rows["t"].append(t)
            rows["gyro"].append(x[10:13] + gyro_noise * rng.standard_normal(3))
            rows["accel"].append(f_body + accel_noise * rng.standard_normal(3))
            rows["rates"].append(meas[10:13].copy())
            rows["torque"].append(torque.copy())
            rows["thrust"].append(thrust)
            rows["motors"].append(u.copy())
            rows["q"].append(x[6:10].copy())
        if k % pos_every == 0:
            pos_rows["t"].append(t)
            pos_rows["pos"].append(x[0:3] + 0.01 * rng.standard_normal(3))
            pos_rows["vel"].append(x[3:6] + 0.01 * rng.standard_normal(3))
        plant_step(x, h, w_cmd, wind, plant, rotor_xy, rotor_dir, work)
        if not np.all(np.isfinite(x)):
            raise RuntimeError(f"identification flight diverged at {t:.2f} s")
    out = {k: np.array(v) for k, v in rows.items()}
    out |= {f"pos_{k}": np.array(v) for k, v in pos_rows.items()}
    out["vehicle"] = vehicle
    out["mixer"] = mixer
    return out


def _butter(cutoff_hz: float, fs: float):
    from scipy import signal

    b, a = signal.butter(2, cutoff_hz / (0.5 * fs))
    return (b[0], b[1], b[2], a[1], a[2])


def allocation_parameters(vehicle: VehicleProfile) -> dict[str, float]:
    """The CA_* PX4 would hold for the profile (its allocation, else its physical geometry)."""
    r = vehicle.rotors
    alloc = r.allocation or Allocation(r.positions_m, tuple(d * r.moment_ratio_m
                                                            for d in r.directions))
    return alloc.px4_parameters()


ULOG_TOPICS = {
    "sensor_combined": [("uint64_t", "timestamp", 1), ("float", "gyro_rad", 3),
                        ("float", "accelerometer_m_s2", 3)],
    "vehicle_angular_velocity": [("uint64_t", "timestamp", 1), ("float", "xyz", 3)],
    "vehicle_torque_setpoint": [("uint64_t", "timestamp", 1), ("float", "xyz", 3)],
    "vehicle_thrust_setpoint": [("uint64_t", "timestamp", 1), ("float", "xyz", 3)],
    "actuator_motors": [("uint64_t", "timestamp", 1), ("float", "control", 12)],
    "vehicle_attitude": [("uint64_t", "timestamp", 1), ("float", "q", 4)],
    "vehicle_local_position": [("uint64_t", "timestamp", 1), ("float", "x", 1),
                               ("float", "y", 1), ("float", "z", 1), ("float", "vx", 1),
                               ("float", "vy", 1), ("float", "vz", 1), ("float", "eph", 1),
                               ("float", "epv", 1), ("float", "evh", 1), ("float", "evv", 1)],
    "vehicle_land_detected": [("uint64_t", "timestamp", 1), ("bool", "landed", 1)],
    "vehicle_status": [("uint64_t", "timestamp", 1), ("uint8_t", "nav_state", 1),
                       ("uint8_t", "arming_state", 1), ("uint8_t", "vehicle_type", 1)],
}


def write_ulog(flight: dict, path, *, vehicle_type: int = 1, landed: bool = False,
               skip: tuple[str, ...] = (), parameters: dict | None = None,
               start_s: float = 0.0, end_s: float | None = None,
               every: dict[str, int] | None = None) -> None:
    """Write a flight of :func:`fly_identification` as a PX4 ULog (``skip``: topics left
    out; ``every``: keep every k-th sample of a topic, to lower its rate), with
    :class:`sim.ulog_writer.ULogWriter`; messages in time order, parameters as floats."""
    from sim.ulog_writer import Field, ULogWriter

    topics = {k: v for k, v in ULOG_TOPICS.items() if k not in skip}
    rows: list[tuple[int, str, dict]] = []
    every = every or {}
    end_s = flight["t"][-1] if end_s is None else end_s

    def us(t):
        return START_US + int(round(t * 1e6))

    def data(topic: str, t_us: int, values: dict) -> None:
        rows.append((t_us, topic, values))

    nm = flight["motors"].shape[1]
    keep = (flight["t"] >= start_s) & (flight["t"] <= end_s)
    for k in np.flatnonzero(keep):
        t = flight["t"][k]
        step = {name: every.get(name, 1) for name in topics}
        if "sensor_combined" in topics and k % step["sensor_combined"] == 0:
            data("sensor_combined", us(t), {"gyro_rad": flight["gyro"][k],
                                            "accelerometer_m_s2": flight["accel"][k]})
        if "vehicle_angular_velocity" in topics and k % step["vehicle_angular_velocity"] == 0:
            data("vehicle_angular_velocity", us(t), {"xyz": flight["rates"][k]})
        if "vehicle_torque_setpoint" in topics and k % step["vehicle_torque_setpoint"] == 0:
            data("vehicle_torque_setpoint", us(t), {"xyz": flight["torque"][k]})
        if "vehicle_thrust_setpoint" in topics and k % step["vehicle_thrust_setpoint"] == 0:
            data("vehicle_thrust_setpoint", us(t), {"xyz": (0.0, 0.0, -flight["thrust"][k])})
        if "actuator_motors" in topics and k % step["actuator_motors"] == 0:
            control = np.full(12, np.nan)
            control[:nm] = flight["motors"][k]
            data("actuator_motors", us(t), {"control": control})
        if "vehicle_attitude" in topics and k % step["vehicle_attitude"] == 0:
            data("vehicle_attitude", us(t), {"q": flight["q"][k]})
    if "vehicle_local_position" in topics:
        for t, p, v in zip(flight["pos_t"], flight["pos_pos"], flight["pos_vel"]):
            if start_s <= t <= end_s:
                data("vehicle_local_position", us(t),
                     {"x": p[0], "y": p[1], "z": p[2], "vx": v[0], "vy": v[1], "vz": v[2],
                      "eph": 0.02, "epv": 0.03, "evh": 0.02, "evv": 0.02})
    if "vehicle_land_detected" in topics:
        data("vehicle_land_detected", us(start_s), {"landed": 1 if landed else 0})
    if "vehicle_status" in topics:
        data("vehicle_status", us(start_s), {"nav_state": 14, "arming_state": 2,
                                             "vehicle_type": vehicle_type})
    params = {"MPC_THR_HOVER": flight["vehicle"].px4_airframe.get("MPC_THR_HOVER", 0.5),
              "THR_MDL_FAC": 0.0, "IMU_GYRO_CUTOFF": 40.0, "MAV_TYPE": 2.0,
              "CA_AIRFRAME": 0.0, **allocation_parameters(flight["vehicle"])}
    params |= parameters or {}
    formats = {name: [Field(ftype, fname, count) for ftype, fname, count in fields]
               for name, fields in topics.items()}
    w = ULogWriter(Path(path), START_US, formats,
                   info={"sys_name": "fixture", "ver_sw_release": 0x010F00FF},
                   parameters={n: float(v) for n, v in params.items()})
    ids = {name: w.add_logged(name) for name in topics}
    for t_us, topic, values in sorted(rows, key=lambda r: r[0]):
        flat: list = []
        for _, fname, count in topics[topic][1:]:
            v = values[fname]
            flat.extend(list(v) if count > 1 else [v])
        w.data(ids[topic], (t_us, *flat))
    w.close()


def write_mcap(flight: dict, path, *, imu_every: int = 1, motors_every: int = 2,
               state_every: int = 5, with_motors: bool = True) -> None:
    """Write a flight as the app's recording: /samples/imu, /samples/motors,
    /samples/attitude_setpoint, /samples/state and /flight_mode, with the recorder's format
    helpers (:mod:`rcac_companion.records.mcap_format`)."""
    from mcap.writer import CompressionType, Writer

    from rcac_companion.identification.data import ATTITUDE_SP_KEYS, IMU_KEYS, STATE_KEYS
    from rcac_companion.records import mcap_format as fmt

    n = flight["motors"].shape[1]
    motor_keys = ("t_s", *(f"u{i}" for i in range(n)))
    channels = {"/samples/imu": ("rcac.ImuSamples", IMU_KEYS),
                "/samples/motors": ("rcac.MotorSamples", motor_keys),
                "/samples/attitude_setpoint": ("rcac.AttitudeSetpointSamples",
                                               ATTITUDE_SP_KEYS),
                "/samples/state": ("rcac.StateSamples", STATE_KEYS)}
    if not with_motors:
        del channels["/samples/motors"]
    t = flight["t"]
    rows = {
        "/samples/imu": [(t[k], *flight["gyro"][k], *flight["accel"][k])
                         for k in range(0, t.size, imu_every)],
        "/samples/motors": [(t[k], *flight["motors"][k]) for k in range(0, t.size, motors_every)],
        "/samples/attitude_setpoint": [(t[k], *flight["q"][k], math.nan, math.nan, math.nan,
                                        flight["thrust"][k]) for k in range(0, t.size, 5)],
    }
    pt, pp, pv = flight["pos_t"], flight["pos_pos"], flight["pos_vel"]
    state = []
    for k in range(0, t.size, state_every):
        j = min(np.searchsorted(pt, t[k]), pt.size - 1)
        state.append((t[k], *pp[j], *pv[j], *flight["q"][k], *flight["rates"][k]))
    rows["/samples/state"] = state
    with open(path, "wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start(profile="", library="ident test")
        ids = {}
        for topic, (schema, keys) in channels.items():
            text = fmt._samples_schema(schema, tuple((k, k) for k in keys))
            sid = writer.register_schema(schema, "jsonschema",
                                         fmt.encode_text(text))
            ids[topic] = writer.register_channel(topic, "json", sid)
        sid = writer.register_schema("rcac.FlightMode", "jsonschema",
                                     fmt.encode_text(fmt.json_schemas()["rcac.FlightMode"]))
        mode = writer.register_channel("/flight_mode", "json", sid)
        writer.add_message(mode, 0, fmt.encode_text({"t_s": 0.0, "mode": "Offboard",
                                                     "armed": True, "in_air": True}), 0)
        for topic, keys in ((tp, k) for tp, (_, k) in channels.items()):
            data = rows[topic]
            for i in range(0, len(data), 250):
                batch = data[i:i + 250]
                lt = int(batch[0][0] * 1e9)
                writer.add_message(ids[topic], lt, fmt.encode_columns(keys, batch), lt)
        writer.finish()


def with_base_numbers(truth: VehicleProfile, base: VehicleProfile) -> VehicleProfile:
    """A base profile with the truth's geometry (arms, moment ratio, directions) and thrust
    model but every fitted number wrong (the base's): what a user starting from a built-in
    profile and measuring their arms would have."""
    r = truth.rotors
    br = base.rotors
    if r.thrust_model == "linear":
        rotors = dataclasses.replace(r, thrust_max_n=br.max_thrust_per_rotor_n,
                                     time_constant_up_s=br.time_constant_up_s,
                                     time_constant_down_s=br.time_constant_up_s)
    else:
        rotors = dataclasses.replace(
            r, thrust_coefficient=br.max_thrust_per_rotor_n / r.speed_max_rad_s ** 2,
            time_constant_up_s=br.time_constant_up_s,
            time_constant_down_s=br.time_constant_up_s)
    return dataclasses.replace(truth, name="base", inertia_kg_m2=base.inertia_kg_m2,
                               rotors=rotors, drag=base.drag,
                               px4_airframe=dict(base.px4_airframe))


def flight_data(flight: dict, source: str = "drawn-flight"):
    """The flight as :class:`IdentificationData` (what a ULog of it would give), with the
    CA_* of its profile among the parameters."""
    from rcac_companion.identification.data import IdentificationData, Series

    t = flight["t"]
    v = flight["vehicle"]
    return IdentificationData(
        source=Path(source), kind="ulog", gyro=Series(t, flight["gyro"]),
        gyro_source="sensor_combined", accel=Series(t, flight["accel"]),
        rates=Series(t, flight["rates"]), torque=Series(t, flight["torque"]),
        thrust=Series(t, flight["thrust"][:, None]), motors=Series(t, flight["motors"]),
        motors_source="actuator_motors", attitude=Series(t, flight["q"]),
        velocity=Series(flight["pos_t"], flight["pos_vel"]),
        position=Series(flight["pos_t"], flight["pos_pos"]), airborne=[(0.0, float(t[-1]))],
        parameters={"IMU_GYRO_CUTOFF": 40.0, "THR_MDL_FAC": 0.0,
                    **allocation_parameters(v)},
        vehicle_type="multirotor", rotor_count=v.rotors.count, duration_s=float(t[-1]))
