"""The swing monitor of in-flight learning (rcac_companion/flight/swing_monitor.py): its
band-pass against scipy's, its amplitude against a sine's, and when and how far it backs the
horizontal gains off."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import sosfilt, sosfreqz

from rcac_companion.errors import RcacError
from rcac_companion.flight.swing_monitor import SwingLimits, SwingMonitor, band_pass_sos

RATE = 50.0
DT = 1.0 / RATE


def run(monitor: SwingMonitor, north, east=None, armed=True, t0=0.0):
    east = np.zeros_like(north) if east is None else east
    said = []
    for k, (n, e) in enumerate(zip(north, east)):
        said += monitor.update(t0 + k * DT, DT, (n, e), armed)
    return said


def test_the_biquads_are_scipys_band_pass_sample_by_sample():
    rng = np.random.default_rng(3)
    x = rng.normal(size=500)
    m = SwingMonitor(RATE, SwingLimits(amplitude_m=0.0))
    got = [m._filter(0, v) for v in x]
    assert np.allclose(got, sosfilt(m.sos, x), rtol=0, atol=1e-12)


def test_the_band_passes_the_swing_and_not_the_helix_lag():
    sos = band_pass_sos(RATE, (0.2, 1.5))
    w, h = sosfreqz(sos, worN=[0.016, 0.4, 1.0], fs=RATE)
    gain = np.abs(h)
    assert gain[1] > 0.9 and gain[2] > 0.7  # the 0.4-Hz swing of docs/flight.md, and faster
    assert gain[0] < 0.1  # the helix's 0.1 rad/s (0.016 Hz) lag error
    with pytest.raises(RcacError, match="needs a setpoint rate above 3 Hz"):
        band_pass_sos(2.0, (0.2, 1.5))


def test_amplitude_of_a_sine_in_the_band_is_its_amplitude():
    t = np.arange(0.0, 30.0, DT)
    m = SwingMonitor(RATE, SwingLimits(amplitude_m=0.0))
    run(m, 0.3 * np.sin(2 * math.pi * 0.5 * t))
    assert m.amplitude[0] == pytest.approx(0.3, rel=0.08) and m.amplitude[1] == 0.0


def every_nth_tick(x, step: int, dt_per_tick: float) -> tuple[SwingMonitor, int]:
    """The monitor fed every ``step``-th sample of ``x`` (north), each tick saying
    ``dt_per_tick`` [s] since the last: the monitor and the half cycles it counted."""
    m = SwingMonitor(RATE, SwingLimits(amplitude_m=0.0))
    count, last = 0, None
    for k in range(0, len(x), step):
        m.update(k * DT, dt_per_tick, (x[k], 0.0), True)
        if m.half_cycles[0] and m.half_cycles[0][-1] is not last:
            count, last = count + 1, m.half_cycles[0][-1]
    return m, count


@pytest.mark.parametrize("every", [2, 3])
def test_missed_ticks_are_filled_in_so_a_loaded_loop_reads_the_swing_it_has(every):
    """A 1.2-Hz swing of 0.3 m with only every 2nd or 3rd tick sent (a loaded companion):
    the missed samples filled in on the line between ticks, the monitor reads what it reads
    at full rate (the band-pass's gain there times 0.3 m), half cycle for half cycle. Run one
    sample a tick, as if no tick were missed, it sees 2.4 or 3.6 Hz, past the band."""
    t = np.arange(0.0, 20.0, DT)
    x = 0.3 * np.sin(2 * math.pi * 1.2 * t)
    _, h = sosfreqz(band_pass_sos(RATE, SwingLimits().band_hz), worN=[1.2], fs=RATE)
    full, n_full = every_nth_tick(x, 1, DT)
    late, n_late = every_nth_tick(x, every, every * DT)
    squeezed, _ = every_nth_tick(x, every, DT)
    assert full.amplitude[0] == pytest.approx(0.3 * abs(h[0]), rel=0.03)
    assert late.amplitude[0] == pytest.approx(full.amplitude[0], rel=0.05)
    assert n_late == pytest.approx(n_full, abs=1) and n_full == pytest.approx(2 * 1.2 * 20, abs=2)
    assert squeezed.amplitude[0] < 0.8 * full.amplitude[0]  # what the fill is for


def test_a_lasting_swing_backs_its_axis_off_in_steps_to_the_floor_slewing():
    lim = SwingLimits(amplitude_m=0.15, step=0.85, floor=0.6, hold_s=4.0, rate_per_s=0.05)
    m = SwingMonitor(RATE, lim)
    t = np.arange(0.0, 60.0, DT)
    said = run(m, 0.5 * np.sin(2 * math.pi * 0.4 * t))  # east calm
    targets = [b[3] for b in m.backoffs]
    assert [b[1] for b in m.backoffs] == ["x"] * len(targets)
    assert targets == pytest.approx([0.85, 0.7225, 0.614125, 0.6])  # x0.85 each, floored
    gaps = np.diff([b[0] for b in m.backoffs])
    assert np.all(gaps >= 4.0 - 1e-9)
    assert m.factor[0] == pytest.approx(0.6) and m.factor[1] == 1.0
    assert len(said) == 4 and said[0].startswith("swing ") and "on x" in said[0]
    summary = m.summary()
    assert summary["factor"] == {"x": pytest.approx(0.6), "y": 1.0}
    assert [b["target"] for b in summary["backoffs"]] == pytest.approx(targets)
    # the applied factor never moved faster than its slew rate
    m2 = SwingMonitor(RATE, lim)
    prev = 1.0
    for k, v in enumerate(0.5 * np.sin(2 * math.pi * 0.4 * t)):
        m2.update(k * DT, DT, (v, 0.0), True)
        assert abs(m2.factor[0] - prev) <= 0.05 * DT + 1e-12
        prev = m2.factor[0]


def test_no_backoff_unarmed_below_the_amplitude_or_out_of_band():
    t = np.arange(0.0, 40.0, DT)
    swing = 0.5 * np.sin(2 * math.pi * 0.4 * t)
    m = SwingMonitor(RATE, SwingLimits(amplitude_m=0.15))
    assert run(m, swing, armed=False) == [] and m.factor[0] == 1.0 and m.peak[0] == 0.0
    m = SwingMonitor(RATE, SwingLimits(amplitude_m=0.15))
    assert run(m, 0.1 * np.sin(2 * math.pi * 0.4 * t)) == []  # 0.1 m: under 0.15
    assert 0.08 < m.peak[0] < 0.12
    m = SwingMonitor(RATE, SwingLimits(amplitude_m=0.15))
    lag = 0.5 * np.sin(0.1 * t)  # the helix's own error, 0.5 m of it: not a swing
    assert run(m, lag) == [] and m.factor[0] == 1.0
    m = SwingMonitor(RATE, SwingLimits(amplitude_m=0.15))
    decaying = 0.8 * np.exp(-t / 3.0) * np.sin(2 * math.pi * 0.4 * t)  # 0.66 a half cycle
    run(m, decaying[:150], armed=False)  # the transfer: 3 s, not armed
    assert run(m, decaying[150:], armed=True, t0=3.0) == []  # dying out
    assert m.peak[0] > 0.15  # though it peaked above the amplitude in the mission
    m = SwingMonitor(RATE, SwingLimits(amplitude_m=0.0))  # 0: never
    assert run(m, swing) == [] and m.factor[0] == 1.0


@pytest.mark.parametrize("kw, said", [
    ({"amplitude_m": -1.0}, "must be >= 0"),
    ({"amplitude_m": math.nan}, "must be >= 0"),
    ({"band_hz": (1.0, 0.5)}, "is not a band"),
    ({"step": 1.0}, "not in (0, 1)"),
    ({"floor": 0.0}, "not in (0, 1]"),
    ({"undamped_ratio": 0.0}, "must be > 0"),
    ({"hold_s": -1.0}, "must be positive"),
    ({"rate_per_s": 0.0}, "must be positive"),
])
def test_limits_refuse_nonsense(kw, said):
    with pytest.raises(RcacError) as err:
        SwingLimits(**kw)
    assert said in str(err.value)


def with_noise(signal, seed=1, sigma_m=0.002):
    return signal + np.random.default_rng(seed).normal(0.0, sigma_m, signal.shape)


@pytest.mark.parametrize("name", ["step", "decay", "damped 0.3", "damped 0.5"])
def test_a_step_a_decay_or_a_damped_transient_after_a_quiet_spell_is_not_a_swing(name):
    """2 mm of position noise for 10 s, then an estimator's reset (a 0.3-m step), a 0.4-m
    exponential decay, or a 0.4-Hz oscillation of 0.5 m with damping ratio 0.3 or 0.5: the
    noise's half cycles (1 mm) pass the ratio test, the transient's first peak passes the
    amplitude, and neither is a swing (the review of this module fed these four)."""
    t = np.arange(0.0, 30.0, DT)
    after = np.clip(t - 10.0, 0.0, None)
    on = t >= 10.0
    wn = 2 * math.pi * 0.4
    if name == "step":
        x = 0.3 * on
    elif name == "decay":
        x = 0.4 * on * np.exp(-after / 1.0)
    else:
        zeta = float(name.split()[1])
        wd = wn * math.sqrt(1 - zeta * zeta)
        x = 0.5 * on * np.exp(-zeta * wn * after) * np.sin(wd * after)
    m = SwingMonitor(RATE, SwingLimits())
    assert run(m, with_noise(x)) == [] and m.factor[0] == 1.0, m.half_cycles
    assert m.peak[0] > 0.1  # it was seen, and was larger than the amplitude


def test_a_lasting_swing_in_noise_is_caught_and_the_transfer_does_not_count():
    """The transfer's half cycles (unarmed) neither back off nor start the mission's history:
    a swing of 0.3 m through the switch needs three half cycles of the mission itself."""
    t = np.arange(0.0, 20.0, DT)
    x = with_noise(0.3 * np.sin(2 * math.pi * 0.4 * t))
    m = SwingMonitor(RATE, SwingLimits())
    switch = int(5.0 * RATE)
    assert run(m, x[:switch], armed=False) == [] and m.half_cycles[0] == []
    said = run(m, x[switch:], armed=True, t0=5.0)
    assert said and m.backoffs[0][0] > 5.0 + 3 * 1.25 - 0.2, m.backoffs  # 3 half cycles in
    assert m.backoffs[0][1] == "x" and m.backoffs[0][3] == pytest.approx(0.85)


def test_fly_defaults_to_the_monitors_amplitude():
    from rcac_companion.cli.fly import DEFAULT_SWING_M

    assert SwingLimits().amplitude_m == DEFAULT_SWING_M


def test_it_takes_a_full_period_not_dying_out():
    """Half-cycle peaks 0.5, 0.2, 0.19 m: the last is 0.95 of the one before, but that one
    was 0.4 of its predecessor (a transient still dying out); one more of 0.19 m makes a
    full period without decay."""
    m = SwingMonitor(RATE, SwingLimits(amplitude_m=0.1, undamped_ratio=0.85))
    said = [m._half_cycle(0, "x", peak, 10.0 + k) for k, peak in enumerate((0.5, 0.2, 0.19))]
    assert said == [[], [], []] and m.target[0] == 1.0
    assert m._half_cycle(0, "x", 0.19, 13.0) and m.target[0] == 0.85
