"""Continuous-time retrospective cost adaptive control (CT-RCAC).

For one loop with performance variable ``z = y - r`` (``l_y = 1``), regressor ``Phi(t)``
(``1 x n``) and control ``u = Phi theta``:

    Phi_f = G_f(s)[Phi],   u_f = G_f(s)[u]           (same strictly proper filter per entry)
    zhat  = z + Phi_f theta - u_f
    J(t, theta) = int_0^t zhat' R_z zhat dtau + theta' R_theta theta

whose exact minimizer, for every t, is

    A(t)     = R_theta + int_0^t Phi_f' R_z Phi_f dtau
    beta(t)  = int_0^t Phi_f' R_z (z - u_f) dtau
    theta*(t) = -A(t)^-1 beta(t)

The paper (arXiv 2410.03815, Proposition 1) writes ``theta* = P b`` with
``b' = 2 Phi_f' R_z (z - u_f)``; that drops a factor ``-1/2``. This module implements the
minimizer of the stated cost, and the tests check it against a direct least-squares solve.

Instead of the stiff Riccati equation ``P' = -P Phi_f' R_z Phi_f P`` the state holds the
integrals (``A - R_theta``, ``beta`` and ``c = int (z - u_f)' R_z (z - u_f)``); they grow
linearly and are not stiff, and ``theta*`` costs one n x n Cholesky solve per evaluation.
``P = A^-1`` and ``J`` are derived from the same state on demand.

State block of one loop with n gains and a filter of order ``nf`` (floats from an offset):

    [0 : n nf]                  filter states of Phi's n entries, nf each
    [n nf : (n+1) nf]           filter states of u
    next n (n+1) / 2            int Phi_f' R_z Phi_f, lower triangle packed row by row
    next n                      beta
    next 1                      c

The numba kernels ``rcac_gains`` and ``rcac_derivative`` are what the fast closed loops call;
the class :class:`CTRCAC` wraps them for use and inspection from Python.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.aot import njit


class NotStrictlyProperError(ValueError):
    """The filter G_f(s) is not strictly proper (its numerator degree is not below its
    denominator's)."""


@dataclass(frozen=True)
class FilterRealization:
    """State-space realization ``xf' = a xf + b v``, ``vf = c xf`` of a strictly proper G_f(s).

    Attributes:
        num, den: the transfer function's coefficients, highest power of s first.
        a: (nf, nf) state matrix [1/s]; b: (nf,) input vector; c: (nf,) output vector.
    """

    num: tuple[float, ...]
    den: tuple[float, ...]
    a: np.ndarray
    b: np.ndarray
    c: np.ndarray

    @property
    def order(self) -> int:
        """Number of filter states."""
        return self.a.shape[0]


def realize_filter(num, den) -> FilterRealization:
    """Realize the strictly proper, asymptotically stable filter ``num(s) / den(s)``.

    Args:
        num, den: polynomial coefficients in s, highest power first (as scipy.signal).

    Raises:
        NotStrictlyProperError: the numerator's degree is not below the denominator's.
        ValueError: empty, non-finite or all-zero coefficients, or an unstable pole.
    """
    num_a = np.atleast_1d(np.asarray(num, dtype=float))
    den_a = np.atleast_1d(np.asarray(den, dtype=float))
    for label, arr in (("numerator", num_a), ("denominator", den_a)):
        if arr.ndim != 1 or arr.size == 0 or not np.all(np.isfinite(arr)) or not np.any(arr):
            raise ValueError(f"G_f {label} must be finite, non-empty, not all zero: {arr.tolist()}")
    num_a = np.trim_zeros(num_a, "f")
    den_a = np.trim_zeros(den_a, "f")
    if num_a.size >= den_a.size:
        raise NotStrictlyProperError(
            f"G_f(s) = {num_a.tolist()} / {den_a.tolist()} is not strictly proper: "
            f"numerator degree {num_a.size - 1} >= denominator degree {den_a.size - 1}"
        )
    poles = np.roots(den_a)
    if np.any(poles.real >= 0.0):
        raise ValueError(
            f"G_f(s) denominator {den_a.tolist()} has poles {np.round(poles, 6).tolist()}; "
            "all poles must have negative real part"
        )
    a, b, c = controllable_canonical(num_a, den_a)
    return FilterRealization(num=tuple(num_a.tolist()), den=tuple(den_a.tolist()), a=a, b=b, c=c)


def controllable_canonical(num: np.ndarray, den: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, b, c) of the strictly proper ``num(s) / den(s)`` in controllable canonical form,
    the realization ``scipy.signal.tf2ss`` gives (same arithmetic, so the same floats):
    A's first row is -den[1:] / den[0] over a shifted identity, b = e_1, c = num / den[0]
    right-aligned to the n = deg(den) states. Written out because importing scipy.signal
    costs a ``learn`` process most of its start-up (0.6-1.0 s); ``tests/test_rcac.py``
    checks it against scipy's."""
    n = den.size - 1
    den_n = den / den[0]
    c = np.zeros(n)
    c[n - num.size:] = num / den[0]
    a = np.zeros((n, n))
    a[0, :] = -den_n[1:]
    a[1:, :-1] = np.eye(n - 1)
    b = np.zeros(n)
    b[0] = 1.0
    return a, b, c


@njit(cache=True)
def block_size(n_gains: int, filter_order: int) -> int:
    """Number of state floats of one CT-RCAC loop (layout in the module docstring)."""
    return (n_gains + 1) * filter_order + n_gains * (n_gains + 1) // 2 + n_gains + 1


@njit(cache=True, inline="always")
def _info_offset(off, n, nf):
    return off + (n + 1) * nf


@njit(cache=True)
def rcac_gains(x, off, n, nf, r_theta, theta, theta_off, work) -> None:
    """theta* = -(R_theta + int Phi_f' R_z Phi_f)^-1 beta, written to ``theta[theta_off:]``.

    Args:
        x: state vector with the loop's block at ``off``.
        n, nf: number of gains and filter order.
        r_theta: (n,) diagonal of R_theta.
        work: scratch of at least n * n floats (the Cholesky factor).
    """
    ao = _info_offset(off, n, nf)
    bo = ao + n * (n + 1) // 2
    # Cholesky A = L L' on the packed lower triangle.
    for i in range(n):
        for j in range(i + 1):
            s = x[ao + i * (i + 1) // 2 + j]
            if i == j:
                s += r_theta[i]
            for k in range(j):
                s -= work[i * n + k] * work[j * n + k]
            if i == j:
                work[i * n + i] = math.sqrt(s)
            else:
                work[i * n + j] = s / work[j * n + j]
    # L y = -beta, then L' theta = y.
    for i in range(n):
        s = -x[bo + i]
        for k in range(i):
            s -= work[i * n + k] * theta[theta_off + k]
        theta[theta_off + i] = s / work[i * n + i]
    for i in range(n - 1, -1, -1):
        s = theta[theta_off + i]
        for k in range(i + 1, n):
            s -= work[k * n + i] * theta[theta_off + k]
        theta[theta_off + i] = s / work[i * n + i]


@njit(cache=True)
def rcac_derivative(x, off, n, nf, fa, fb, fc, r_z, z, phi, phi_off, u, dx, filt, filt_off):
    """Write the time derivative of one loop's block at ``x[off:]`` to ``dx[off:]``.

    Args:
        fa, fb, fc: the filter realization (nf x nf, nf, nf).
        r_z: the weight R_z (> 0).
        z: performance variable y - r.
        phi: array holding the n regressor entries at ``phi_off``.
        u: control applied, Phi theta.
        filt: output array; receives Phi_f (n floats) then u_f at ``filt_off``.
    """
    for j in range(n + 1):
        base = off + j * nf
        v = phi[phi_off + j] if j < n else u
        out = 0.0
        for a in range(nf):
            s = fb[a] * v
            for b in range(nf):
                s += fa[a, b] * x[base + b]
            dx[base + a] = s
            out += fc[a] * x[base + a]
        filt[filt_off + j] = out
    err = z - filt[filt_off + n]
    ao = _info_offset(off, n, nf)
    bo = ao + n * (n + 1) // 2
    for i in range(n):
        wi = r_z * filt[filt_off + i]
        for j in range(i + 1):
            dx[ao + i * (i + 1) // 2 + j] = wi * filt[filt_off + j]
        dx[bo + i] = wi * err
    dx[bo + n] = r_z * err * err


class CTRCAC:
    """One CT-RCAC loop: n gains, a strictly proper G_f(s), scalar R_z, diagonal R_theta.

    The object holds no time-varying data; it interprets a state block (a numpy vector of
    :attr:`state_size` floats) that the caller integrates with :meth:`derivative`.

    Args:
        n_gains: number of gains n (>= 1).
        gf_num, gf_den: G_f(s) coefficients, highest power of s first.
        r_z: performance weight R_z (> 0).
        r_theta: R_theta, a scalar (times identity) or n diagonal entries (all > 0).

    Example:
        >>> loop = CTRCAC(2, [1.0], [1.0, 2.0], r_z=1.0, r_theta=10.0)
        >>> x = loop.initial_state()
        >>> loop.gains(x).tolist()
        [0.0, 0.0]
    """

    def __init__(self, n_gains: int, gf_num, gf_den, r_z: float, r_theta) -> None:
        if int(n_gains) != n_gains or n_gains < 1:
            raise ValueError(f"n_gains must be a positive integer, got {n_gains!r}")
        self.n_gains = int(n_gains)
        self.filter = realize_filter(gf_num, gf_den)
        if not (np.isfinite(r_z) and r_z > 0.0):
            raise ValueError(f"R_z must be positive and finite, got {r_z!r}")
        self.r_z = float(r_z)
        rt = np.broadcast_to(np.asarray(r_theta, dtype=float), (self.n_gains,)).copy()
        if not (np.all(np.isfinite(rt)) and np.all(rt > 0.0)):
            raise ValueError(f"R_theta must be positive and finite, got {rt.tolist()}")
        self.r_theta = rt
        self._work = np.zeros(self.n_gains * self.n_gains)
        self._filt = np.zeros(self.n_gains + 1)

    @property
    def state_size(self) -> int:
        """Floats in this loop's state block."""
        return block_size.py_func(self.n_gains, self.filter.order)

    def initial_state(self) -> np.ndarray:
        """The state at t = 0: filters at rest, no data, so theta* = 0."""
        return np.zeros(self.state_size)

    def derivative(self, state: np.ndarray, z: float, phi, u: float) -> np.ndarray:
        """d(state)/dt for performance ``z``, regressor ``phi`` (n,) and applied control ``u``."""
        dx = np.empty(self.state_size)
        phi = np.ascontiguousarray(phi, dtype=np.float64)
        rcac_derivative(
            state, 0, self.n_gains, self.filter.order, self.filter.a, self.filter.b,
            self.filter.c, self.r_z, float(z), phi, 0, float(u), dx, self._filt, 0,
        )
        return dx

    def gains(self, state: np.ndarray) -> np.ndarray:
        """theta*(t) = -A(t)^-1 beta(t), the minimizer of J(t, .)."""
        theta = np.empty(self.n_gains)
        rcac_gains(state, 0, self.n_gains, self.filter.order, self.r_theta, theta, 0, self._work)
        return theta

    def _split(self, state: np.ndarray):
        n, nf = self.n_gains, self.filter.order
        ao = (n + 1) * nf
        bo = ao + n * (n + 1) // 2
        info = np.zeros((n, n))
        info[np.tril_indices(n)] = state[ao:bo]
        info = info + np.tril(info, -1).T
        return info, state[bo:bo + n].copy(), float(state[bo + n])

    def information(self, state: np.ndarray) -> np.ndarray:
        """A(t) = R_theta + int Phi_f' R_z Phi_f (n x n, symmetric positive definite)."""
        info, _, _ = self._split(state)
        return info + np.diag(self.r_theta)

    def covariance(self, state: np.ndarray) -> np.ndarray:
        """P(t) = A(t)^-1; P(0) = R_theta^-1."""
        return np.linalg.inv(self.information(state))

    def cost(self, state: np.ndarray, theta=None) -> float:
        """J(t, theta) = int zhat' R_z zhat + theta' R_theta theta; at theta* when omitted."""
        _, beta, c = self._split(state)
        th = self.gains(state) if theta is None else np.asarray(theta, dtype=float)
        return float(c + 2.0 * th @ beta + th @ self.information(state) @ th)

    def filtered(self, state: np.ndarray) -> tuple[np.ndarray, float]:
        """(Phi_f, u_f) at this state."""
        nf = self.filter.order
        xs = state[: (self.n_gains + 1) * nf].reshape(self.n_gains + 1, nf)
        out = xs @ self.filter.c
        return out[: self.n_gains].copy(), float(out[self.n_gains])
