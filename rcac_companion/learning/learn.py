"""The learning closed loop: ideal 12-dof model + cascaded P-PI + six CT-RCAC loops.

One run starts from rest at the origin with all 18 gains at zero (theta* = 0 while no data
has been seen) and integrates the whole loop as one ODE: the gains are the algebraic
minimizer theta* = -A^-1 beta of each loop's retrospective cost, computed from the state at
every evaluation (see :mod:`rcac_companion.learning.rcac`). With ``adapt=False`` the same loop flies
fixed gains and the CT-RCAC blocks are frozen.

State vector (float64):

    [0:13]    rigid body (layout in :mod:`sim.rigid_body`)
    [13:19]   int(e_v) of the loops x, y, z, roll, pitch, yaw
    [19:]     six CT-RCAC blocks (layout in :mod:`rcac_companion.learning.rcac`), in loop order

The fast path is a compiled (numba) right-hand side under a compiled adaptive Dormand-Prince
5(4) integrator (or, on request, fixed-step classic RK4); the reference path hands the same
right-hand side to ``scipy.integrate.solve_ivp``. The right-hand side and its helpers here
allocate nothing and are compiled without numba's reference counting (``_nrt=False``): the
counts its array views and calls took were about half of an evaluation (the same floats,
1.4-2x faster runs). The integrators allocate their stage buffers, so they keep it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC
from functools import cached_property

import numpy as np

from rcac_companion.errors import DivergedError
from rcac_companion.gains import LOOPS
from rcac_companion.learning.controller import (
    OPT_GAIN_SCALE,
    OPT_GRAVITY_FF,
    OPT_MAX_THRUST,
    OPT_MAX_TILT,
    OPT_MAX_TORQUE,
    OPT_PROJECTED,
    OPT_VELOCITY_FF,
    OPT_YAW_STEP,
    OPT_YAW_STEP_T,
    OPT_Z_SIGN,
    force_to_attitude,
    inner_error,
    inner_measurements,
    inner_torque,
    outer_force,
    ppi_loop,
)
from rcac_companion.learning.hyperparameters import Hyperparameters, filter_arrays
from rcac_companion.learning.px4_ready import (
    ROW_SIZE,
    WORK_ROWS,
    Px4FeasibleSet,
    project_gains,
)
from rcac_companion.learning.rcac import block_size, rcac_derivative, rcac_gains
from rcac_companion.learning.vehicle_plant import (
    EXT_ACT_START,
    EXT_ACTUATORS,
    EXT_CMD_DELAY,
    EXT_D_ATT,
    EXT_D_POS,
    EXT_D_RATE,
    EXT_DELAY_START,
    EXT_DELAYS,
    EXT_DRAG_ANG,
    EXT_DRAG_LIN,
    EXT_DRAG_QUAD,
    EXT_FMAX,
    EXT_KF,
    EXT_MODEL,
    EXT_PROJECT,
    EXT_SIZE,
    EXT_SMAX,
    EXT_SMIN,
    EXT_TDOWN,
    EXT_TUP,
    RMAT_COLS,
    LearningPlant,
)
from rcac_companion.missions import Mission, reference
from sim.aot import kernel, njit
from sim.rigid_body import STATE_SIZE as BODY_SIZE
from sim.rigid_body import (
    normalize_quaternion,
    rigid_body_derivative,
    rigid_body_derivative_forced,
)
from sim.rotations import quat_to_rotation, rotation_to_euler321, wrap_pi
from sim.vehicle_profile import VehicleProfile

N_GAINS = 3
INTEG = BODY_SIZE
RCAC_START = INTEG + 6

# Layout of the per-evaluation output vector (what is recorded and plotted).
OUT_THETA = 0        # 18: [k_p1, k_p2, k_i] per loop
OUT_PHI = 18         # 18: [e, e_v, int e_v] per loop
OUT_FILT = 36        # 24: [Phi_f (3), u_f] per loop
OUT_Z = 60           # 6: the RCAC's z per loop: y - r (or r - y, setup.performance);
                     #    inner loops in the law's angle unit (rad by default)
OUT_U = 66           # 6: u = Phi theta per loop (N / outer_force_scale, N m / inner_torque_scale)
OUT_THRUST = 72      # 1: thrust applied [N]
OUT_TORQUE = 73      # 3: torque applied [N m], body FRD
OUT_EULER = 76       # 3: roll, pitch, yaw [rad]
OUT_EULER_REF = 79   # 3: desired roll, pitch, reference yaw [rad]
OUT_REF = 82         # 3: position reference, NED [m]
OUT_REF_RATE = 85    # 3: velocity reference, NED [m/s]
OUT_FORCE = 88       # 3: desired force F_d incl. gravity feed-forward, NED [N]
OUT_SIZE = 91
HIST_T, HIST_X, HIST_OUT = 0, 1, 1 + BODY_SIZE
HIST_SIZE = 1 + BODY_SIZE + OUT_SIZE
STAGE_SIZE = 30      # per loop: Phi_f (3), u_f, z

WORK_SIZE = N_GAINS * N_GAINS + 3 * WORK_ROWS  # scratch: the Cholesky factor, the projection
STATUS_OK, STATUS_NONFINITE, STATUS_OUT_OF_BOUNDS = 0, 1, 2
POSITION_BOUND_M = 1.0e3   # a learning run this far off, or spinning this fast, is lost:
RATE_BOUND_RAD_S = 1.0e2   # stopping early keeps diverging runs cheap (they cost most in tune)


@njit(cache=True, _nrt=False)
def _vehicle_wrench(x, thrust, tx, ty, tz, ext, rmat, dx):
    """Rotors between the law and the rigid body (:mod:`.vehicle_plant`): the derivative of
    the rotor states into ``dx`` for the commanded wrench (thrust [N], torque [N m]); returns
    the wrench the rotor states produce."""
    a0 = int(ext[EXT_ACT_START])
    linear = ext[EXT_MODEL] > 0.5
    kf, smin, smax, fmax = ext[EXT_KF], ext[EXT_SMIN], ext[EXT_SMAX], ext[EXT_FMAX]
    t_out = tx_out = ty_out = tz_out = 0.0
    # yaw gives way first where the rotors saturate (as PX4's allocator desaturates): the
    # largest share of the yaw torque that keeps every rotor within [0, F_max]
    share = 1.0
    for r in range(rmat.shape[0]):
        base = rmat[r, 0] * thrust + rmat[r, 1] * tx + rmat[r, 2] * ty
        yaw_part = rmat[r, 3] * tz
        if base + yaw_part > fmax and yaw_part > 0.0:
            share = min(share, max(fmax - base, 0.0) / yaw_part)
        elif base + yaw_part < 0.0 and yaw_part < 0.0:
            share = min(share, max(base, 0.0) / -yaw_part)
    for r in range(rmat.shape[0]):
        f = rmat[r, 0] * thrust + rmat[r, 1] * tx + rmat[r, 2] * ty + share * rmat[r, 3] * tz
        u = min(max(f / fmax, 0.0), 1.0)
        cmd = min(max(u, smin), smax) if linear else max(smax * math.sqrt(u), smin)
        s = x[a0 + r]
        lag = ext[EXT_TUP] if cmd > s else ext[EXT_TDOWN]
        dx[a0 + r] = (cmd - s) / lag
        fr = kf * s if linear else kf * s * s
        t_out += fr
        tx_out -= rmat[r, 5] * fr
        ty_out += rmat[r, 4] * fr
        tz_out += rmat[r, 6] * fr
    return t_out, tx_out, ty_out, tz_out


@njit(cache=True, _nrt=False)
def _vehicle_derivative(x, thrust, tx, ty, tz, mass, jxx, jyy, jzz, g, ext, rmat, dx):
    """The rigid body with the rotors' wrench and the airframe's drag (no wind)."""
    t_r, tx_r, ty_r, tz_r = _vehicle_wrench(x, thrust, tx, ty, tz, ext, rmat, dx)
    tx_r -= ext[EXT_DRAG_ANG] * x[10]
    ty_r -= ext[EXT_DRAG_ANG + 1] * x[11]
    tz_r -= ext[EXT_DRAG_ANG + 2] * x[12]
    rot = quat_to_rotation(x[6], x[7], x[8], x[9])
    bx = rot[0] * x[3] + rot[3] * x[4] + rot[6] * x[5]
    by = rot[1] * x[3] + rot[4] * x[4] + rot[7] * x[5]
    bz = rot[2] * x[3] + rot[5] * x[4] + rot[8] * x[5]
    speed = math.sqrt(bx * bx + by * by + bz * bz)
    fbx = -ext[EXT_DRAG_LIN] * bx - ext[EXT_DRAG_QUAD] * speed * bx
    fby = -ext[EXT_DRAG_LIN + 1] * by - ext[EXT_DRAG_QUAD + 1] * speed * by
    fbz = -ext[EXT_DRAG_LIN + 2] * bz - ext[EXT_DRAG_QUAD + 2] * speed * bz
    fn = rot[0] * fbx + rot[1] * fby + rot[2] * fbz
    fe = rot[3] * fbx + rot[4] * fby + rot[5] * fbz
    fd = rot[6] * fbx + rot[7] * fby + rot[8] * fbz
    rigid_body_derivative_forced(x, 0, t_r, tx_r, ty_r, tz_r, fn, fe, fd, mass, jxx, jyy, jzz,
                                 g, dx)
    return t_r, tx_r, ty_r, tz_r


@njit(cache=True, _nrt=False)
def closed_loop_rhs(t, x, dx, out, plant, opts, kind, traj, yaw_ref, fa, fb, fc, nf, offs,
                    r_z, r_theta, adapt, fixed_theta, ext, rmat, proj, kmax, work):
    """Derivative of the closed-loop state ``x`` at time ``t`` [s] into ``dx``; the signals of
    this evaluation go to ``out`` (layout OUT_*). ``plant = [m, Jxx, Jyy, Jzz, g]``;
    ``opts`` is the controller's option vector with the learning setup's entries filled in
    (:meth:`rcac_companion.learning.setup.LearningSetup.apply`). ``ext``, ``rmat``: the
    vehicle's actuators and feedback lags (:mod:`.vehicle_plant`; zeros: the ideal model);
    ``proj``, ``kmax``: the PX4-feasible set (:mod:`.px4_ready`), used when
    ``ext[EXT_PROJECT]`` is set."""
    gain_scale = opts[OPT_GAIN_SCALE]
    z_is_y_minus_r = opts[OPT_Z_SIGN] > 0.0
    for i in range(6):
        if adapt:
            rcac_gains(x, offs[i], N_GAINS, nf[i], r_theta[i], out, OUT_THETA + 3 * i, work)
            if gain_scale != 1.0:  # the paper's printed minimizer, theta = P b (setup.py)
                for j in range(3):
                    out[OUT_THETA + 3 * i + j] *= gain_scale
        else:
            for j in range(3):
                out[OUT_THETA + 3 * i + j] = fixed_theta[i, j]
    if adapt and ext[EXT_PROJECT] > 0.5:
        project_gains(out, OUT_THETA, proj, kmax, x, offs, nf, r_theta,
                      work[N_GAINS * N_GAINS:N_GAINS * N_GAINS + 3 * WORK_ROWS].reshape(
                          (WORK_ROWS, 3)))
    delayed = ext[EXT_DELAYS] > 0.5
    if ext[EXT_CMD_DELAY] > 0.0:
        rn, re, rd, vn, ve, vd = reference(kind, traj, max(t - ext[EXT_CMD_DELAY], 0.0))
    else:
        rn, re, rd, vn, ve, vd = reference(kind, traj, t)
    ref = (rn, re, rd)
    ref_rate = (vn, ve, vd)
    mass, jxx, jyy, jzz, g = plant[0], plant[1], plant[2], plant[3], plant[4]
    rot = quat_to_rotation(x[6], x[7], x[8], x[9])
    roll, pitch, yaw = rotation_to_euler321(rot[0], rot[3], rot[6], rot[7], rot[8])
    rates = inner_measurements(roll, pitch, x[10], x[11], x[12], opts)
    angles = (roll, pitch, yaw)
    if delayed:  # the law sees lagged signals; the lags follow the true ones
        d0 = int(ext[EXT_DELAY_START])
        for i in range(3):
            dx[d0 + i] = (x[i] - x[d0 + i]) / ext[EXT_D_POS]
            dx[d0 + 3 + i] = (x[3 + i] - x[d0 + 3 + i]) / ext[EXT_D_POS]
            dx[d0 + 6 + i] = wrap_pi(angles[i] - x[d0 + 6 + i]) / ext[EXT_D_ATT]
            dx[d0 + 9 + i] = (rates[i] - x[d0 + 9 + i]) / ext[EXT_D_RATE]
        pos = (x[d0], x[d0 + 1], x[d0 + 2])
        vel = (x[d0 + 3], x[d0 + 4], x[d0 + 5])
        angles = (x[d0 + 6], x[d0 + 7], x[d0 + 8])
        rates = (x[d0 + 9], x[d0 + 10], x[d0 + 11])
    else:
        pos = (x[0], x[1], x[2])
        vel = (x[3], x[4], x[5])
    yaw_r = yaw_ref
    if opts[OPT_YAW_STEP] != 0.0 and t >= opts[OPT_YAW_STEP_T]:
        yaw_r = yaw_ref + opts[OPT_YAW_STEP]
    use_vff = opts[OPT_VELOCITY_FF] > 0.5
    for i in range(3):
        o = OUT_THETA + 3 * i
        e = ref[i] - pos[i]
        ff = ref_rate[i] if use_vff else 0.0
        u, e_v = ppi_loop(out[o], out[o + 1], out[o + 2], e, vel[i], x[INTEG + i], ff)
        out[OUT_PHI + 3 * i] = e
        out[OUT_PHI + 3 * i + 1] = e_v
        out[OUT_PHI + 3 * i + 2] = x[INTEG + i]
        out[OUT_Z + i] = -e if z_is_y_minus_r else e
        out[OUT_U + i] = u
        out[OUT_REF + i] = ref[i]
        out[OUT_REF_RATE + i] = ref_rate[i]
        dx[INTEG + i] = e_v
    fx = outer_force(out[OUT_U], 0, opts)
    fy = outer_force(out[OUT_U + 1], 1, opts)
    fz = outer_force(out[OUT_U + 2], 2, opts) - mass * g * opts[OPT_GRAVITY_FF]
    thrust, roll_d, pitch_d = force_to_attitude(
        fx, fy, fz, yaw_r, rot[2], rot[5], rot[8], opts[OPT_PROJECTED] > 0.5, opts[OPT_MAX_TILT]
    )
    thrust = min(thrust, opts[OPT_MAX_THRUST])
    wanted = (roll_d, pitch_d, yaw_r)
    for i in range(3):
        o = OUT_THETA + 9 + 3 * i
        e = inner_error(wanted[i] - angles[i], opts)
        u, e_v = ppi_loop(out[o], out[o + 1], out[o + 2], e, rates[i], x[INTEG + 3 + i], 0.0)
        out[OUT_PHI + 9 + 3 * i] = e
        out[OUT_PHI + 9 + 3 * i + 1] = e_v
        out[OUT_PHI + 9 + 3 * i + 2] = x[INTEG + 3 + i]
        out[OUT_Z + 3 + i] = -e if z_is_y_minus_r else e
        out[OUT_U + 3 + i] = u
        out[OUT_EULER + i] = angles[i]
        out[OUT_EULER_REF + i] = wanted[i]
        dx[INTEG + 3 + i] = e_v
        lim = opts[OPT_MAX_TORQUE + i]
        out[OUT_TORQUE + i] = max(-lim, min(lim, inner_torque(u, i, opts)))
    out[OUT_THRUST] = thrust
    out[OUT_FORCE] = fx
    out[OUT_FORCE + 1] = fy
    out[OUT_FORCE + 2] = fz
    torque = (out[OUT_TORQUE], out[OUT_TORQUE + 1], out[OUT_TORQUE + 2])
    for i in range(6):
        if adapt:
            rcac_derivative(x, offs[i], N_GAINS, nf[i], fa[i], fb[i], fc[i], r_z[i],
                            out[OUT_Z + i], out, OUT_PHI + 3 * i, out[OUT_U + i], dx,
                            out, OUT_FILT + 4 * i)
        else:
            for j in range(offs[i], offs[i] + block_size(N_GAINS, nf[i])):
                dx[j] = 0.0
            for j in range(4):
                out[OUT_FILT + 4 * i + j] = 0.0
    if ext[EXT_ACTUATORS] > 0.5:  # the rotors' wrench, not the law's, moves the body
        t_r, tx_r, ty_r, tz_r = _vehicle_derivative(x, thrust, torque[0], torque[1],
                                                    torque[2], mass, jxx, jyy, jzz, g, ext,
                                                    rmat, dx)
        out[OUT_THRUST] = t_r
        out[OUT_TORQUE] = tx_r
        out[OUT_TORQUE + 1] = ty_r
        out[OUT_TORQUE + 2] = tz_r
    else:
        rigid_body_derivative(x, 0, thrust, torque[0], torque[1], torque[2], mass, jxx, jyy,
                              jzz, g, dx)


@njit(cache=True, _nrt=False)
def _check(x):
    for i in range(x.size):
        if not math.isfinite(x[i]):
            return STATUS_NONFINITE
    for i in range(3):
        if abs(x[i]) > POSITION_BOUND_M or abs(x[10 + i]) > RATE_BOUND_RAD_S:
            return STATUS_OUT_OF_BOUNDS
    return STATUS_OK


@njit(cache=True, _nrt=False)
def _record_stage(stages, k, s, out):
    for i in range(6):
        for j in range(4):
            stages[k, s, 5 * i + j] = out[OUT_FILT + 4 * i + j]
        stages[k, s, 5 * i + 4] = out[OUT_Z + i]


@njit(cache=True)
def rk4_integrate(x, h, k0, nsteps, record_every, hist, row0, stages,
                  plant, opts, kind, traj, yaw_ref, fa, fb, fc, nf, offs, r_z, r_theta,
                  adapt, fixed_theta, ext, rmat, proj, kmax):
    """Advance ``x`` in place by ``nsteps`` classic RK4 steps of ``h`` [s], from step ``k0``
    (t = k0 h). Every ``record_every``-th step's start is written to ``hist`` from row
    ``row0`` ([t, body state, outputs]); if ``stages`` has rows, the filtered regressors of
    every stage are written there (row = global step). Returns ``(status, steps_done, row)``."""
    n = x.size
    k1, k2, k3, k4, xt = (np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n))
    out = np.empty(OUT_SIZE)
    work = np.empty(WORK_SIZE)
    keep_stages = stages.shape[0] > 0
    row = row0
    for k in range(nsteps):
        step = k0 + k
        t = step * h
        closed_loop_rhs(t, x, k1, out, plant, opts, kind, traj, yaw_ref, fa, fb, fc, nf, offs,
                        r_z, r_theta, adapt, fixed_theta,
                        ext, rmat, proj, kmax, work)
        if step % record_every == 0 and row < hist.shape[0]:
            hist[row, HIST_T] = t
            for j in range(BODY_SIZE):
                hist[row, HIST_X + j] = x[j]
            for j in range(OUT_SIZE):
                hist[row, HIST_OUT + j] = out[j]
            row += 1
        if keep_stages:
            _record_stage(stages, step, 0, out)
        for j in range(n):
            xt[j] = x[j] + 0.5 * h * k1[j]
        closed_loop_rhs(t + 0.5 * h, xt, k2, out, plant, opts, kind, traj, yaw_ref, fa, fb, fc,
                        nf, offs, r_z, r_theta, adapt, fixed_theta,
                        ext, rmat, proj, kmax, work)
        if keep_stages:
            _record_stage(stages, step, 1, out)
        for j in range(n):
            xt[j] = x[j] + 0.5 * h * k2[j]
        closed_loop_rhs(t + 0.5 * h, xt, k3, out, plant, opts, kind, traj, yaw_ref, fa, fb, fc,
                        nf, offs, r_z, r_theta, adapt, fixed_theta,
                        ext, rmat, proj, kmax, work)
        if keep_stages:
            _record_stage(stages, step, 2, out)
        for j in range(n):
            xt[j] = x[j] + h * k3[j]
        closed_loop_rhs(t + h, xt, k4, out, plant, opts, kind, traj, yaw_ref, fa, fb, fc, nf,
                        offs, r_z, r_theta, adapt, fixed_theta,
                        ext, rmat, proj, kmax, work)
        if keep_stages:
            _record_stage(stages, step, 3, out)
        for j in range(n):
            x[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        normalize_quaternion(x, 0)
        status = _check(x)
        if status != STATUS_OK:
            return status, k + 1, row
    return STATUS_OK, nsteps, row


# Dormand-Prince 5(4) tableau (Dormand & Prince 1980; as scipy's RK45).
DP_C2, DP_C3, DP_C4, DP_C5 = 1.0 / 5.0, 3.0 / 10.0, 4.0 / 5.0, 8.0 / 9.0
DP_A21 = 1.0 / 5.0
DP_A31, DP_A32 = 3.0 / 40.0, 9.0 / 40.0
DP_A41, DP_A42, DP_A43 = 44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0
DP_A51, DP_A52, DP_A53, DP_A54 = 19372.0 / 6561.0, -25360.0 / 2187.0, 64448.0 / 6561.0, \
    -212.0 / 729.0
DP_A61, DP_A62, DP_A63, DP_A64, DP_A65 = 9017.0 / 3168.0, -355.0 / 33.0, 46732.0 / 5247.0, \
    49.0 / 176.0, -5103.0 / 18656.0
DP_B1, DP_B3, DP_B4, DP_B5, DP_B6 = 35.0 / 384.0, 500.0 / 1113.0, 125.0 / 192.0, \
    -2187.0 / 6784.0, 11.0 / 84.0
DP_E1, DP_E3, DP_E4, DP_E5, DP_E6, DP_E7 = -71.0 / 57600.0, 71.0 / 16695.0, -71.0 / 1920.0, \
    17253.0 / 339200.0, -22.0 / 525.0, 1.0 / 40.0
DP_WEIGHTS = np.array([DP_B1, 0.0, DP_B3, DP_B4, DP_B5, DP_B6])
"""Quadrature weights (times h) of the six stages whose signals are recorded."""

STATUS_BUFFER_FULL, STATUS_STEP_COLLAPSED = 3, 4
MIN_STEP_S = 1e-10


@njit(cache=True, _nrt=False)
def _record_row(hist, row, t, x, out):
    hist[row, HIST_T] = t
    for j in range(BODY_SIZE):
        hist[row, HIST_X + j] = x[j]
    for j in range(OUT_SIZE):
        hist[row, HIST_OUT + j] = out[j]


@njit(cache=True)
def dopri5_integrate(x, t, t_end, t_pause, h, k1, out1, fresh, rtol, atol, h_max, max_norm,
                     hist, row0, stages, stage_h, srow0, plant, opts, kind, traj, yaw_ref, fa,
                     fb, fc, nf, offs, r_z, r_theta, adapt, fixed_theta, ext, rmat, proj,
                     kmax):
    """Advance ``x`` in place from ``t`` towards ``t_end`` [s] with adaptive Dormand-Prince
    5(4) (local extrapolation, error norm as scipy's RK45: RMS of err / (atol + rtol |x|);
    with ``max_norm`` the largest of them, as MATLAB's ode45).

    It returns after the first accepted step that reaches ``t_pause`` (for progress
    reports); steps are never shortened for a pause, only to land on ``t_end``, and the
    first-same-as-last derivative ``k1`` (with its outputs ``out1``) is carried from call to
    call (computed here only when ``fresh``), so where a run pauses does not change its
    result by a single bit.

    ``h`` is the first step to try. The signals at the start (if ``row0 == 0``) and after
    every accepted step go to ``hist`` rows; if ``stages`` has rows, the recorded signals of
    the six weighted stages of every accepted step go there, with the step in ``stage_h``.
    Returns ``(status, t, h_next, row, srow, evaluations)``; on ``STATUS_BUFFER_FULL`` the
    caller grows the buffers and calls again from the returned ``t`` and ``h``."""
    n = x.size
    k2, k3, k4, k5, k6, k7 = (np.empty(n), np.empty(n), np.empty(n), np.empty(n),
                              np.empty(n), np.empty(n))
    xt, xn = np.empty(n), np.empty(n)
    out = np.empty(OUT_SIZE)
    work = np.empty(WORK_SIZE)
    keep_stages = stages.shape[0] > 0
    row, srow, evals = row0, srow0, 0
    if fresh:
        closed_loop_rhs(t, x, k1, out1, plant, opts, kind, traj, yaw_ref, fa, fb, fc, nf, offs,
                        r_z, r_theta, adapt, fixed_theta,
                        ext, rmat, proj, kmax, work)
        evals += 1
    if row == 0:
        _record_row(hist, row, t, x, out1)
        row += 1
    while t < t_end:
        if row >= hist.shape[0] or (keep_stages and srow >= stages.shape[0]):
            return STATUS_BUFFER_FULL, t, h, row, srow, evals
        h = min(h, h_max)
        if h < MIN_STEP_S:
            return STATUS_STEP_COLLAPSED, t, h, row, srow, evals
        h_try = h
        lands = t + h >= t_end - 1e-9 * max(1.0, t_end)  # no round-off sliver left over
        if lands:
            h = t_end - t
        if keep_stages:
            _record_stage(stages, srow, 0, out1)
        for j in range(n):
            xt[j] = x[j] + h * DP_A21 * k1[j]
        closed_loop_rhs(t + DP_C2 * h, xt, k2, out, plant, opts, kind, traj, yaw_ref, fa, fb,
                        fc, nf, offs, r_z, r_theta, adapt, fixed_theta,
                        ext, rmat, proj, kmax, work)
        if keep_stages:
            _record_stage(stages, srow, 1, out)
        for j in range(n):
            xt[j] = x[j] + h * (DP_A31 * k1[j] + DP_A32 * k2[j])
        closed_loop_rhs(t + DP_C3 * h, xt, k3, out, plant, opts, kind, traj, yaw_ref, fa, fb,
                        fc, nf, offs, r_z, r_theta, adapt, fixed_theta,
                        ext, rmat, proj, kmax, work)
        if keep_stages:
            _record_stage(stages, srow, 2, out)
        for j in range(n):
            xt[j] = x[j] + h * (DP_A41 * k1[j] + DP_A42 * k2[j] + DP_A43 * k3[j])
        closed_loop_rhs(t + DP_C4 * h, xt, k4, out, plant, opts, kind, traj, yaw_ref, fa, fb,
                        fc, nf, offs, r_z, r_theta, adapt, fixed_theta,
                        ext, rmat, proj, kmax, work)
        if keep_stages:
            _record_stage(stages, srow, 3, out)
        for j in range(n):
            xt[j] = x[j] + h * (DP_A51 * k1[j] + DP_A52 * k2[j] + DP_A53 * k3[j]
                                + DP_A54 * k4[j])
        closed_loop_rhs(t + DP_C5 * h, xt, k5, out, plant, opts, kind, traj, yaw_ref, fa, fb,
                        fc, nf, offs, r_z, r_theta, adapt, fixed_theta,
                        ext, rmat, proj, kmax, work)
        if keep_stages:
            _record_stage(stages, srow, 4, out)
        for j in range(n):
            xt[j] = x[j] + h * (DP_A61 * k1[j] + DP_A62 * k2[j] + DP_A63 * k3[j]
                                + DP_A64 * k4[j] + DP_A65 * k5[j])
        closed_loop_rhs(t + h, xt, k6, out, plant, opts, kind, traj, yaw_ref, fa, fb, fc, nf,
                        offs, r_z, r_theta, adapt, fixed_theta,
                        ext, rmat, proj, kmax, work)
        if keep_stages:
            _record_stage(stages, srow, 5, out)
        for j in range(n):
            xn[j] = x[j] + h * (DP_B1 * k1[j] + DP_B3 * k3[j] + DP_B4 * k4[j] + DP_B5 * k5[j]
                                + DP_B6 * k6[j])
        closed_loop_rhs(t + h, xn, k7, out, plant, opts, kind, traj, yaw_ref, fa, fb, fc, nf,
                        offs, r_z, r_theta, adapt, fixed_theta,
                        ext, rmat, proj, kmax, work)
        evals += 6
        acc = 0.0
        for j in range(n):
            e = h * (DP_E1 * k1[j] + DP_E3 * k3[j] + DP_E4 * k4[j] + DP_E5 * k5[j]
                     + DP_E6 * k6[j] + DP_E7 * k7[j])
            scale = atol + rtol * max(abs(x[j]), abs(xn[j]))
            if max_norm:
                acc = max(acc, abs(e / scale))
            else:
                acc += (e / scale) ** 2
        err = acc if max_norm else math.sqrt(acc / n)
        if not math.isfinite(err):
            err = 1e10
        if err <= 1.0:
            t = t_end if lands else t + h
            for j in range(n):
                x[j] = xn[j]
                k1[j] = k7[j]
            normalize_quaternion(x, 0)
            for j in range(OUT_SIZE):
                out1[j] = out[j]
            _record_row(hist, row, t, x, out1)
            row += 1
            if keep_stages:
                stage_h[srow] = h
                srow += 1
            status = _check(x)
            if status != STATUS_OK:
                return status, t, h, row, srow, evals
            factor = 10.0 if err == 0.0 else min(10.0, 0.9 * err ** -0.2)
            if lands:
                h = max(h, h_try)
            h *= factor
            if t >= t_pause:
                return STATUS_OK, t, h, row, srow, evals
        else:
            h *= max(0.2, 0.9 * err ** -0.2)
    return STATUS_OK, t, h, row, srow, evals


# The three entry points Python calls, precompiled at install (sim.aot); the types are those
# ClosedLoop.args() and simulate() pass.
_LOOP_ARGS = """f8[::1], f8[::1], i8, f8[::1], f8, f8[:,:,::1], f8[:,::1], f8[:,::1], i8[::1],
    i8[::1], f8[::1], f8[:,::1], b1, f8[:,::1], f8[::1], f8[:,::1], f8[:,::1], f8[:,:,::1]"""
rhs_kernel = kernel(closed_loop_rhs, f"void(f8, f8[::1], f8[::1], f8[::1], {_LOOP_ARGS}, f8[::1])")
rk4_kernel = kernel(rk4_integrate, "UniTuple(i8, 3)(f8[::1], f8, i8, i8, i8, f8[:,::1], i8, "
                    f"f8[:,:,::1], {_LOOP_ARGS})")
dopri5_kernel = kernel(dopri5_integrate, "Tuple((i8, f8, f8, i8, i8, i8))(f8[::1], f8, f8, f8, "
                       "f8, f8[::1], f8[::1], b1, f8, f8, f8, b1, f8[:,::1], i8, f8[:,:,::1], "
                       f"f8[::1], i8, {_LOOP_ARGS})")


@dataclass(frozen=True)
class ClosedLoop:
    """Everything the compiled right-hand side needs, built from plain settings.

    Args:
        mission: the reference trajectory.
        hyperparameters: CT-RCAC settings and controller options.
        vehicle: rigid-body numbers.
        fixed_gains: (6, 3) gains to fly with adaptation off; None to learn from zero.
        plant: the vehicle's actuators and feedback lags (:mod:`.vehicle_plant`); None: the
            paper's ideal rigid body (bit-identical to the closed loop without them).
        feasible: project the gain estimate onto this PX4-feasible set at every evaluation
            (:mod:`.px4_ready`); None: the unconstrained CT-RCAC minimizer.
    """

    mission: Mission
    hyperparameters: Hyperparameters
    vehicle: VehicleProfile
    fixed_gains: np.ndarray | None = None
    plant: LearningPlant | None = None
    feasible: Px4FeasibleSet | None = None

    @property
    def adapt(self) -> bool:
        return self.fixed_gains is None

    def args(self) -> tuple:
        """Arguments after ``(t, x, dx, out)`` of :func:`closed_loop_rhs`, minus ``work``
        (built once per closed loop; the arrays are read, never written)."""
        return self._args

    @cached_property
    def _args(self) -> tuple:
        fa, fb, fc, orders, r_z, r_theta = filter_arrays(self.hyperparameters)
        offs = np.empty(6, dtype=np.int64)
        o = RCAC_START
        for i in range(6):
            offs[i] = o
            o += block_size.py_func(N_GAINS, int(orders[i]))
        v = self.vehicle
        plant = np.array([v.mass_kg, *v.inertia_kg_m2, v.gravity_m_s2])
        fixed = np.zeros((6, 3)) if self.fixed_gains is None else np.asarray(
            self.fixed_gains, dtype=np.float64).reshape(6, 3)
        opts = self.hyperparameters.setup.apply(self.hyperparameters.controller.as_array())
        if self.plant is None:
            ext, rmat = np.zeros(EXT_SIZE), np.zeros((0, RMAT_COLS))
        else:
            ext, rmat = self.plant.arrays(o)
        if self.feasible is None:
            proj, kmax = np.zeros((5, ROW_SIZE)), np.zeros((1, 1, 1))
        else:
            ext[EXT_PROJECT] = 1.0
            proj, kmax = self.feasible.rows, self.feasible.kmax
        return (plant, opts, int(self.mission.kind),
                self.mission.params, float(self.mission.yaw_rad), fa, fb, fc, orders, offs,
                r_z, r_theta, self.adapt, fixed, ext, rmat, np.ascontiguousarray(proj),
                np.ascontiguousarray(kmax))

    def state_size(self) -> int:
        args = self.args()
        extra = 0 if self.plant is None else self.plant.extra_states()
        return int(args[9][-1] + block_size.py_func(N_GAINS, int(args[8][-1]))) + extra

    def initial_state(self) -> np.ndarray:
        """At rest at the origin, integrators and CT-RCAC data empty; level unless the
        hyperparameters' ``[setup]`` gives an initial attitude; rotors (with a vehicle plant)
        at hover, feedback lags at the start's values."""
        x = np.zeros(self.state_size())
        setup = self.hyperparameters.setup
        if setup.initial_euler_deg == (0.0, 0.0, 0.0):
            x[6] = 1.0
        else:
            x[6:10] = setup.initial_quaternion()
        if self.plant is not None:
            n = self.plant.extra_states()
            euler0 = tuple(math.radians(a) for a in setup.initial_euler_deg)
            x[x.size - n:] = self.plant.initial_extra(euler0)
        return x

    def rhs(self) -> Callable[[float, np.ndarray], np.ndarray]:
        """A Python ``f(t, x) -> dx/dt`` of the same compiled law, for scipy integrators."""
        args = self.args()
        out = np.empty(OUT_SIZE)
        work = np.empty(WORK_SIZE)

        def f(t: float, x: np.ndarray) -> np.ndarray:
            dx = np.empty_like(x)
            rhs_kernel(t, x, dx, out, *args, work)
            return dx

        return f

    def outputs(self, t: float, x: np.ndarray) -> np.ndarray:
        """The output vector (layout OUT_*) at one state."""
        dx = np.empty_like(x)
        out = np.empty(OUT_SIZE)
        rhs_kernel(float(t), x, dx, out, *self.args(), np.empty(WORK_SIZE))
        return out


@dataclass
class Run:
    """A simulated run and its recorded signals (sampled every ``record_step_s``).

    Attributes:
        loop: the closed loop that was run.
        t: sample times [s], shape (N,).
        state: rigid-body state at each sample, shape (N, 13).
        outputs: output vector at each sample, shape (N, OUT_SIZE).
        final_state: the full closed-loop state at the end.
        gains: (6, 3) gains at the end, rows in LOOPS order, columns [k_p1, k_p2, k_i].
        status: ``"ok"`` or ``"diverged"``.
        message: why it diverged ('' if it did not).
        step_s: the integrator step [s] (``dopri5``: the median accepted step).
        integrator: ``dopri5`` or ``rk4``.
        stages: recorded signals of every weighted integrator stage, (steps, stages, 30):
            per loop Phi_f (3), u_f, z; if asked for.
        stage_weights: (steps, stages) quadrature weights [s] of those stages, such that
            the integral of any recorded signal over the run is sum(weights * signal).
        rtol, atol: the adaptive integrator's tolerances (None for ``rk4``).
    """

    loop: ClosedLoop
    t: np.ndarray
    state: np.ndarray
    outputs: np.ndarray
    final_state: np.ndarray
    gains: np.ndarray
    status: str
    message: str
    step_s: float
    integrator: str = "dopri5"
    stages: np.ndarray | None = None
    stage_weights: np.ndarray | None = None
    rtol: float | None = None
    atol: float | None = None

    @property
    def position(self) -> np.ndarray:
        """Position, NED [m], (N, 3)."""
        return self.state[:, 0:3]

    @property
    def reference(self) -> np.ndarray:
        """Position reference, NED [m], (N, 3)."""
        return self.outputs[:, OUT_REF:OUT_REF + 3]

    @property
    def euler(self) -> np.ndarray:
        """Roll, pitch, yaw [rad], (N, 3)."""
        return self.outputs[:, OUT_EULER:OUT_EULER + 3]

    @property
    def euler_reference(self) -> np.ndarray:
        """Desired roll, pitch and reference yaw [rad], (N, 3)."""
        return self.outputs[:, OUT_EULER_REF:OUT_EULER_REF + 3]

    @property
    def thrust(self) -> np.ndarray:
        """Thrust applied [N], (N,)."""
        return self.outputs[:, OUT_THRUST]

    @property
    def torque(self) -> np.ndarray:
        """Body torque applied [N m], FRD, (N, 3)."""
        return self.outputs[:, OUT_TORQUE:OUT_TORQUE + 3]

    @property
    def theta(self) -> np.ndarray:
        """Gains over time, (N, 6, 3)."""
        return self.outputs[:, OUT_THETA:OUT_THETA + 18].reshape(-1, 6, 3)

    def rms_last(self, window_s: float = 20.0) -> dict[str, float]:
        """RMS tracking error over the last ``window_s`` seconds: x, y, z [m], yaw [rad].

        The mean square is the time integral of the squared error over the window
        (trapezoid rule on the recorded samples, which need not be uniform) over its length.
        """
        sel = self.t >= self.t[-1] - window_s - 1e-9
        t = self.t[sel]
        err = self.position[sel] - self.reference[sel]
        yaw_err = (self.euler[sel, 2] - self.euler_reference[sel, 2] + np.pi) % (2 * np.pi) - np.pi
        span = t[-1] - t[0]

        def rms(e):
            return float(np.sqrt(np.trapezoid(e ** 2, t) / span)) if span > 0 else float(abs(e[-1]))

        return {"x": rms(err[:, 0]), "y": rms(err[:, 1]), "z": rms(err[:, 2]), "yaw": rms(yaw_err)}

    def gains_dict(self) -> dict[str, list[float]]:
        """Gains keyed by loop name."""
        return {loop: [float(v) for v in self.gains[i]] for i, loop in enumerate(LOOPS)}


MAX_DURATION_S = 3600.0
"""Longest run :func:`simulate` accepts [s]: 36 of the paper's 100-s runs. The record is held
in memory, about 55 kB per second of run (measured: 100 s 169 MB, 1000 s 220 MB peak), so
an hour is about 0.4 GB and a day (the bound before) was several GB."""

MAX_RK4_STEPS = 10_000_000
"""Most ``rk4`` steps one run may take: 1e7 steps are about 2.5 minutes of computing (a
100-s run at 10 us steps); a smaller step is refused rather than started for hours."""


def check_step(duration_s: float, step_s: float, integrator: str = "rk4") -> None:
    """Refuse (ValueError) a step that is not positive, longer than the run, or, for ``rk4``,
    would need more than :data:`MAX_RK4_STEPS` steps; for ``dopri5`` (where it is the first
    step tried) one below :data:`MIN_STEP_S`, where the adaptive step counts as collapsed."""
    if not (math.isfinite(step_s) and 0.0 < step_s <= duration_s):
        raise ValueError(f"step must be positive and at most the duration, got {step_s!r}")
    if integrator == "rk4" and duration_s / step_s > MAX_RK4_STEPS:
        raise ValueError(f"{step_s:g} s would take {duration_s / step_s:.3g} RK4 steps for "
                         f"{duration_s:g} s; at most {MAX_RK4_STEPS:.0e} (a step of at least "
                         f"{duration_s / MAX_RK4_STEPS:.3g} s)")
    if integrator == "dopri5" and step_s < MIN_STEP_S:
        raise ValueError(f"{step_s:g} s is below the smallest Dormand-Prince step "
                         f"{MIN_STEP_S:g} s")


INTEGRATORS = ("dopri5", "rk4", "ode45")
"""``dopri5``: adaptive Dormand-Prince 5(4) (default; fewest evaluations for a given accuracy,
see docs/learning.md); ``rk4``: classic fixed-step Runge-Kutta (MATLAB's ode4);
``ode45``: the same Dormand-Prince pair at MATLAB/Simulink's defaults (:data:`ODE45`)."""

IDEAL_TOLERANCE = (1e-8, 1e-10)
"""``dopri5``'s default (rtol, atol) on the paper's ideal model (``plant`` None)."""

VEHICLE_TOLERANCE = (1e-6, 1e-8)
"""``dopri5``'s default (rtol, atol) on a vehicle plant (``ClosedLoop.plant`` given: rotors,
lags, and with ``--px4-ready`` the projection). Measured (benchmarks/bench_learning.py
``--tolerance``; x500 and sih-quadx, helix and waypoint, vehicle and px4-ready, 100 s): every
learned gain within 5.3e-4 relative of the same run at rtol 1e-11 and of scipy's DOP853 at
rtol 1e-10 (the references agree within 1.6e-4 of each other; at rtol 1e-8 the runs are
within 5.5e-5), against up to 2.2e-3 at rtol 3e-6 and 1.1e-2 at 1e-5; with the px4-ready
preset (what ``learn --px4-ready`` uses) the four px4-ready runs within 7.2e-5. The vehicle
model itself is uncertain at the percent level. It takes 1.3-2.4x fewer steps than 1e-8."""

VEHICLE_TOLERANCE_BOUND = 1e-3
"""The largest relative difference of any learned gain at :data:`VEHICLE_TOLERANCE` from a
tight reference (rtol 1e-11) that the tests accept (measured worst 5.3e-4)."""


def default_tolerance(loop: ClosedLoop) -> tuple[float, float]:
    """``dopri5``'s default (rtol, atol) for ``loop``: :data:`IDEAL_TOLERANCE` on the ideal
    model, :data:`VEHICLE_TOLERANCE` on a vehicle plant."""
    return IDEAL_TOLERANCE if loop.plant is None else VEHICLE_TOLERANCE


ODE45 = {"rtol": 1e-3, "atol": 1e-6, "max_step_fraction": 1.0 / 50.0}
"""MATLAB/Simulink's variable-step ode45 defaults: RelTol 1e-3, AbsTol 1e-6, the error's
largest component (not the RMS) against them, and Simulink's 'auto' max step, a fiftieth of
the run (2 s of a 100-s run). Its step-size controller and first step are ours, not
MATLAB's: an emulation of the accuracy, not a bit-for-bit copy."""


def simulate(
    loop: ClosedLoop,
    duration_s: float,
    step_s: float = 0.01,
    *,
    integrator: str = "dopri5",
    rtol: float | None = None,
    atol: float | None = None,
    max_step_s: float = 0.1,
    record_step_s: float = 0.01,
    record_stages: bool = False,
    progress: Callable[[float], None] | None = None,
    chunks: int = 50,
) -> Run:
    """Integrate the closed loop from rest.

    Args:
        loop: what to run.
        duration_s: run length [s] (> 0).
        step_s: ``rk4``: the fixed step [s], rounded so that whole steps fit; ``dopri5``: the
            first step tried.
        integrator: ``dopri5`` (adaptive, default), ``rk4`` (fixed step) or ``ode45``
            (Dormand-Prince at MATLAB's defaults, :data:`ODE45`; overrides rtol, atol and
            max_step_s).
        rtol, atol: ``dopri5`` local error tolerances (relative, absolute); None:
            :func:`default_tolerance` (1e-8, 1e-10 on the ideal model; 1e-6, 1e-8 on a
            vehicle plant).
        max_step_s: ``dopri5`` largest step [s]; also the coarsest spacing of the record.
        record_step_s: ``rk4`` spacing of the record [s] (a multiple of the step);
            ``dopri5`` records every accepted step.
        record_stages: keep the filtered regressors of every weighted stage, with the
            integrator's quadrature weights (for the checks of the minimizer).
        progress: called with the fraction done after each chunk.
        chunks: number of pieces the run is cut into for ``progress``.

    A run that produces non-finite numbers, leaves the bounds (1e3 m, 100 rad/s) or whose
    adaptive step collapses stops there with ``status == "diverged"``; :func:`require_ok`
    turns that into an error.
    """
    if not (math.isfinite(duration_s) and duration_s > 0.0):
        raise ValueError(f"duration must be a positive number of seconds, got {duration_s!r}")
    if duration_s > MAX_DURATION_S:
        raise ValueError(f"duration must be at most {MAX_DURATION_S:g} s (an hour), "
                         f"got {duration_s:g} s")
    if integrator not in INTEGRATORS:
        raise ValueError(f"unknown integrator {integrator!r}; choices: {', '.join(INTEGRATORS)}")
    check_step(duration_s, step_s, "dopri5" if integrator == "ode45" else integrator)
    default_rtol, default_atol = default_tolerance(loop)
    rtol = default_rtol if rtol is None else rtol
    atol = default_atol if atol is None else atol
    x = loop.initial_state()
    if integrator == "rk4":
        status, t_end, hist, stages, weights, step = _run_rk4(
            loop, x, duration_s, step_s, rtol, atol, max_step_s, record_step_s, record_stages,
            progress, max(1, chunks))
    else:
        max_norm = integrator == "ode45"
        if max_norm:
            rtol, atol = ODE45["rtol"], ODE45["atol"]
            max_step_s = duration_s * ODE45["max_step_fraction"]
        status, t_end, hist, stages, weights, step = _run_dopri5(
            loop, x, duration_s, step_s, rtol, atol, max_step_s, record_step_s, record_stages,
            progress, max(1, chunks), max_norm)
    if status == STATUS_OK:
        gains = hist[-1, HIST_OUT + OUT_THETA:HIST_OUT + OUT_THETA + 18].reshape(6, 3).copy()
        message = ""
    else:
        gains = np.full((6, 3), np.nan)
        what = {
            STATUS_NONFINITE: "non-finite state",
            STATUS_OUT_OF_BOUNDS: f"left the bounds (|position| > {POSITION_BOUND_M:g} m or "
                                  f"|rate| > {RATE_BOUND_RAD_S:g} rad/s)",
            STATUS_STEP_COLLAPSED: f"integrator step fell below {MIN_STEP_S:g} s",
        }[status]
        message = f"diverged at t = {t_end:.3f} s: {what}"
    return Run(
        loop=loop, t=hist[:, HIST_T].copy(), state=hist[:, HIST_X:HIST_OUT].copy(),
        outputs=hist[:, HIST_OUT:].copy(), final_state=x, gains=gains,
        status="ok" if status == STATUS_OK else "diverged", message=message, step_s=step,
        integrator=integrator, stages=stages, stage_weights=weights,
        rtol=None if integrator == "rk4" else rtol, atol=None if integrator == "rk4" else atol,
    )


def _run_rk4(loop, x, duration_s, step_s, rtol, atol, max_step_s, record_step_s,
             record_stages, progress, chunks):
    nsteps = max(1, int(round(duration_s / step_s)))
    h = duration_s / nsteps
    record_every = max(1, int(round(record_step_s / h)))
    hist = np.empty((nsteps // record_every + 2, HIST_SIZE))
    stages = np.empty((nsteps if record_stages else 0, 4, STAGE_SIZE))
    args = loop.args()
    status, done, row = STATUS_OK, 0, 0
    bounds = np.linspace(0, nsteps, min(chunks, nsteps) + 1).astype(np.int64)
    for c in range(bounds.size - 1):
        status, steps, row = rk4_kernel(x, h, int(bounds[c]), int(bounds[c + 1] - bounds[c]),
                                           record_every, hist, row, stages, *args)
        done += steps
        if progress is not None:
            progress(done / nsteps)
        if status != STATUS_OK:
            break
    t_end = done * h
    if status == STATUS_OK:
        hist[row, HIST_T] = t_end
        hist[row, HIST_X:HIST_OUT] = x[:BODY_SIZE]
        hist[row, HIST_OUT:] = loop.outputs(t_end, x)
        row += 1
    weights = None
    if record_stages:
        stages = stages[:done]
        weights = np.tile(np.array([1.0, 2.0, 2.0, 1.0]) * h / 6.0, (done, 1))
    return status, t_end, hist[:row], stages if record_stages else None, weights, h


def _run_dopri5(loop, x, duration_s, step_s, rtol, atol, max_step_s, record_step_s,
                record_stages, progress, chunks, max_norm=False):
    if not (rtol > 0.0 and atol > 0.0 and max_step_s > 0.0):
        raise ValueError("rtol, atol and max_step_s must be positive")
    args = loop.args()
    capacity = min(int(duration_s / max_step_s) + 1024, 1 << 16)  # grows when full
    hist = np.empty((capacity, HIST_SIZE))
    stages = np.empty((capacity if record_stages else 0, 6, STAGE_SIZE))
    stage_h = np.empty(capacity if record_stages else 0)
    t, h, row, srow = 0.0, min(step_s, 1e-3), 0, 0
    k1, out1, fresh = np.empty(x.size), np.empty(OUT_SIZE), True
    status = STATUS_OK
    for c in range(chunks):
        t_pause = duration_s * (c + 1) / chunks
        if t >= t_pause:
            continue
        while True:
            status, t, h, row, srow, _ = dopri5_kernel(
                x, t, duration_s, t_pause, h, k1, out1, fresh, rtol, atol, max_step_s,
                max_norm, hist, row, stages, stage_h, srow, *args)
            fresh = False
            if status != STATUS_BUFFER_FULL:
                break
            hist = np.concatenate([hist, np.empty_like(hist)])
            if record_stages:
                stages = np.concatenate([stages, np.empty_like(stages)])
                stage_h = np.concatenate([stage_h, np.empty_like(stage_h)])
        if progress is not None:
            progress(t / duration_s)
        if status != STATUS_OK:
            break
    weights = stage_h[:srow, None] * DP_WEIGHTS[None, :] if record_stages else None
    return (status, t, hist[:row], stages[:srow] if record_stages else None, weights,
            float(np.median(np.diff(hist[:row, HIST_T]))) if row > 1 else h)


def require_ok(run: Run, what: str = "learning run") -> Run:
    """Raise :class:`DivergedError` if the run diverged or ended with non-finite gains."""
    if run.status != "ok":
        raise DivergedError(f"{what} {run.message}")
    if not np.all(np.isfinite(run.gains)):
        raise DivergedError(f"{what} ended with non-finite gains")
    return run


REFERENCE_MAX_EVALUATIONS = 1_000_000
"""Right-hand-side evaluations :func:`simulate_reference` may spend: the 100-s runs of the
tests and benchmarks take 4,300-8,900 at rtol 1e-9 and 11,000-31,000 at rtol 1e-13 (about
7 us each), so 1e6 is over 30x the most measured and about 10 s; a law that diverges or turns
stiff without leaving the bounds is stopped here."""


def _out_of_bounds(t: float, x: np.ndarray) -> float:
    """solve_ivp event: positive inside the compiled integrators' bounds (|position| <=
    POSITION_BOUND_M, |body rate| <= RATE_BOUND_RAD_S), negative outside or non-finite."""
    body = x[:BODY_SIZE]
    if not np.all(np.isfinite(body)):
        return -1.0
    return min(POSITION_BOUND_M - float(np.max(np.abs(body[0:3]))),
               RATE_BOUND_RAD_S - float(np.max(np.abs(body[10:13]))))


_out_of_bounds.terminal = True


class _EvaluationBudget(Exception):
    pass


def simulate_reference(loop: ClosedLoop, duration_s: float, rtol: float = 1e-9,
                       atol: float = 1e-9, method: str = "DOP853",
                       max_evaluations: int = REFERENCE_MAX_EVALUATIONS):
    """Integrate the same closed loop with ``scipy.integrate.solve_ivp`` (adaptive step).

    Returns the ``OdeResult``; its ``y[:, -1]`` is the final state (only the final state is
    kept, so memory does not grow with the steps). Slow (the right-hand side is called from
    Python): a reference, not a tool.

    Raises:
        DivergedError: the run left the bounds of :func:`simulate` (1e3 m, 100 rad/s) or
            went non-finite (a terminal event), spent more than ``max_evaluations``
            right-hand-side evaluations (a stiff or diverging law), or solve_ivp failed. A
            broken law fails in seconds instead of running for CPU-minutes into gigabytes.
    """
    from scipy.integrate import solve_ivp

    f = loop.rhs()
    seen = {"n": 0, "t": 0.0}

    def counted(t: float, x: np.ndarray) -> np.ndarray:
        seen["n"] += 1
        seen["t"] = t
        if seen["n"] > max_evaluations:
            raise _EvaluationBudget
        return f(t, x)

    try:
        res = solve_ivp(counted, (0.0, duration_s), loop.initial_state(), method=method,
                        rtol=rtol, atol=atol, t_eval=(duration_s,), events=_out_of_bounds)
    except _EvaluationBudget:
        raise DivergedError(f"reference run stopped at t = {seen['t']:.3f} s after "
                            f"{max_evaluations} evaluations (a stiff or diverging law)") from None
    if res.status == 1:
        raise DivergedError(f"reference run diverged at t = {res.t_events[0][0]:.3f} s: left "
                            f"the bounds (|position| > {POSITION_BOUND_M:g} m or |rate| > "
                            f"{RATE_BOUND_RAD_S:g} rad/s) or went non-finite")
    if not res.success:
        raise DivergedError(f"reference run failed at t = {seen['t']:.3f} s: {res.message}")
    return res


def gains_of_state(loop: ClosedLoop, x: np.ndarray) -> np.ndarray:
    """The (6, 3) gains theta* held by a closed-loop state."""
    return loop.outputs(0.0, x)[OUT_THETA:OUT_THETA + 18].reshape(6, 3).copy()


def _short(x: float) -> str:
    """1e-08 as ``1e-8``, 2.5e-07 as ``2.5e-7`` (as the provenance has always written them)."""
    mantissa, exponent = f"{x:.12e}".split("e")
    return f"{mantissa.rstrip('0').rstrip('.')}e{int(exponent)}"


def _integrator_provenance(integrator: str, step_s: float, duration_s: float,
                           rtol: float = IDEAL_TOLERANCE[0],
                           atol: float = IDEAL_TOLERANCE[1]) -> str:
    if integrator == "rk4":
        return f"fixed-step RK4, step {step_s:g} s"
    if integrator == "ode45":
        return (f"adaptive Dormand-Prince 5(4) at MATLAB ode45 defaults: rtol 1e-3, atol 1e-6, "
                f"max-norm error, max step {duration_s * ODE45['max_step_fraction']:g} s")
    line = (f"adaptive Dormand-Prince 5(4), rtol {_short(rtol)}, atol {_short(atol)}, max step "
            "0.1 s")
    if (rtol, atol) == VEHICLE_TOLERANCE:
        line += (f" (the vehicle plant's default: every gain within "
                 f"{_short(VEHICLE_TOLERANCE_BOUND)} relative of a run at rtol 1e-11)")
    return line


RMS_WINDOW_S = 20.0
"""Final errors are RMS over the last 20 s of a run."""


def learn_gains(
    mission: Mission,
    hyperparameters: Hyperparameters,
    vehicle: VehicleProfile,
    duration_s: float | None = None,
    step_s: float = 0.01,
    progress: Callable[[float], None] | None = None,
    integrator: str = "dopri5",
    plant: LearningPlant | None = None,
    feasible: Px4FeasibleSet | None = None,
):
    """One learning run from zero gains; returns ``(run, gain_set)``.

    ``plant`` adds the vehicle's actuators and feedback lags (:mod:`.vehicle_plant`),
    ``feasible`` projects the gain estimate onto PX4's feasible set (:mod:`.px4_ready`);
    without either the run is the paper's ideal one, bit for bit.

    The gain set carries the provenance a gains file needs (mission, duration, step,
    hyperparameters and their reading, vehicle, controller options, software version).

    Raises:
        DivergedError: the run diverged or ended with non-finite gains.
    """
    from datetime import datetime

    from rcac_companion import __version__
    from rcac_companion.gains import GainSet

    duration = mission.duration_s if duration_s is None else duration_s
    loop = ClosedLoop(mission, hyperparameters, vehicle, plant=plant, feasible=feasible)
    run = require_ok(simulate(loop, duration, step_s, integrator=integrator, progress=progress))
    rms = run.rms_last(RMS_WINDOW_S)
    method = "CT-RCAC, one run from zero gains, ideal 12-dof model"
    if plant is not None:
        parts = ["the vehicle's rotors (lag, thrust curve, saturation) and drag"
                 if plant.actuators else "rigid body"]
        if plant.delays is not None:
            parts.append(f"feedback lags of the {plant.delays.source or 'given'} environment")
        method = f"CT-RCAC, one run from zero gains, 12-dof model with {' and '.join(parts)}"
    if feasible is not None:
        method += ("; gain estimate projected onto PX4's feasible set at every evaluation "
                   "(--px4-ready)")
    provenance = {
        "software": f"rcac-companion {__version__}",
        "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "method": method,
        "integrator": _integrator_provenance(integrator, run.step_s, duration, run.rtol,
                                             run.atol),
        "duration_s": duration,
        "randomness": "none: the learning run is deterministic",
        "mission": mission.as_dict(),
        "vehicle": vehicle.as_dict(),
        "hyperparameters": hyperparameters.as_dict(),
    }
    if plant is not None:
        provenance["learning_plant"] = plant.as_dict()
    if feasible is not None:
        provenance["px4_ready"] = _toml_safe(feasible.as_dict())
    final_errors = {f"rms_last_{RMS_WINDOW_S:g}s": rms}
    return run, GainSet(run.gains, provenance, final_errors)


def _toml_safe(value):
    """inf (an unbounded PX4 range) as the string "inf": gains files are TOML and JSON."""
    if isinstance(value, dict):
        return {k: _toml_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_toml_safe(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value
