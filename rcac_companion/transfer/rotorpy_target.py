"""A second target environment that this team did not write: RotorPy (PyPI ``rotorpy``).

RotorPy's ``Multirotor`` (rotor thrust k w^2 and drag torque, first-order motor lag, rotor
drag, parasitic drag; its own solve_ivp integration per step) is given the vehicle's
numbers and driven at the rate-loop rate with motor-speed commands from the *same*
controller functions as our target plant (PX4-like cascade or the learned law), with the
same sensor noise, delay and gyro filter from the same seed. Differences from our plant: one
motor time constant (RotorPy has no separate up/down; the 'up' constant is used), RotorPy's
rotor-drag model instead of our linear body drag, and its integrator.

Frames at this boundary only: RotorPy's world is z-up and its body is FLU, so
NED (n, e, d) <-> RotorPy (n, -e, -d) and FRD <-> FLU (x, -y, -z); a quaternion
(w, x, y, z) NED/FRD is (w, x, -y, -z) in RotorPy's frames (scalar last there).

The feedback is held in whole control ticks (4 ms at 250 Hz), so a delay must be a whole
number of them: :func:`rotorpy_environment` gives the rates and 8 ms (two ticks; the plant's
default 10 ms is not one, and was flown as 8 ms before it was refused).

Install with ``pip install 'rcac-companion[rotorpy]'`` (about 500 MB with its dependencies).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from rcac_companion.errors import RcacError
from rcac_companion.learning.controller import M_SIZE, ppi_update
from rcac_companion.missions import reference_python
from rcac_companion.transfer.target import (
    ControllerKind,
    TargetController,
    TargetRun,
    TargetScenario,
    _growing_error,
    controller_arrays,
)
from sim.environment import TargetEnvironment
from sim.px4_autopilot import S_SIZE, px4_update
from sim.rotations import quat_to_rotation, rotation_to_euler321
from sim.sensors import N_ATT, N_GYRO, N_POS, N_VEL, biquad, perturb_quaternion
from sim.vehicle_profile import VehicleProfile

ROTOR_DRAG_X500 = 8.06e-5  # Gazebo x500 rotorDragCoefficient [N/(rad/s * m/s)]


def require_rotorpy():
    try:
        from rotorpy.vehicles.multirotor import Multirotor
    except ImportError:
        raise RcacError("RotorPy is not installed: pip install 'rcac-companion[rotorpy]'") from None
    return Multirotor


def ned_to_rotorpy(v) -> np.ndarray:
    """NED (or FRD) vector -> RotorPy's z-up world (or FLU body): (x, -y, -z)."""
    return np.array([v[0], -v[1], -v[2]], dtype=float)


def quat_ned_to_rotorpy(q) -> np.ndarray:
    """(w, x, y, z) body FRD -> NED  ->  RotorPy's [x, y, z, w] body FLU -> z-up world."""
    return np.array([q[1], -q[2], -q[3], q[0]], dtype=float)


def quat_rotorpy_to_ned(q) -> np.ndarray:
    """RotorPy's [x, y, z, w] (FLU -> z-up world) -> (w, x, y, z) (FRD -> NED)."""
    return np.array([q[3], q[0], -q[1], -q[2]], dtype=float)


def rotorpy_params(vehicle: VehicleProfile) -> dict:
    """RotorPy's ``quad_params`` dict for a vehicle profile (units as RotorPy's)."""
    r = vehicle.rotors
    if r is None:
        raise RcacError(f"vehicle {vehicle.name!r} has no rotor data")
    jxx, jyy, jzz = vehicle.inertia_kg_m2
    return {
        "mass": vehicle.mass_kg, "Ixx": jxx, "Iyy": jyy, "Izz": jzz,
        "Ixy": 0.0, "Iyz": 0.0, "Ixz": 0.0,
        "num_rotors": r.count, "rotor_radius": 0.127,
        "rotor_pos": {f"r{i + 1}": ned_to_rotorpy((x, y, 0.0))
                      for i, (x, y) in enumerate(r.positions_m)},
        # ours: reaction torque along +z FRD (down); RotorPy's is along +z FLU (up)
        "rotor_directions": -np.array(r.directions, dtype=float),
        "rI": np.zeros(3),
        "c_Dx": vehicle.drag.quadratic_n_per_m2_s2[0],
        "c_Dy": vehicle.drag.quadratic_n_per_m2_s2[1],
        "c_Dz": vehicle.drag.quadratic_n_per_m2_s2[2],
        "k_eta": r.thrust_coefficient, "k_m": r.moment_ratio_m * r.thrust_coefficient,
        "k_d": ROTOR_DRAG_X500, "k_z": 0.0, "k_h": 0.0, "k_flap": 0.0,
        "tau_m": r.time_constant_up_s,
        "rotor_speed_min": r.speed_min_rad_s, "rotor_speed_max": r.speed_max_rad_s,
        "motor_noise_std": 0.0,
    }


ROTORPY_RATES_HZ = {"rate_loop_hz": 250.0, "attitude_loop_hz": 250.0, "position_loop_hz": 50.0}
ROTORPY_DEFAULT_DELAY_S = 0.008  # two 4-ms control ticks


def rotorpy_environment(env: TargetEnvironment | None = None,
                        delay_s: float | None = None) -> TargetEnvironment:
    """``env`` (default: the default environment) at RotorPy's loop rates, with the feedback
    delay ``delay_s`` [s] (default 8 ms); a delay that is not whole ticks is refused."""
    env = env or TargetEnvironment()
    sensors = dataclasses.replace(
        env.sensors, delay_s=ROTORPY_DEFAULT_DELAY_S if delay_s is None else delay_s)
    env = dataclasses.replace(env, sensors=sensors, **ROTORPY_RATES_HZ)
    delay_ticks(env)
    return env


def delay_ticks(env: TargetEnvironment) -> int:
    """The feedback delay in whole control ticks; ValueError when it is between two."""
    ticks = env.sensors.delay_s * env.rate_loop_hz
    if abs(ticks - round(ticks)) > 1e-6:
        raise ValueError(f"feedback delay {env.sensors.delay_s:g} s is not a whole number of "
                         f"RotorPy's {1e3 / env.rate_loop_hz:g} ms control ticks")
    return int(round(ticks))


def fly_rotorpy(scenario: TargetScenario, controller: TargetController, seed: int) -> TargetRun:
    """Fly ``controller`` on ``scenario`` in RotorPy; same outputs as ``fly_target``."""
    Multirotor = require_rotorpy()
    env, vehicle = scenario.environment, scenario.vehicle
    r = vehicle.rotors
    dt = 1.0 / env.rate_loop_hz
    ticks = int(round(scenario.duration_s * env.rate_loop_hz))
    rng = np.random.default_rng(seed)
    noise = env.sensors.noise_table(ticks + 2, rng, env.rate_loop_hz)
    delay = delay_ticks(env)
    gyro_coef = env.sensors.gyro_filter(env.rate_loop_hz)
    gyro_state = np.zeros((3, 2))
    w_hover = math.sqrt(vehicle.hover_thrust_n / r.count / r.thrust_coefficient)
    state = {"x": np.zeros(3), "v": np.zeros(3), "q": np.array([0.0, 0.0, 0.0, 1.0]),
             "w": np.zeros(3), "wind": np.zeros(3), "rotor_speeds": np.full(r.count, w_hover)}
    quad = Multirotor(rotorpy_params(vehicle), initial_state=state,
                      control_abstraction="cmd_motor_speeds", aero=True)
    mixer = r.normalized_mixer()
    prm, gains, opts = controller_arrays(controller, scenario.feedforward)
    effectiveness = r.effectiveness()
    rotor_from_wrench = np.linalg.pinv(effectiveness)
    mem = np.zeros(S_SIZE if controller.kind is ControllerKind.PX4 else M_SIZE)
    u = np.zeros(r.count)
    meas, ref = np.empty(13), np.empty(7)
    history: list[np.ndarray] = []
    rec = np.empty((ticks, 18))
    mission = scenario.mission
    stable, message, rows = True, "", 0
    for tick in range(ticks):
        t = tick * dt
        true = np.concatenate([ned_to_rotorpy(state["x"]), ned_to_rotorpy(state["v"]),
                               quat_rotorpy_to_ned(state["q"]), ned_to_rotorpy(state["w"])])
        history.append(true)
        d = history[max(0, tick - delay)]
        nz = noise[tick]
        meas[0:3] = d[0:3] + nz[N_POS:N_POS + 3]
        meas[3:6] = d[3:6] + nz[N_VEL:N_VEL + 3]
        meas[6:10] = perturb_quaternion(*d[6:10], *nz[N_ATT:N_ATT + 3])
        for i in range(3):
            meas[10 + i] = biquad(gyro_coef, gyro_state, i, d[10 + i] + nz[N_GYRO + i])
        rn, re, rd, vn, ve, vd = reference_python(int(mission.kind), mission.params, t)
        ff = 1.0 if scenario.feedforward else 0.0
        ref[:] = (rn, re, rd, vn * ff, ve * ff, vd * ff, mission.yaw_rad)
        if controller.kind is ControllerKind.PX4:
            px4_update(tick, env.position_every, env.attitude_every, dt, meas, ref, prm, mixer,
                       mem, u)
        else:
            ppi_update(tick, env.position_every, dt, meas, ref, gains, opts, vehicle.mass_kg,
                       vehicle.gravity_m_s2, rotor_from_wrench, r.max_thrust_per_rotor_n, mem, u)
        w_cmd = np.maximum(r.speed_max_rad_s * np.sqrt(u), r.speed_min_rad_s)
        rot = quat_to_rotation(*true[6:10])
        euler = rotation_to_euler321(rot[0], rot[3], rot[6], rot[7], rot[8])
        f = r.thrust_coefficient * state["rotor_speeds"] ** 2
        wrench = effectiveness @ f
        rec[rows] = (t, *true[0:3], *true[3:6], *euler, rn, re, rd, mission.yaw_rad, *wrench)
        rows += 1
        state = quad.step(state, {"cmd_motor_speeds": w_cmd}, dt)
        err = math.dist(ned_to_rotorpy(state["x"]), (rn, re, rd))
        tilt_cos = 1.0 - 2.0 * (state["q"][0] ** 2 + state["q"][1] ** 2)
        if not np.all(np.isfinite(state["x"])) or err > 20.0 or tilt_cos < math.cos(
                math.radians(89.0)):
            stable = False
            message = f"unstable at t = {t + dt:.2f} s in RotorPy"
            break
    rec = rec[:rows]
    if stable:
        message = _growing_error(rec[:, 0], rec[:, 1:4] - rec[:, 10:13], scenario.settle_s)
        stable = not message
    return TargetRun(
        label=controller.label, seed=seed, t=rec[:, 0], position=rec[:, 1:4],
        velocity=rec[:, 4:7], euler=rec[:, 7:10], reference=rec[:, 10:13],
        yaw_reference=rec[:, 13], thrust=rec[:, 14], torque=rec[:, 15:18], stable=stable,
        message=message, settle_s=scenario.settle_s,
    )
