"""Wind: a mean plus gusts as a first-order Gauss-Markov process per NED axis, seeded."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class WindProfile:
    """Attributes:
        mean_ned_m_s: steady wind, world NED [m/s].
        gust_std_m_s: standard deviation of the gusts per axis [m/s] (0: none).
        gust_time_constant_s: correlation time of the gusts [s].
    """

    mean_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_m_s: float = 0.0
    gust_time_constant_s: float = 2.0

    def __post_init__(self) -> None:
        if self.gust_std_m_s < 0.0 or not self.gust_time_constant_s > 0.0:
            raise ValueError("wind: gust_std_m_s >= 0 and gust_time_constant_s > 0 required")

    @property
    def calm(self) -> bool:
        return self.gust_std_m_s == 0.0 and not any(self.mean_ned_m_s)


def wind_series(profile: WindProfile, n: int, dt_s: float, rng: np.random.Generator) -> np.ndarray:
    """Wind at ``n`` instants ``dt_s`` apart, shape (n, 3), world NED [m/s].

    Gusts: ``g[k+1] = a g[k] + sigma sqrt(1 - a^2) e[k]`` with ``a = exp(-dt / tau)``,
    started in its stationary distribution, so every sample has standard deviation sigma.
    """
    import scipy.signal  # here: the install compiles the kernels that import this without scipy

    out = np.tile(np.asarray(profile.mean_ned_m_s, dtype=float), (n, 1))
    if profile.gust_std_m_s > 0.0:
        a = math.exp(-dt_s / profile.gust_time_constant_s)
        e = rng.standard_normal((n, 3))
        sigma = profile.gust_std_m_s
        zi = (a * sigma * rng.standard_normal(3))[None, :]  # a stationary sample before the first
        gusts, _ = scipy.signal.lfilter([sigma * math.sqrt(1 - a * a)], [1.0, -a], e, axis=0,
                                        zi=zi)
        out += gusts
    return out


class WindStream:
    """The wind of :func:`wind_series` drawn block by block for a flight of unknown length:
    the gust filter's state carries over, so consecutive blocks form one stationary series.
    A calm profile draws nothing from the generator."""

    def __init__(self, profile: WindProfile, dt_s: float, rng: np.random.Generator) -> None:
        self.profile, self.rng = profile, rng
        self.mean = np.asarray(profile.mean_ned_m_s, dtype=float)
        self.a = math.exp(-dt_s / profile.gust_time_constant_s)
        sigma = profile.gust_std_m_s
        self.zi = (self.a * sigma * rng.standard_normal(3))[None, :] if sigma > 0.0 else None

    def next(self, n: int) -> np.ndarray:
        """The next ``n`` samples, shape (n, 3), world NED [m/s]."""
        import scipy.signal

        out = np.tile(self.mean, (n, 1))
        if self.zi is not None:
            sigma = self.profile.gust_std_m_s
            e = self.rng.standard_normal((n, 3))
            gusts, self.zi = scipy.signal.lfilter([sigma * math.sqrt(1 - self.a * self.a)],
                                                  [1.0, -self.a], e, axis=0, zi=self.zi)
            out += gusts
        return out
