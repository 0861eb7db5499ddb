"""A PX4-like multicopter controller driven by PX4 parameter names and units.

The cascade follows PX4 v1.15 (PositionControl.cpp, ControlMath.cpp, AttitudeControl.cpp,
RateControl.cpp, the multirotor control allocator), stage by stage:

1. position P:   vel_sp = vel_ff + K_pos (pos_sp - pos), velocity limits;
2. velocity PID: acc_sp = K_vp e_v + int - K_vd vel_dot; vertical integrator frozen at
   thrust limits, horizontal tracking anti-windup (gain 2 / K_vp), |int_z| <= g;
3. acceleration to thrust: body_z = normalize(-a_x, -a_y, g), tilt-limited; collective
   T = (a_z Th / g - Th) / body_z.z (Th = MPC_THR_HOVER), at most -MPC_THR_MIN; vertical
   priority with MPC_THR_XY_MARG kept for horizontal;
4. thrust vector and yaw to an attitude setpoint (body_x from the yaw, body_z along -T);
5. attitude P on the quaternion error with yaw de-weighted by MC_YAW_WEIGHT (and MC_YAW_P
   divided by it, as PX4 does), rate limits MC_*RATE_MAX;
6. rate PID: K (P e + I int(e) - D w_dot) + FF w_sp, integrator clamped to MC_*_INT_LIM,
   reduced at large errors and frozen in the saturated direction;
7. allocation: normalized pseudo-inverse mixer from the geometry (roll/pitch +-0.707 on a
   square X, yaw +-1); airmode off: thrust only lowered, then roll/pitch scaled, yaw last.

**Offboard attitude and body-rate setpoints** (PX4's SET_ATTITUDE_TARGET): ``mem[S_MODE]``
selects what the cascade is given. ``MODE_POSITION`` (0, zeros: validate's flights) runs it
all; ``MODE_ATTITUDE`` bypasses stages 1-4: the quaternion ``mem[S_Q_OFF:+4]`` goes to the
attitude P loop and ``mem[S_THRUST_OFF]`` is the collective normalized thrust, as PX4's
vehicle_attitude_setpoint from offboard; ``MODE_RATES`` bypasses stage 5 as well: the body
rates ``mem[S_RATES_OFF:+3]`` [rad/s, FRD] go to the rate loop (vehicle_rates_setpoint). The
velocity derivative filter keeps running; the position loop's integrators stand still
while bypassed (PX4's position controller does not run then).

Normalized thrust and torque are PX4's (fractions of full thrust; torque per motor unit).
Not modelled: the hover-thrust estimator (MPC_THR_HOVER is used as given), feed-forward of
acceleration, takeoff/land logic, airmode, battery scaling.

Parameter vector layout: the ``K_*`` indices below; :func:`parameter_vector` builds it
from a name -> value dict.
"""

from __future__ import annotations

import math

import numpy as np

from sim.aot import njit
from sim.px4_parameters import PX4_PARAMETERS, check_parameters

G = 9.80665  # PX4's CONSTANTS_ONE_G [m/s^2]

_NAMES = (
    "MPC_XY_P", "MPC_Z_P", "MPC_XY_VEL_P_ACC", "MPC_Z_VEL_P_ACC", "MPC_XY_VEL_I_ACC",
    "MPC_Z_VEL_I_ACC", "MPC_XY_VEL_D_ACC", "MPC_Z_VEL_D_ACC", "MPC_THR_HOVER", "MPC_THR_MIN",
    "MPC_THR_MAX", "MPC_THR_XY_MARG", "MPC_TILTMAX_AIR", "MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP",
    "MPC_Z_VEL_MAX_DN", "MC_ROLL_P", "MC_PITCH_P", "MC_YAW_P", "MC_YAW_WEIGHT",
    "MC_ROLLRATE_MAX", "MC_PITCHRATE_MAX", "MC_YAWRATE_MAX",
    "MC_ROLLRATE_P", "MC_PITCHRATE_P", "MC_YAWRATE_P", "MC_ROLLRATE_I", "MC_PITCHRATE_I",
    "MC_YAWRATE_I", "MC_ROLLRATE_D", "MC_PITCHRATE_D", "MC_YAWRATE_D", "MC_ROLLRATE_K",
    "MC_PITCHRATE_K", "MC_YAWRATE_K", "MC_RR_INT_LIM", "MC_PR_INT_LIM", "MC_YR_INT_LIM",
)
(K_XY_P, K_Z_P, K_XY_VP, K_Z_VP, K_XY_VI, K_Z_VI, K_XY_VD, K_Z_VD, K_HOVER, K_THR_MIN,
 K_THR_MAX, K_XY_MARG, K_TILT, K_XY_VMAX, K_Z_VUP, K_Z_VDN, K_ROLL_P, K_PITCH_P, K_YAW_P,
 K_YAW_W, K_RMAX_R, K_RMAX_P, K_RMAX_Y, K_RP_R, K_RP_P, K_RP_Y, K_RI_R, K_RI_P, K_RI_Y,
 K_RD_R, K_RD_P, K_RD_Y, K_RK_R, K_RK_P, K_RK_Y, K_ILIM_R, K_ILIM_P, K_ILIM_Y) = range(38)
K_SIZE = 38


def parameter_vector(values: dict[str, float]) -> np.ndarray:
    """The compiled controller's parameter vector from PX4 names (units as PX4's; degrees
    are converted to radians here). Like PX4, which stores any finite value it is sent
    (ranges are metadata that ground stations check), only unknown names and non-finite
    values raise ValueError."""
    check_parameters(values, ranges=False)
    full = {name: p.default for name, p in PX4_PARAMETERS.items()} | dict(values)
    vec = np.array([float(full[name]) for name in _NAMES])
    for k in (K_TILT, K_RMAX_R, K_RMAX_P, K_RMAX_Y):
        vec[k] = math.radians(vec[k])
    return vec


# ---------------------------------------------------------------- quaternion helpers
@njit(cache=True, inline="always")
def quat_mul(a0, a1, a2, a3, b0, b1, b2, b3):
    """Hamilton product a (x) b of (w, x, y, z) quaternions."""
    return (a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
            a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
            a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
            a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0)


@njit(cache=True)
def quat_from_rotation(r11, r12, r13, r21, r22, r23, r31, r32, r33):
    """Unit quaternion (w, x, y, z) of a rotation matrix (Shepperd's method), w >= 0."""
    tr = r11 + r22 + r33
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (r32 - r23) / s, (r13 - r31) / s, (r21 - r12) / s)
    elif r11 > r22 and r11 > r33:
        s = 2.0 * math.sqrt(1.0 + r11 - r22 - r33)
        q = ((r32 - r23) / s, 0.25 * s, (r12 + r21) / s, (r13 + r31) / s)
    elif r22 > r33:
        s = 2.0 * math.sqrt(1.0 + r22 - r11 - r33)
        q = ((r13 - r31) / s, (r12 + r21) / s, 0.25 * s, (r23 + r32) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + r33 - r11 - r22)
        q = ((r21 - r12) / s, (r13 + r31) / s, (r23 + r32) / s, 0.25 * s)
    if q[0] < 0.0:
        return -q[0], -q[1], -q[2], -q[3]
    return q


@njit(cache=True)
def quat_between(ax, ay, az, bx, by, bz):
    """Shortest rotation taking unit vector a onto unit vector b (as matrix::Quaternion)."""
    cx, cy, cz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    d = ax * bx + ay * by + az * bz
    if math.sqrt(cx * cx + cy * cy + cz * cz) < 1e-6 and d < 0.0:
        # opposite: rotate half a turn about an axis orthogonal to a
        if abs(ax) < abs(ay):
            if abs(ax) < abs(az):
                cx, cy, cz = 0.0, az, -ay
            else:
                cx, cy, cz = ay, -ax, 0.0
        elif abs(ay) < abs(az):
            cx, cy, cz = -az, 0.0, ax
        else:
            cx, cy, cz = ay, -ax, 0.0
        n = math.sqrt(cx * cx + cy * cy + cz * cz)
        return 0.0, cx / n, cy / n, cz / n
    w = d + math.sqrt(d * d + cx * cx + cy * cy + cz * cz)
    n = math.sqrt(w * w + cx * cx + cy * cy + cz * cz)
    return w / n, cx / n, cy / n, cz / n


@njit(cache=True, inline="always")
def quat_body_z(q0, q1, q2, q3):
    """Third column of R(q): the body z axis in the world frame."""
    return (2.0 * (q1 * q3 + q0 * q2), 2.0 * (q2 * q3 - q0 * q1),
            1.0 - 2.0 * (q1 * q1 + q2 * q2))


# ---------------------------------------------------------------- 1-3: position control
@njit(cache=True)
def limit_tilt(bx, by, bz, max_tilt):
    """Tilt the unit vector b towards world z = (0, 0, 1) until its tilt is <= max_tilt."""
    d = min(max(bz, -1.0), 1.0)
    if d >= math.cos(max_tilt):
        return bx, by, bz
    rx, ry = bx, by  # rejection of b from world z
    n = math.sqrt(rx * rx + ry * ry)
    if n < 1e-12:
        return bx, by, bz
    s, c = math.sin(max_tilt), math.cos(max_tilt)
    return s * rx / n, s * ry / n, c


@njit(cache=True)
def acceleration_to_thrust(ax, ay, az, prm):
    """Stage 3: acceleration setpoint [m/s^2, NED] to the normalized thrust vector (NED)."""
    n = math.sqrt(ax * ax + ay * ay + G * G)
    bx, by, bz = limit_tilt(-ax / n, -ay / n, G / n, prm[K_TILT])
    hover = prm[K_HOVER]
    collective = (az * (hover / G) - hover) / bz
    collective = min(collective, -prm[K_THR_MIN])
    return bx * collective, by * collective, bz * collective


@njit(cache=True)
def position_control(pos_sp, vel_ff, pos, vel, vel_dot, prm, vel_int, dt):
    """Stages 1-3. Returns the normalized thrust vector (NED, z negative up) and updates
    ``vel_int`` [m/s^2] in place (anti-windup as PX4)."""
    kp = (prm[K_XY_P], prm[K_XY_P], prm[K_Z_P])
    kvp = (prm[K_XY_VP], prm[K_XY_VP], prm[K_Z_VP])
    kvi = (prm[K_XY_VI], prm[K_XY_VI], prm[K_Z_VI])
    kvd = (prm[K_XY_VD], prm[K_XY_VD], prm[K_Z_VD])
    vsx = vel_ff[0] + kp[0] * (pos_sp[0] - pos[0])
    vsy = vel_ff[1] + kp[1] * (pos_sp[1] - pos[1])
    vsz = vel_ff[2] + kp[2] * (pos_sp[2] - pos[2])
    vxy = math.sqrt(vsx * vsx + vsy * vsy)
    if vxy > prm[K_XY_VMAX]:
        vsx *= prm[K_XY_VMAX] / vxy
        vsy *= prm[K_XY_VMAX] / vxy
    vsz = min(max(vsz, -prm[K_Z_VUP]), prm[K_Z_VDN])
    ex, ey, ez = vsx - vel[0], vsy - vel[1], vsz - vel[2]
    ax = kvp[0] * ex + vel_int[0] - kvd[0] * vel_dot[0]
    ay = kvp[1] * ey + vel_int[1] - kvd[1] * vel_dot[1]
    az = kvp[2] * ez + vel_int[2] - kvd[2] * vel_dot[2]
    tx, ty, tz = acceleration_to_thrust(ax, ay, az, prm)
    # vertical anti-windup: no integration towards a saturated thrust
    thr_min, thr_max = prm[K_THR_MIN], prm[K_THR_MAX]
    if (tz >= -thr_min and ez >= 0.0) or (tz <= -thr_max and ez <= 0.0):
        ez = 0.0
    # vertical priority, with a horizontal margin
    txy = math.sqrt(tx * tx + ty * ty)
    margin = min(txy, prm[K_XY_MARG])
    tz = max(tz, -math.sqrt(max(thr_max * thr_max - margin * margin, 0.0)))
    txy_max = math.sqrt(max(thr_max * thr_max - tz * tz, 0.0))
    if txy > txy_max:
        tx *= txy_max / txy
        ty *= txy_max / txy
    # horizontal tracking anti-windup
    px, py = tx * (G / prm[K_HOVER]), ty * (G / prm[K_HOVER])
    if ax * ax + ay * ay > px * px + py * py:
        arw = 2.0 / kvp[0]
        ex -= arw * (ax - px)
        ey -= arw * (ay - py)
    vel_int[0] += ex * kvi[0] * dt
    vel_int[1] += ey * kvi[1] * dt
    vel_int[2] += ez * kvi[2] * dt
    vel_int[2] = min(abs(vel_int[2]), G) * (1.0 if vel_int[2] >= 0.0 else -1.0)
    return tx, ty, tz


# ---------------------------------------------------------------- 4: thrust -> attitude
@njit(cache=True)
def thrust_to_attitude(tx, ty, tz, yaw_sp):
    """Stage 4: attitude setpoint (w, x, y, z) and collective normalized thrust >= 0."""
    n = math.sqrt(tx * tx + ty * ty + tz * tz)
    if n < 1e-9:
        zx, zy, zz = 0.0, 0.0, 1.0
    else:
        zx, zy, zz = -tx / n, -ty / n, -tz / n
    ycx, ycy = -math.sin(yaw_sp), math.cos(yaw_sp)
    xx, xy, xz = ycy * zz, -ycx * zz, ycx * zy - ycy * zx  # y_C x body_z
    if zz < 0.0:
        xx, xy, xz = -xx, -xy, -xz
    if abs(zz) < 1e-6:
        xx, xy, xz = 0.0, 0.0, 1.0
    m = math.sqrt(xx * xx + xy * xy + xz * xz)
    xx, xy, xz = xx / m, xy / m, xz / m
    yx, yy, yz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx
    q = quat_from_rotation(xx, yx, zx, xy, yy, zy, xz, yz, zz)
    return q[0], q[1], q[2], q[3], n


# ---------------------------------------------------------------- 5: attitude control
@njit(cache=True)
def attitude_control(q, q_sp, prm):
    """Stage 5: body rate setpoint [rad/s] from attitude ``q`` and setpoint ``q_sp``."""
    yaw_w = min(max(prm[K_YAW_W], 0.0), 1.0)
    k_yaw = prm[K_YAW_P] / yaw_w if yaw_w > 1e-4 else prm[K_YAW_P]
    ez = quat_body_z(q[0], q[1], q[2], q[3])
    ezd = quat_body_z(q_sp[0], q_sp[1], q_sp[2], q_sp[3])
    red = quat_between(ez[0], ez[1], ez[2], ezd[0], ezd[1], ezd[2])
    if abs(red[1]) > 1.0 - 1e-5 or abs(red[2]) > 1.0 - 1e-5:
        red = (q_sp[0], q_sp[1], q_sp[2], q_sp[3])
    else:
        red = quat_mul(red[0], red[1], red[2], red[3], q[0], q[1], q[2], q[3])
    mix = quat_mul(red[0], -red[1], -red[2], -red[3], q_sp[0], q_sp[1], q_sp[2], q_sp[3])
    if mix[0] < 0.0:
        mix = (-mix[0], -mix[1], -mix[2], -mix[3])
    m0 = min(max(mix[0], -1.0), 1.0)
    m3 = min(max(mix[3], -1.0), 1.0)
    yaw_q = (math.cos(yaw_w * math.acos(m0)), 0.0, 0.0, math.sin(yaw_w * math.asin(m3)))
    qd = quat_mul(red[0], red[1], red[2], red[3], yaw_q[0], yaw_q[1], yaw_q[2], yaw_q[3])
    qe = quat_mul(q[0], -q[1], -q[2], -q[3], qd[0], qd[1], qd[2], qd[3])
    sign = 1.0 if qe[0] >= 0.0 else -1.0
    ex, ey, ez_ = 2.0 * sign * qe[1], 2.0 * sign * qe[2], 2.0 * sign * qe[3]
    rx = min(max(prm[K_ROLL_P] * ex, -prm[K_RMAX_R]), prm[K_RMAX_R])
    ry = min(max(prm[K_PITCH_P] * ey, -prm[K_RMAX_P]), prm[K_RMAX_P])
    rz = min(max(k_yaw * ez_, -prm[K_RMAX_Y]), prm[K_RMAX_Y])
    return rx, ry, rz


# ---------------------------------------------------------------- 6: rate control
@njit(cache=True, inline="always")
def _rate_axis(i, rate_sp, rate, rate_dot, prm, rate_int, sat_pos, sat_neg, dt):
    k = prm[K_RK_R + i]
    p, ig, d = k * prm[K_RP_R + i], k * prm[K_RI_R + i], k * prm[K_RD_R + i]
    e = rate_sp[i] - rate[i]
    out = p * e + rate_int[i] - d * rate_dot[i]
    if sat_pos[i] > 0.5:
        e = min(e, 0.0)
    if sat_neg[i] > 0.5:
        e = max(e, 0.0)
    factor = e / math.radians(400.0)
    factor = max(0.0, 1.0 - factor * factor)
    new = rate_int[i] + factor * ig * e * dt
    if math.isfinite(new):  # PX4 v1.15: clamped to the limit
        rate_int[i] = min(max(new, -prm[K_ILIM_R + i]), prm[K_ILIM_R + i])
    return out


@njit(cache=True)
def rate_control(rate_sp, rate, rate_dot, prm, rate_int, sat_pos, sat_neg, dt):
    """Stage 6: normalized body torque; updates ``rate_int`` in place. ``sat_pos/neg``
    (per axis, 1.0 or 0.0) come from the previous allocation."""
    return (_rate_axis(0, rate_sp, rate, rate_dot, prm, rate_int, sat_pos, sat_neg, dt),
            _rate_axis(1, rate_sp, rate, rate_dot, prm, rate_int, sat_pos, sat_neg, dt),
            _rate_axis(2, rate_sp, rate, rate_dot, prm, rate_int, sat_pos, sat_neg, dt))


# ---------------------------------------------------------------- 7: allocation
@njit(cache=True)
def allocate(collective, roll, pitch, yaw, mixer, u, sat_pos, sat_neg):
    """Stage 7: motor commands ``u`` in [0, 1] from normalized thrust and torque.

    Thrust and roll/pitch first: as PX4 with airmode off, the thrust may be lowered (never
    raised) to bring the highest motor down, then roll/pitch are scaled down until every
    motor fits; yaw is mixed last and scaled to fit. Saturation flags per axis record which
    torque directions could not be delivered.
    """
    n = mixer.shape[0]
    for a in range(3):
        sat_pos[a] = 0.0
        sat_neg[a] = 0.0
    lo, hi = 1e9, -1e9
    for i in range(n):
        v = collective + roll * mixer[i, 1] + pitch * mixer[i, 2]
        lo, hi = min(lo, v), max(hi, v)
    shift = 0.0
    if hi > 1.0 and lo > 0.0:  # airmode off: thrust may be reduced, never raised
        shift = -min(hi - 1.0, lo)
    t = collective + shift
    spread_hi, spread_lo = hi - collective, collective - lo
    scale = 1.0
    if t + spread_hi > 1.0 and spread_hi > 1e-9:
        scale = min(scale, (1.0 - t) / spread_hi)
    if t - spread_lo < 0.0 and spread_lo > 1e-9:
        scale = min(scale, t / spread_lo)
    scale = max(scale, 0.0)
    if scale < 1.0:
        for a, v in ((0, roll), (1, pitch)):
            if v > 0.0:
                sat_pos[a] = 1.0
            elif v < 0.0:
                sat_neg[a] = 1.0
    r, p = roll * scale, pitch * scale
    room_up, room_down = 1e9, 1e9
    for i in range(n):
        u[i] = t + r * mixer[i, 1] + p * mixer[i, 2]
        if yaw * mixer[i, 3] > 0.0:
            room_up = min(room_up, (1.0 - u[i]) / abs(yaw * mixer[i, 3]))
        elif yaw * mixer[i, 3] < 0.0:
            room_down = min(room_down, u[i] / abs(yaw * mixer[i, 3]))
    ys = max(0.0, min(1.0, room_up, room_down))
    if ys < 1.0:
        if yaw > 0.0:
            sat_pos[2] = 1.0
        elif yaw < 0.0:
            sat_neg[2] = 1.0
    for i in range(n):
        u[i] = min(max(u[i] + yaw * ys * mixer[i, 3], 0.0), 1.0)


# ---------------------------------------------------------------- the whole cascade
# controller memory layout
S_VEL_INT, S_RATE_INT, S_VEL_PREV, S_VEL_DOT, S_Q_SP, S_THRUST, S_RATE_SP = 0, 3, 6, 9, 12, 16, 17
S_RATE_PREV, S_RATE_DOT, S_SAT_POS, S_SAT_NEG, S_TORQUE, S_PRIMED = 20, 23, 26, 29, 32, 35
# what the cascade is given (0 = position: a zeroed memory flies as before) and the offboard
# attitude / rate setpoints
S_MODE, S_Q_OFF, S_THRUST_OFF, S_RATES_OFF = 36, 37, 41, 42
S_SIZE = 45
MODE_POSITION, MODE_ATTITUDE, MODE_RATES = 0.0, 1.0, 2.0
VEL_DOT_CUTOFF_HZ = 5.0  # PX4's MPC_VELD_LP
RATE_DOT_CUTOFF_HZ = 20.0  # D-term low-pass (IMU_DGYRO_CUTOFF)


@njit(cache=True)
def px4_update(tick, pos_every, att_every, dt, meas, ref, prm, mixer, mem, u):
    """Run the cascade for one rate-loop tick; motor commands go to ``u``.

    Args:
        tick: rate-loop tick count; the position loop runs every ``pos_every`` ticks and
            the attitude loop every ``att_every`` ticks, the rate loop every tick.
        dt: rate-loop period [s].
        meas: [pos (3), vel (3), q (4), gyro (3)] as the controller sees them (NED, FRD).
        ref: [pos_sp (3), vel_ff (3), yaw_sp]; NaN-free.
        prm: :func:`parameter_vector`; mixer: (n, 4) normalized mixer.
        mem: controller memory (S_SIZE floats, zeros at start); ``mem[S_MODE]`` and the
            offboard setpoints there choose what the cascade flies (module docstring).
    """
    mode = mem[S_MODE]
    if mem[S_PRIMED] == 0.0:
        # element by element: a slice assignment compiles numba's shape-error formatting
        # (about 4 s of every compile of this function)
        for i in range(3):
            mem[S_VEL_PREV + i] = meas[3 + i]
            mem[S_RATE_PREV + i] = meas[10 + i]
        for i in range(4):
            mem[S_Q_SP + i] = meas[6 + i]
        mem[S_THRUST] = prm[K_HOVER]
        mem[S_PRIMED] = 1.0
    # angular acceleration for the D term: difference of the gyro, first-order low-pass
    a_rate = 1.0 - math.exp(-2.0 * math.pi * RATE_DOT_CUTOFF_HZ * dt)
    for i in range(3):
        raw = (meas[10 + i] - mem[S_RATE_PREV + i]) / dt
        mem[S_RATE_DOT + i] += a_rate * (raw - mem[S_RATE_DOT + i])
        mem[S_RATE_PREV + i] = meas[10 + i]
    if tick % pos_every == 0:
        dtp = dt * pos_every
        a_vel = 1.0 - math.exp(-2.0 * math.pi * VEL_DOT_CUTOFF_HZ * dtp)
        for i in range(3):
            raw = (meas[3 + i] - mem[S_VEL_PREV + i]) / dtp
            mem[S_VEL_DOT + i] += a_vel * (raw - mem[S_VEL_DOT + i])
            mem[S_VEL_PREV + i] = meas[3 + i]
        if mode == MODE_POSITION:
            tx, ty, tz = position_control(ref[0:3], ref[3:6], meas[0:3], meas[3:6],
                                          mem[S_VEL_DOT:S_VEL_DOT + 3], prm,
                                          mem[S_VEL_INT:S_VEL_INT + 3], dtp)
            q0, q1, q2, q3, thrust = thrust_to_attitude(tx, ty, tz, ref[6])
            mem[S_Q_SP], mem[S_Q_SP + 1], mem[S_Q_SP + 2], mem[S_Q_SP + 3] = q0, q1, q2, q3
            mem[S_THRUST] = thrust
    if mode != MODE_POSITION:  # offboard attitude or rates: their thrust, as given
        mem[S_THRUST] = mem[S_THRUST_OFF]
        if mode == MODE_ATTITUDE:
            for i in range(4):
                mem[S_Q_SP + i] = mem[S_Q_OFF + i]
    if mode == MODE_RATES:
        for i in range(3):
            mem[S_RATE_SP + i] = mem[S_RATES_OFF + i]
    elif tick % att_every == 0:
        rs = attitude_control(meas[6:10], mem[S_Q_SP:S_Q_SP + 4], prm)
        mem[S_RATE_SP], mem[S_RATE_SP + 1], mem[S_RATE_SP + 2] = rs[0], rs[1], rs[2]
    tr, tp, ty_ = rate_control(mem[S_RATE_SP:S_RATE_SP + 3], meas[10:13],
                               mem[S_RATE_DOT:S_RATE_DOT + 3], prm,
                               mem[S_RATE_INT:S_RATE_INT + 3], mem[S_SAT_POS:S_SAT_POS + 3],
                               mem[S_SAT_NEG:S_SAT_NEG + 3], dt)
    mem[S_TORQUE], mem[S_TORQUE + 1], mem[S_TORQUE + 2] = tr, tp, ty_
    allocate(mem[S_THRUST], tr, tp, ty_, mixer, u, mem[S_SAT_POS:S_SAT_POS + 3],
             mem[S_SAT_NEG:S_SAT_NEG + 3])
