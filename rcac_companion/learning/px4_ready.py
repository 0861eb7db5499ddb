"""PX4-feasible learning: the CT-RCAC gain estimate projected onto what PX4 can fly.

PX4 flies the learned law through the ``matched`` mapping
(:mod:`rcac_companion.transfer.px4_mapping`): per loop, with the law's coefficients
``a = k_p1 (1 + k_p2) + k_i`` (stiffness), ``b = k_p2`` (damping), ``c = k_i k_p1``
(integral), PX4's outer P ``K`` and inner PI ``(P, I)`` (physical units) are

    P = b,   K = larger root of P K^2 - a K + c = 0,   I = a - P K  (= c / K).

The feasible set F of one loop is, in those coordinates,

    K in [K_min, K_max],  P in [P_min, P_max],  I in [I_min, I_max]    PX4's ranges (x unit)
    I <= K (sqrt(1 + P) - 1)^2                                         a law exists for it
    K <= K_pm(P, I)                                                    roll, pitch only

the second line being the image of the law's gains under the mapping (for larger I no
``(k_p1, k_p2, k_i)`` has that PX4 equivalent), the third the attitude phase margin on the
vehicle with its motor lag (a table that
:func:`rcac_companion.transfer.loop_margins.attitude_gain_limits` builds, interpolated
bilinearly in log K and taken 3 % lower).
Bounds are taken 1e-6 inside PX4's (the margin limit too), so that the mapped values lie
inside in floating point, float32 included (PX4 stores float32).

The retraction :func:`project_loop` (an idempotent map onto F: a point of F is returned
unchanged, bit for bit, any other lands in F) moves in that order: P into its range keeping
the stiffness and integral coefficients a and c (only the damping changes, as the mapping's
compensated clamp does), then I into its range, K into its range and under the margin limit,
then I under the image bound (or, where that bound is below I_min, K up to hold I_min); what
still has no feasible completion at that P goes to the set's anchor (a point of F found when
the set is built). The result maps back to the law's gains through the inverse mapping, the
root of ``(1 + P) k_p1^2 - (P K + I) k_p1 + I K = 0`` nearest the unprojected k_p1.

PX4 shares x and y: the x and y estimates are averaged before the projection and both loops
fly the same projected gains (:func:`project_gains`).

The projection runs at every evaluation of the learning loop's right-hand side, so its
kernels are compiled without numba's reference counting (``_nrt=False``: they allocate
nothing and keep no array beyond the call): the counts that every array view and call took
were more than half of a projection's time (measured: 1.9-2.6 us down to 0.7-0.9 us per
evaluation, the same floats). A loop whose estimate already lies in F costs one
:func:`in_set` test, nothing more.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sim.aot import njit

PAIRS = ("xy", "z", "roll", "pitch", "yaw")
# one row per PX4 pair; K, P, I bounds with P and I in the law's physical units
R_K0, R_K1, R_P0, R_P1, R_I0, R_I1 = 0, 1, 2, 3, 4, 5
R_UNIT = 6        # physical unit of P and I (mass [kg] or torque per unit [N m])
R_TABLE = 7       # -1: no margin limit; else the index of its K_pm table
R_GP0, R_GP1 = 8, 9   # the table's PX4 rate-P grid, log-spaced from GP0 to GP1
R_GI1 = 10        # the table's PX4 rate-I grid, linear from 0 to GI1
R_AK, R_AP, R_AI = 11, 12, 13   # the anchor (K, P, I) (physical)
ROW_SIZE = 14
MARGIN_SAFETY = 0.97
"""The margin tables' interpolated limit is taken 3 % lower (with the tables' extra degree of
margin, the mapping's margin step then finds nothing to lower)."""
INSET = 1e-6      # bounds taken this far (relative) inside PX4's (and the margin limit)


@njit(cache=True, inline="always", _nrt=False)
def image_factor(p):
    """``(sqrt(1 + P) - 1)^2``: the largest I / K the law can stand for at damping P."""
    g = math.sqrt(1.0 + p) - 1.0
    return g * g


@njit(cache=True, _nrt=False)
def margin_limit(row, kmax, p, i):
    """K_pm(P, I) of a row's table of log K_pm (``kmax``; inf without one): bilinear in
    log K_pm over the grid (a continuous limit, so that the projected law stays continuous
    for the integrator), times
    MARGIN_SAFETY; physical P and I converted to PX4 units with the row's unit."""
    tab = int(row[R_TABLE])
    if tab < 0:
        return math.inf
    n_p, n_i = kmax.shape[1], kmax.shape[2]
    pp = p / row[R_UNIT]
    ii = i / row[R_UNIT]
    fp = (math.log(max(pp, 1e-300)) - math.log(row[R_GP0])) / (
        math.log(row[R_GP1]) - math.log(row[R_GP0])) * (n_p - 1)
    fi = ii / row[R_GI1] * (n_i - 1)
    fp = min(max(fp, 0.0), n_p - 1.0)
    fi = min(max(fi, 0.0), n_i - 1.0)
    j0 = min(int(math.floor(fp)), n_p - 2)
    k0 = min(int(math.floor(fi)), n_i - 2)
    u, v = fp - j0, fi - k0
    lk = ((1.0 - u) * (1.0 - v) * kmax[tab, j0, k0] + (1.0 - u) * v * kmax[tab, j0, k0 + 1]
          + u * (1.0 - v) * kmax[tab, j0 + 1, k0] + u * v * kmax[tab, j0 + 1, k0 + 1])
    return MARGIN_SAFETY * math.exp(lk)


@njit(cache=True, _nrt=False)
def feasible_px4(row, kmax, k, p, i):
    """Whether (K, P, I) (physical) lies in the row's feasible set."""
    if not (row[R_P0] <= p <= row[R_P1] and row[R_K0] <= k <= row[R_K1]
            and row[R_I0] <= i <= row[R_I1]):
        return False
    if i > k * image_factor(p) * (1.0 - INSET):
        return False
    return k <= margin_limit(row, kmax, p, i)


@njit(cache=True, _nrt=False)
def forward_px4(kp1, kp2, ki, p):
    """PX4's (K, I) for the law's gains at damping ``p`` (the matched mapping keeping the
    law's stiffness a and integral c, I = c / K as the mapping computes it; K = a / (2 P)
    where no real root exists, K = I = 0 for a law without stiffness)."""
    a = kp1 * (1.0 + kp2) + ki
    c = ki * kp1
    if not a > 0.0:
        return 0.0, 0.0
    disc = a * a - 4.0 * p * c
    k = (a + math.sqrt(disc)) / (2.0 * p) if disc >= 0.0 else a / (2.0 * p)
    return k, (c / k if k > 0.0 else a - p * k)


@njit(cache=True, _nrt=False)
def in_set(kp1, kp2, ki, row, kmax):
    """Whether one loop's law gains lie in its feasible set as the projection tests them
    (and leaves them unchanged): damping and stiffness positive, a real root of the mapping,
    and its (K, P, I) in F."""
    if not kp2 > 0.0:
        return False
    a = kp1 * (1.0 + kp2) + ki
    if not (a > 0.0 and a * a - 4.0 * kp2 * ki * kp1 >= 0.0):
        return False
    k, i = forward_px4(kp1, kp2, ki, kp2)
    return feasible_px4(row, kmax, k, kp2, i)


@njit(cache=True, _nrt=False)
def inverse_px4(k, p, i, near):
    """The law's (k_p1, k_p2, k_i) of PX4's (K, P, I) (physical), the root nearest ``near``;
    k_i = I K / k_p1, so that its sign is I's."""
    b = p * k + i
    disc = b * b - 4.0 * (1.0 + p) * i * k
    root = math.sqrt(max(disc, 0.0))
    x1 = (b + root) / (2.0 * (1.0 + p))
    # the small root from the product of the roots (I K / (1 + P)), not from b - root: that
    # difference cancels when I K << b^2 (a k_p1 of 1e-12 came back as 2.6e-12, the round
    # trip then outside the set)
    x2 = i * k / ((1.0 + p) * x1) if x1 != 0.0 else (b - root) / (2.0 * (1.0 + p))
    kp1 = x1 if abs(x1 - near) <= abs(x2 - near) else x2
    if kp1 == 0.0:
        kp1 = x1
    ki = i * k / kp1 if kp1 != 0.0 else b
    return kp1, p, ki


@njit(cache=True, _nrt=False)
def _damping_for(row, kmax, p, i, k):
    """The smallest damping P >= ``p`` on the margin table's grid (within the P range) whose
    margin limit allows K = ``k`` at integral ``i``; 0 where none does."""
    n_p = kmax.shape[1]
    lo, hi = math.log(row[R_GP0]), math.log(row[R_GP1])
    p_floor = row[R_P0] * (1.0 + INSET)
    j0 = 0
    if p > p_floor and hi > lo:
        # a grid point a whole grid step below p stays below it (clipped too): start one
        # below p's grid cell instead of taking the exp of every point up to it
        f = (math.log(p / row[R_UNIT]) - lo) / (hi - lo) * (n_p - 1)
        j0 = min(max(int(math.floor(f)) - 1, 0), n_p - 1)
    for j in range(j0, n_p):
        pj = math.exp(lo + (hi - lo) * j / (n_p - 1)) * row[R_UNIT]
        pj = min(max(pj, p_floor), row[R_P1] * (1.0 - INSET))
        if pj >= p and margin_limit(row, kmax, pj, i) >= k:
            return pj
    return 0.0


@njit(cache=True, _nrt=False)
def project_loop(kp1, kp2, ki, row, kmax):
    """The retraction of one loop's gains onto its feasible set (module docstring). It aims
    a further INSET inside the bounds that :func:`feasible_px4` checks, so that the round
    trip through the inverse mapping lands inside."""
    if in_set(kp1, kp2, ki, row, kmax):
        return kp1, kp2, ki
    lo, hi = 1.0 + INSET, 1.0 - INSET
    k0, k1 = row[R_K0] * lo, row[R_K1] * hi
    i0, i1 = row[R_I0] * lo, row[R_I1] * hi
    p = min(max(kp2, row[R_P0] * lo), row[R_P1] * hi)
    k, i = forward_px4(kp1, kp2, ki, p)
    i = min(max(i, i0), i1)
    g = image_factor(p) * (1.0 - 2.0 * INSET)
    for _ in range(2):  # a lower I can only allow a larger K_pm: a second pass settles it
        lim = margin_limit(row, kmax, p, i)
        if k > lim * hi:  # the margin: more damping first
            p_up = _damping_for(row, kmax, p, i, k / hi)
            if p_up > 0.0:
                p = p_up
                g = image_factor(p) * (1.0 - 2.0 * INSET)
                lim = margin_limit(row, kmax, p, i)
        k_up = min(k1, lim * hi)
        k = min(max(k, k0), k_up)
        if i > k * g:
            if k * g >= i0:
                i = k * g
            else:  # the image bound is below I_min: K up to hold I_min
                k = i0 / g
                i = i0
    if not feasible_px4(row, kmax, k, p, i):
        k, p, i = row[R_AK], row[R_AP], row[R_AI]
    return inverse_px4(k, p, i, kp1)


@njit(cache=True, _nrt=False)
def _inverse3(a, out):
    """``out`` = the inverse of the symmetric 3x3 ``a`` (cofactors)."""
    c00 = a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1]
    c01 = a[1, 2] * a[2, 0] - a[1, 0] * a[2, 2]
    c02 = a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]
    det = a[0, 0] * c00 + a[0, 1] * c01 + a[0, 2] * c02
    out[0, 0] = c00 / det
    out[0, 1] = (a[0, 2] * a[2, 1] - a[0, 1] * a[2, 2]) / det
    out[0, 2] = (a[0, 1] * a[1, 2] - a[0, 2] * a[1, 1]) / det
    out[1, 0] = c01 / det
    out[1, 1] = (a[0, 0] * a[2, 2] - a[0, 2] * a[2, 0]) / det
    out[1, 2] = (a[0, 2] * a[1, 0] - a[0, 0] * a[1, 2]) / det
    out[2, 0] = c02 / det
    out[2, 1] = (a[0, 1] * a[2, 0] - a[0, 0] * a[2, 1]) / det
    out[2, 2] = (a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]) / det


@njit(cache=True, _nrt=False)
def _violation(th, row, kmax):
    """The largest violation of the constraints on (K, I) at damping th[1], relative, which,
    and the value of that constraint (as :func:`_constraint` computes it, bit for bit):
    which is 0 none, 1 K too large, 2 K too small, 3 I too small, 4 I too large (range or
    image); the target is a further 2 INSET inside."""
    p = th[1]
    k, i = forward_px4(th[0], p, th[2], p)
    worst, which, h = 0.0, 0, 0.0
    k_up = row[R_K1]
    c = k - k_up * (1.0 - 2.0 * INSET)
    v = c / max(k_up, 1e-12)
    if v > worst:
        worst, which, h = v, 1, c
    if row[R_K0] > 0.0:
        c = row[R_K0] * (1.0 + 2.0 * INSET) - k
        v = c / row[R_K0]
        if v > worst:
            worst, which, h = v, 2, c
    if row[R_I0] > 0.0:
        c = row[R_I0] * (1.0 + 2.0 * INSET) - i
        v = c / row[R_I0]
        if v > worst:
            worst, which, h = v, 3, c
    i_up = min(row[R_I1], k * image_factor(p)) * (1.0 - 3.0 * INSET)
    c = i - i_up
    v = c / max(abs(i_up), 1e-12)
    if v > worst:
        worst, which, h = v, 4, c
    return worst, which, h


@njit(cache=True, _nrt=False)
def _constraint(th, row, kmax, which):
    """The value of constraint ``which`` (see :func:`_violation`) at th, <= 0 when met."""
    p = th[1]
    k, i = forward_px4(th[0], p, th[2], p)
    if which == 1:
        return k - row[R_K1] * (1.0 - 2.0 * INSET)
    if which == 2:
        return row[R_K0] * (1.0 + 2.0 * INSET) - k
    if which == 3:
        return row[R_I0] * (1.0 + 2.0 * INSET) - i
    return i - min(row[R_I1], k * image_factor(p)) * (1.0 - 3.0 * INSET)


@njit(cache=True, _nrt=False)
def project_metric(th, metric, row, kmax, work):
    """Project one loop's gains ``th`` (3, in place) onto its feasible set in the metric of
    the retrospective cost: ``min (theta - theta*)' A (theta - theta*)`` over F, with
    ``metric`` = A (3x3). The damping bound is a hyperplane (exact step); the bounds on K and
    I are met by up to four linearized steps (gradient by differences) in the metric
    restricted to that hyperplane when it is active; :func:`project_loop` then settles what
    is left, so the result lies in F, and a point of F is returned unchanged."""
    if not in_set(th[0], th[1], th[2], row, kmax):
        _project_outside(th, metric, row, kmax, work)


@njit(cache=True, _nrt=False)
def _project_outside(th, metric, row, kmax, work):
    """:func:`project_metric` of gains known to lie outside F."""
    kp2 = th[1]
    w = work[0:3, 0:3]
    _inverse3(metric, w)
    p_lo, p_hi = row[R_P0] * (1.0 + 2.0 * INSET), row[R_P1] * (1.0 - 2.0 * INSET)
    fixed = kp2 < p_lo or kp2 > p_hi
    if fixed:  # exact A-projection onto the hyperplane k_p2 = bound
        bound = p_lo if kp2 < p_lo else p_hi
        step = (bound - kp2) / w[1, 1]
        for j in range(3):
            th[j] += w[j, 1] * step
        th[1] = bound
        # the metric within the hyperplane: W = A^-1 - A^-1 e2 e2' A^-1 / (A^-1)_22
        w11 = w[1, 1]
        for r in range(3):
            for c in range(3):
                work[3 + r, c] = w[r, c] - w[r, 1] * w[1, c] / w11
        for r in range(3):
            for c in range(3):
                w[r, c] = work[3 + r, c]
    grad = work[6, 0:3]
    for _ in range(4):
        worst, which, h = _violation(th, row, kmax)
        if which == 0:
            break
        for j in range(3):
            if fixed and j == 1:
                grad[j] = 0.0
                continue
            d = 1e-7 * max(abs(th[j]), 1e-3)
            keep = th[j]
            th[j] = keep + d
            grad[j] = (_constraint(th, row, kmax, which) - h) / d
            th[j] = keep
        wg0 = w[0, 0] * grad[0] + w[0, 1] * grad[1] + w[0, 2] * grad[2]
        wg1 = w[1, 0] * grad[0] + w[1, 1] * grad[1] + w[1, 2] * grad[2]
        wg2 = w[2, 0] * grad[0] + w[2, 1] * grad[1] + w[2, 2] * grad[2]
        gwg = grad[0] * wg0 + grad[1] * wg1 + grad[2] * wg2
        if not gwg > 0.0:
            break
        scale = h / gwg
        th[0] -= wg0 * scale
        th[2] -= wg2 * scale
        if not fixed:
            th[1] = min(max(th[1] - wg1 * scale, p_lo), p_hi)
    a, b, c = project_loop(th[0], th[1], th[2], row, kmax)
    th[0], th[1], th[2] = a, b, c


@njit(cache=True, _nrt=False)
def _metric(x, off, nf, r_theta, out):
    """A = R_theta + int Phi_f' R_z Phi_f of the CT-RCAC block at ``off`` (3 gains)."""
    ao = off + 4 * nf  # layout of rcac.py: filter states of Phi (3 nf) and u (nf)
    for r in range(3):
        for c in range(r + 1):
            v = x[ao + r * (r + 1) // 2 + c]
            out[r, c] = v
            out[c, r] = v
        out[r, r] += r_theta[r]


@njit(cache=True, _nrt=False)
def project_gains(theta, off, rows, kmax, x, offs, nf, r_theta, work):
    """Project the 18 gains ``theta[off:off + 18]`` (LOOPS order) in place, each in the metric
    of its retrospective cost (``x``, ``offs``, ``nf``, ``r_theta``: the CT-RCAC state;
    ``offs`` empty: the identity metric). x and y share PX4's gains: their common
    unconstrained minimizer ``(A_x + A_y)^-1 (A_x theta_x + A_y theta_y)`` is projected in
    the metric ``A_x + A_y`` and both loops fly the result."""
    ax = work[7:10, 0:3]
    ay = work[10:13, 0:3]
    th = work[13, 0:3]
    have = offs.size > 0
    if have:
        _metric(x, offs[0], nf[0], r_theta[0], ax)
        _metric(x, offs[1], nf[1], r_theta[1], ay)
    else:
        for r in range(3):
            for c in range(3):
                ax[r, c] = 1.0 if r == c else 0.0
                ay[r, c] = ax[r, c]
    for r in range(3):
        s = 0.0
        for c in range(3):
            s += ax[r, c] * theta[off + c] + ay[r, c] * theta[off + 3 + c]
        work[14, r] = s
    for r in range(3):
        for c in range(3):
            ax[r, c] += ay[r, c]
    inv = work[15:18, 0:3]
    _inverse3(ax, inv)
    for r in range(3):
        th[r] = inv[r, 0] * work[14, 0] + inv[r, 1] * work[14, 1] + inv[r, 2] * work[14, 2]
    project_metric(th, ax, rows[0], kmax, work)
    for j in range(2):
        for c in range(3):
            theta[off + 3 * j + c] = th[c]
    for r in range(1, 5):
        o = off + 3 * (r + 1)
        if in_set(theta[o], theta[o + 1], theta[o + 2], rows[r], kmax):
            continue  # in F already: nothing to do (not even its metric)
        if have:
            _metric(x, offs[r + 1], nf[r + 1], r_theta[r + 1], ax)
        else:
            for a in range(3):
                for c in range(3):
                    ax[a, c] = 1.0 if a == c else 0.0
        for c in range(3):
            th[c] = theta[o + c]
        _project_outside(th, ax, rows[r], kmax, work)
        for c in range(3):
            theta[o + c] = th[c]


WORK_ROWS = 18
"""Rows of the (WORK_ROWS, 3) scratch :func:`project_gains` takes."""


@dataclass(frozen=True)
class Px4FeasibleSet:
    """The PX4-feasible set of the 18 gains for one vehicle, as the compiled loop takes it.

    Attributes:
        rows: (5, ROW_SIZE) bounds per PX4 pair (module docstring), in PAIRS order.
        kmax: (tables, n_P, n_I) natural logs of the attitude-P limits of the phase margin
            [ln(1/s)].
        vehicle: the profile's name; min_phase_margin_deg: the margin the tables hold.
        environments: the environments whose margin the tables hold (the smallest limit).
        notes: how the set was built, for the gains file.
    """

    rows: np.ndarray
    kmax: np.ndarray
    vehicle: str
    min_phase_margin_deg: float
    environments: tuple[str, ...] = ()
    notes: tuple[str, ...] = field(default=())

    def project(self, gains) -> np.ndarray:
        """The (6, 3) gains projected (a copy) in the identity metric: what
        :func:`project_gains` does in the loop, where the metric is each loop's cost's."""
        theta = np.ascontiguousarray(gains, dtype=np.float64).reshape(18).copy()
        project_gains(theta, 0, self.rows, self.kmax, np.zeros(0), np.zeros(0, np.int64),
                      np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((WORK_ROWS, 3)))
        return theta.reshape(6, 3)

    def contains(self, gains) -> bool:
        """Whether the gains lie in the set: x = y and each pair's PX4 equivalent in F."""
        g = np.asarray(gains, dtype=np.float64).reshape(6, 3)
        if not np.array_equal(g[0], g[1]):
            return False
        for r, row in enumerate(g[1:]):
            kp1, kp2, ki = (float(v) for v in row)
            if not kp2 > 0.0:
                return False
            k, i = forward_px4(kp1, kp2, ki, kp2)
            if not feasible_px4(self.rows[r], self.kmax, k, kp2, i):
                return False
        return True

    def as_dict(self) -> dict:
        return {"vehicle": self.vehicle, "min_phase_margin_deg": self.min_phase_margin_deg,
                "environments": list(self.environments),
                "bounds": {pair: {"K": [float(row[R_K0]), float(row[R_K1])],
                                  "P": [float(row[R_P0]), float(row[R_P1])],
                                  "I": [float(row[R_I0]), float(row[R_I1])],
                                  "unit": float(row[R_UNIT]),
                                  "margin_limited": bool(row[R_TABLE] >= 0)}
                           for pair, row in zip(PAIRS, self.rows)},
                "notes": list(self.notes)}
