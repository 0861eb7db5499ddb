"""Loop margins against the model of the loop_margins docstring written out here per axis,
with the margins found on a dense grid by brute force (not the module's interpolation), on
asymmetric gains (roll != pitch != yaw) and an environment whose attitude loop runs slower
than its rate loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rcac_companion.transfer.loop_margins import MIN_PHASE_MARGIN_DEG, LoopMargins, axis_margins
from sim.environment import TargetEnvironment
from sim.px4_parameters import px4_defaults
from sim.vehicles import X500

VALUES = px4_defaults(X500.px4_airframe) | {
    "MC_ROLL_P": 9.0, "MC_PITCH_P": 5.0, "MC_YAW_P": 2.0,
    "MC_ROLLRATE_P": 0.12, "MC_PITCHRATE_P": 0.18, "MC_YAWRATE_P": 0.3,
    "MC_ROLLRATE_I": 0.2, "MC_PITCHRATE_I": 0.3, "MC_YAWRATE_I": 0.1,
    "MC_ROLLRATE_D": 0.003, "MC_PITCHRATE_D": 0.002, "MC_YAWRATE_D": 0.0}
ENV = TargetEnvironment()  # rate loop 500 Hz, attitude 250 Hz, 30 Hz gyro filter


def model(axis, f):
    """(attitude loop, rate loop) open-loop responses at f [Hz], from the docstring."""
    i = ("roll", "pitch", "yaw").index(axis)
    name = {"roll": "ROLL", "pitch": "PITCH", "yaw": "YAW"}[axis]
    k_att = VALUES[f"MC_{name}_P"]
    p, ig, d = (VALUES[f"MC_{name}RATE_{x}"] for x in "PID")
    k = VALUES[f"MC_{name}RATE_K"]
    r = X500.rotors
    s = 2j * np.pi * f
    t_m = (r.time_constant_up_s + r.time_constant_down_s) / 2.0
    j = X500.inertia_kg_m2[i]
    tau_unit = r.torque_per_unit_nm()[i]
    wc = 2.0 * np.pi * ENV.sensors.gyro_cutoff_hz
    filt = wc ** 2 / (s ** 2 + np.sqrt(2.0) * wc * s + wc ** 2)
    delay = ENV.sensors.delay_s
    plant = tau_unit / ((t_m * s + 1.0) * (j * s))
    meas = filt * np.exp(-s * (delay + 0.5 / ENV.rate_loop_hz))
    rate = k * (p + ig / s + d * s) * plant * meas
    closed = k * (p + ig / s) * plant / (1.0 + rate)
    att = k_att * closed / s * np.exp(-s * (delay + 0.5 / ENV.attitude_loop_hz))
    return att, rate


def brute_margins(loop, f):
    mag, phase = np.abs(loop), np.unwrap(np.angle(loop))
    ic = np.flatnonzero(mag < 1.0)[0]                   # first sample below 0 dB
    ip = np.flatnonzero(phase <= -np.pi)[0]             # first sample past -180 deg
    return (np.degrees(phase[ic]) + 180.0, f[ic], -20 * np.log10(mag[ip]), f[ip])


@pytest.mark.parametrize("axis", ["roll", "pitch", "yaw"])
def test_margins_per_axis_are_the_documented_model(axis):
    f = np.geomspace(0.01, 0.45 * ENV.rate_loop_hz, 400_000)
    att, rate = model(axis, f)
    pm, fc, gm, fp = brute_margins(att, f)
    rpm, rfc, _, _ = brute_margins(rate, f)
    m = axis_margins(axis, VALUES, X500, ENV)
    assert isinstance(m, LoopMargins) and math.isfinite(m.attitude_phase_margin_deg)
    assert m.attitude_phase_margin_deg == pytest.approx(pm, abs=0.05)
    assert m.attitude_crossover_hz == pytest.approx(fc, rel=1e-3)
    assert m.attitude_gain_margin_db == pytest.approx(gm, abs=0.05)
    assert m.attitude_phase_crossover_hz == pytest.approx(fp, rel=1e-3)
    assert m.rate_phase_margin_deg == pytest.approx(rpm, abs=0.05)
    assert m.rate_crossover_hz == pytest.approx(rfc, rel=1e-3)
    assert m.ringing == (pm < MIN_PHASE_MARGIN_DEG)


def test_the_fixture_separates_the_axes():
    got = {a: axis_margins(a, VALUES, X500, ENV) for a in ("roll", "pitch", "yaw")}
    pms = sorted(g.attitude_phase_margin_deg for g in got.values())
    assert pms[1] - pms[0] > 2.0 and pms[2] - pms[1] > 2.0


def test_ringing_threshold_is_30_degrees():
    def at(pm):
        return LoopMargins("roll", pm, 1.0, 6.0, 2.0, 60.0, 10.0, 10.0)

    assert MIN_PHASE_MARGIN_DEG == 30.0
    assert at(25.0).ringing and at(29.9).ringing and not at(30.0).ringing
