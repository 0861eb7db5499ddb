"""Mutation run over the core modules: planted bugs, one at a time, in a copy of the tree.

Tool decision (docs/mutation.md): mutmut 3.8 was tried on rcac.py with tests/test_rcac.py:
271 mutants in 2 minutes, every one of them in plain Python (realize_filter, the CTRCAC
class), none in the four ``@njit`` kernels that hold the CT-RCAC arithmetic (mutmut 3 leaves
decorated functions alone, and its trampolines could not be called from numba anyway); the
closed loops of learn, transfer, the PX4-like cascade and the target plant are almost all
such kernels. cosmic-ray does mutate them, but an AST count of its core operators over these
modules gives about 10,000 mutants, each needing a numba recompilation (5-30 s) before its
tests: days of CPU on 2 cores. So this script applies a curated, operator-style list of
planted bugs (swapped signs, off-by-one, wrong constants, swapped indices and axes, > vs >=,
dropped terms, and every bug named in issue 10), each a ``(file, original snippet, mutated
snippet)`` edit that must match exactly once.

For each mutant, in a private copy of the tree (never the checkout it reads from): restore
the pristine sources and numba caches, apply the edit, delete the cached numba kernels of the
mutated module and of every module that compiles it in (numba only checks a function's own
file, so a kernel that inlines a mutated callee would otherwise run stale code), run the
module's test subset (``-m "not slow"``, ``-x``) with a timeout, and record killed (a test
failed, errored or timed out) or survived. Equivalent mutants (no observable behaviour
changes) are marked in the list with the reason and left out of the kill rate.

Usage (by hand, not part of the test suite; about 30 min per full pass of the first 171
mutants on one core, most of it numba recompiling, and 4 min for the 32 of issues 17 and 19
(docs/mutation.md); ``--workers 2`` halves that on 2 cores). Every mutated ``.py`` must
compile (a syntax error would count as killed):

    python benchmarks/mutation_run.py --rev e4a87cd --out /tmp/before.json   # tests then
    python benchmarks/mutation_run.py --out /tmp/after.json                  # working tree
    python benchmarks/mutation_run.py --report /tmp/before.json /tmp/after.json   # the table
    python benchmarks/mutation_run.py --list           # the mutants; --check: all apply

``--rev REV`` runs on a git revision (``git archive``, read-only) and ``--overlay GLOB...``
puts working-tree files over it (e.g. new tests); by default the working tree is copied.
``--only ID,ID`` or ``--module NAME`` restrict the run, ``--files a.py,b.py`` replaces the
test subsets, ``--assume-killed OLD.json`` skips mutants an earlier run with a subset of
the tests killed, ``--workers N`` runs N mutants at a time, each in its own copy. The copies
have no ``../shared`` beside them (tests must catch the bugs without it) unless
``--shared`` is given.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import io
import json
import os
import queue
import re
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Mutant:
    """One planted bug: ``edits`` are (original, mutated) snippets of ``path``, each original
    matching exactly once. ``equivalent``: why no test can tell (then not counted)."""

    ident: str
    path: str
    description: str
    edits: tuple[tuple[str, str], ...]
    equivalent: str = ""


# --------------------------------------------------------------------------- test subsets
# not slow; files absent from a test set (the pinned ones before they existed) are dropped
SUBSETS = {
    "rcac": ["test_rcac.py", "test_pinned_rcac.py", "test_learning.py",
             "test_pinned_learning.py"],
    "controller": ["test_controller.py", "test_learning.py", "test_transfer.py",
                   "test_pinned_target_law.py", "test_pinned_learning.py",
                   "test_reproduction.py"],
    "learn": ["test_learning.py", "test_cli_learn.py", "test_bad_input.py",
              "test_pinned_learning.py", "test_reproduction.py", "test_px4_ready.py"],
    "px4_mapping": ["test_px4_mapping.py", "test_transfer.py", "test_cli_validate.py",
                    "test_loop_margins.py", "test_bad_input.py", "test_pinned_mapping.py"],
    "px4_autopilot": ["test_px4_autopilot.py", "test_transfer.py", "test_sim_vehicle.py",
                      "test_loop_margins.py", "test_pinned_autopilot.py"],
    "target_plant": ["test_target_plant.py", "test_px4_autopilot.py", "test_transfer.py",
                     "test_vehicle_files.py", "test_pinned_plant.py"],
    "metrics": ["test_records_metrics.py", "test_records_replay.py", "test_records_mcap.py",
                "test_pinned_metrics.py"],
    "loop_margins": ["test_loop_margins.py", "test_px4_mapping.py",
                     "test_pinned_loop_margins.py"],
    "px4_data": ["test_sim_vehicle.py", "test_vehicle_files.py", "test_px4_mapping.py",
                 "test_px4_autopilot.py", "test_target_plant.py", "test_pinned_defaults.py"],
    "aot": ["test_aot.py", "test_startup.py"],
    # this session's core modules (issues 17 and 19); the fast files first (-x stops there)
    "ringing": ["test_ringing.py"],
    "attitude_flights": ["test_attitude_flights.py"],
    "px4_ready": ["test_px4_ready.py"],
    "learning_supervisor": ["test_inflight_learning.py"],
    "inflight_learning": ["test_inflight_learning.py"],
    "fits": ["test_identification_filters.py", "test_identification.py"],
    "swing_monitor": ["test_swing_monitor.py"],
}
MODULE_OF = {
    "rcac_companion/learning/rcac.py": "rcac",
    "rcac_companion/learning/controller.py": "controller",
    "rcac_companion/learning/learn.py": "learn",
    "rcac_companion/transfer/px4_mapping.py": "px4_mapping",
    "sim/px4_autopilot.py": "px4_autopilot", "sim/target_plant.py": "target_plant",
    "rcac_companion/records/metrics.py": "metrics",
    "rcac_companion/transfer/loop_margins.py": "loop_margins",
    "sim/px4_parameters.py": "px4_data", "sim/vehicle_profiles/x500.toml": "px4_data",
    "sim/aot.py": "aot",
    "rcac_companion/flight/ringing.py": "ringing",
    "rcac_companion/transfer/attitude_flights.py": "attitude_flights",
    "rcac_companion/learning/px4_ready.py": "px4_ready",
    "rcac_companion/flight/learning_supervisor.py": "learning_supervisor",
    "rcac_companion/flight/inflight_learning.py": "inflight_learning",
    "rcac_companion/identification/fits.py": "fits",
    "rcac_companion/flight/swing_monitor.py": "swing_monitor",
}
# where the modules were before the layout by stage (issue 11), for --rev of older trees
BEFORE_LAYOUT = {
    "rcac_companion/learning/rcac.py": "rcac_companion/rcac.py",
    "rcac_companion/learning/controller.py": "rcac_companion/controller.py",
    "rcac_companion/learning/learn.py": "rcac_companion/learn.py",
    "rcac_companion/transfer/px4_mapping.py": "rcac_companion/px4_mapping.py",
    "rcac_companion/transfer/loop_margins.py": "rcac_companion/loop_margins.py",
}
# numba kernels (cache file stems) that compile a module's kernels in ("transfer" is the
# target flight's name before the layout, "target" after)
NUMBA_STEMS = {
    "rcac": ("rcac", "learn"), "controller": ("controller", "learn", "transfer", "target"),
    "learn": ("learn",), "px4_ready": ("px4_ready", "learn"),
    "px4_autopilot": ("px4_autopilot", "transfer", "target", "vehicle_model"),
    "target_plant": ("target_plant", "transfer", "target", "vehicle_model"),
}


def source_path(exists, path: str) -> str:
    """``path`` as the tree at hand has it: the pre-layout path when ``exists(path)`` is
    false and the module had one."""
    return path if exists(path) or path not in BEFORE_LAYOUT else BEFORE_LAYOUT[path]


def _m(ident, path, description, *edits, equivalent=""):
    return Mutant(ident, path, description, tuple(edits), equivalent)


RC, CT, LN = ("rcac_companion/learning/rcac.py", "rcac_companion/learning/controller.py",
              "rcac_companion/learning/learn.py")
MP, AP = "rcac_companion/transfer/px4_mapping.py", "sim/px4_autopilot.py"
TP, MT = "sim/target_plant.py", "rcac_companion/records/metrics.py"
LM, PP, X5 = "rcac_companion/transfer/loop_margins.py", "sim/px4_parameters.py", \
    "sim/vehicle_profiles/x500.toml"
AO = "sim/aot.py"
_LM_HEAD = '"angular_nm_per_rad_s") else 0.0\n    '
_LM_TAIL = ("\n    plant = tau_unit / ((t_motor * s + 1.0) * (inertia * s + damping))\n"
            "    gyro = _butterworth2(s, sens.gyro_cutoff_hz) * np.exp(-s * d_rate)\n"
            "    return f, s")
RG, AF = "rcac_companion/flight/ringing.py", "rcac_companion/transfer/attitude_flights.py"
IL = "rcac_companion/flight/inflight_learning.py"
PR, SV = ("rcac_companion/learning/px4_ready.py",
          "rcac_companion/flight/learning_supervisor.py")
FT = "rcac_companion/identification/fits.py"
SW = "rcac_companion/flight/swing_monitor.py"

# 20 of the 38 control defaults x 1.3 (issue 10's example set first)
_SCALED = ("MPC_Z_P", "MC_PITCH_P", "MC_PITCHRATE_P", "MPC_THR_HOVER", "MC_YAWRATE_P",
           "MPC_XY_P", "MPC_XY_VEL_P_ACC", "MPC_Z_VEL_P_ACC", "MPC_XY_VEL_I_ACC",
           "MPC_Z_VEL_I_ACC", "MPC_XY_VEL_D_ACC", "MC_ROLL_P", "MC_YAW_P", "MC_ROLLRATE_P",
           "MC_ROLLRATE_I", "MC_PITCHRATE_I", "MC_YAWRATE_I", "MC_ROLLRATE_D",
           "MC_PITCHRATE_D", "MPC_TILTMAX_AIR")


def _scaled_defaults() -> tuple[tuple[str, str], ...]:
    text = (ROOT / PP).read_text()
    edits = []
    for name in _SCALED:
        m = re.search(rf'Px4Param\("{name}", ([0-9.]+),', text)
        if m is None:
            raise SystemExit(f"{PP}: no default for {name}")
        new = f"{float(m.group(1)) * 1.3:.6g}"
        edits.append((m.group(0), m.group(0).replace(m.group(1), new, 1)))
    return tuple(edits)


MUTANTS: list[Mutant] = [
    # ------------------------------------------------------------------ rcac.py
    _m("rcac-01", RC, "theta* = +A^-1 beta (sign of the minimizer)",
       ("s = -x[bo + i]", "s = x[bo + i]")),
    _m("rcac-02", RC, "R_theta doubled in A",
       ("                s += r_theta[i]", "                s += 2.0 * r_theta[i]")),
    _m("rcac-03", RC, "R_theta indexed by j on the diagonal (i == j there)",
       ("                s += r_theta[i]", "                s += r_theta[j]"),
       equivalent="only reached when i == j"),
    _m("rcac-04", RC, "Cholesky: + instead of - of the previous columns",
       ("s -= work[i * n + k] * work[j * n + k]", "s += work[i * n + k] * work[j * n + k]")),
    _m("rcac-05", RC, "Cholesky: off-diagonal divided by the wrong pivot",
       ("work[i * n + j] = s / work[j * n + j]", "work[i * n + j] = s / work[i * n + i]")),
    _m("rcac-06", RC, "back substitution with L instead of L'",
       ("s -= work[k * n + i] * theta[theta_off + k]",
        "s -= work[i * n + k] * theta[theta_off + k]")),
    _m("rcac-07", RC, "back substitution stops one row early (off-by-one)",
       ("for i in range(n - 1, -1, -1):", "for i in range(n - 1, 0, -1):")),
    _m("rcac-08", RC, "filter input of u negated",
       ("v = phi[phi_off + j] if j < n else u", "v = phi[phi_off + j] if j < n else -u")),
    _m("rcac-09", RC, "filter input matrix sign flipped",
       ("s = fb[a] * v", "s = -fb[a] * v")),
    _m("rcac-10", RC, "filter output read from the derivative",
       ("out += fc[a] * x[base + a]", "out += fc[a] * dx[base + a]")),
    _m("rcac-11", RC, "retrospective error z + u_f",
       ("err = z - filt[filt_off + n]", "err = z + filt[filt_off + n]")),
    _m("rcac-12", RC, "information matrix Phi_f_i Phi_f_i (wrong index)",
       ("dx[ao + i * (i + 1) // 2 + j] = wi * filt[filt_off + j]",
        "dx[ao + i * (i + 1) // 2 + j] = wi * filt[filt_off + i]")),
    _m("rcac-13", RC, "beta' sign flipped",
       ("dx[bo + i] = wi * err", "dx[bo + i] = -wi * err")),
    _m("rcac-14", RC, "cost integral without R_z",
       ("dx[bo + n] = r_z * err * err", "dx[bo + n] = err * err")),
    _m("rcac-15", RC, "packed triangle size off by one row",
       ("n_gains * (n_gains + 1) // 2 + n_gains + 1",
        "n_gains * (n_gains - 1) // 2 + n_gains + 1")),
    _m("rcac-16", RC, "a biproper G_f accepted (>= -> >)",
       ("if num_a.size >= den_a.size:", "if num_a.size > den_a.size:")),
    _m("rcac-17", RC, "a pole on the imaginary axis accepted (>= 0 -> > 0)",
       ("if np.any(poles.real >= 0.0):", "if np.any(poles.real > 0.0):")),
    _m("rcac-18", RC, "cost(): the cross term with the wrong sign",
       ("return float(c + 2.0 * th @ beta", "return float(c - 2.0 * th @ beta")),
    _m("rcac-19", RC, "information(): the diagonal counted twice",
       ("info = info + np.tril(info, -1).T", "info = info + np.tril(info).T")),
    _m("rcac-20", RC, "R_z = 0 accepted",
       ("if not (np.isfinite(r_z) and r_z > 0.0):", "if not (np.isfinite(r_z) and r_z >= 0.0):")),
    # ------------------------------------------------------------------ controller.py
    _m("controller-01", CT, "e_v = k_p1 e + y' (sign of the measured rate)",
       ("e_v = kp1 * e + rate_ff - y_rate", "e_v = kp1 * e + rate_ff + y_rate")),
    _m("controller-02", CT, "the direct term k_p1 e dropped (PX4's structure)",
       ("return kp1 * e + kp2 * e_v + ki * integral, e_v",
        "return kp2 * e_v + ki * integral, e_v")),
    _m("controller-03", CT, "yaw rotation of the thrust axis: wrong sign",
       ("vy = -sy * bx + cy * by", "vy = sy * bx + cy * by")),
    _m("controller-04", CT, "desired pitch sign flipped",
       ("pitch_d = math.atan2(vx, bz)", "pitch_d = math.atan2(-vx, bz)")),
    _m("controller-05", CT, "desired roll sign flipped",
       ("roll_d = math.atan2(-vy, math.sqrt(vx * vx + bz * bz))",
        "roll_d = math.atan2(vy, math.sqrt(vx * vx + bz * bz))")),
    _m("controller-06", CT, "tilt clamp always commands level attitude (issue 10)",
       ("bx, by, bz = st * bx / h, st * by / h, math.cos(max_tilt)",
        "bx, by, bz = 0.0, 0.0, 1.0")),
    _m("controller-07", CT, "tilt clamp test > -> >=",
       ("if math.atan2(h, bz) > max_tilt:", "if math.atan2(h, bz) >= max_tilt:"),
       equivalent="differs only when the tilt equals the limit exactly, where both "
                  "branches give the same axis"),
    _m("controller-08", CT, "clamped thrust = |F_d| instead of the part along the axis",
       ("thrust = -(fx * bx + fy * by + fz * bz)  # the part", "thrust = fn  # the part")),
    _m("controller-09", CT, "negative thrust not clipped",
       ("    if thrust < 0.0:\n        thrust = 0.0",
        "    if thrust < -1e300:\n        thrust = 0.0")),
    _m("controller-10", CT, "target law integrates -e_v (issue 10)",
       ("mem[M_INT + i] += e_v * dtp", "mem[M_INT + i] -= e_v * dtp")),
    _m("controller-11", CT, "target law integrates with dt instead of dt * interval (issue 10)",
       ("mem[M_INT + i] += e_v * dtp", "mem[M_INT + i] += e_v * dt")),
    _m("controller-12", CT, "target law: inner integral with the wrong sign",
       ("mem[M_INT + 3 + i] += e_v * dt", "mem[M_INT + 3 + i] -= e_v * dt")),
    _m("controller-13", CT, "target law: body rates instead of Euler rates (issue 10)",
       ("rates = inner_measurements(roll, pitch, meas[10], meas[11], meas[12], opts)",
        "rates = (meas[10], meas[11], meas[12])")),
    _m("controller-14", CT, "target law: desired roll and pitch swapped",
       ("wanted = (mem[M_ROLL_D], mem[M_PITCH_D], ref[6])",
        "wanted = (mem[M_PITCH_D], mem[M_ROLL_D], ref[6])")),
    _m("controller-15", CT, "target law: gravity feed-forward with the wrong sign",
       ("f[2] - mass * gravity * opts[OPT_GRAVITY_FF]",
        "f[2] + mass * gravity * opts[OPT_GRAVITY_FF]")),
    _m("controller-16", CT, "target law: thrust limit ignored",
       ("mem[M_THRUST] = min(thrust, opts[OPT_MAX_THRUST])", "mem[M_THRUST] = thrust")),
    _m("controller-17", CT, "target law: roll torque limit used on every axis",
       ("        lim = opts[OPT_MAX_TORQUE + i]\n        mem[M_TORQUE + i]",
        "        lim = opts[OPT_MAX_TORQUE]\n        mem[M_TORQUE + i]")),
    _m("controller-18", CT, "target law: roll and pitch torque swapped in the mixer",
       ("rotor_from_wrench[r, 1] * mem[M_TORQUE]\n",
        "rotor_from_wrench[r, 1] * mem[M_TORQUE + 1]\n"),
       ("rotor_from_wrench[r, 2] * mem[M_TORQUE + 1]", "rotor_from_wrench[r, 2] * mem[M_TORQUE]")),
    _m("controller-19", CT, "target law: motor command upper clip at 0.9",
       ("u[r] = min(max(fr / max_rotor_thrust, 0.0), 1.0)",
        "u[r] = min(max(fr / max_rotor_thrust, 0.0), 0.9)")),
    _m("controller-20", CT, "target law: outer loop phase off by one tick",
       ("if tick % pos_every == 0:", "if tick % pos_every == pos_every - 1:")),
    _m("controller-21", CT, "target law: velocity feed-forward always on",
       ("ff = ref[3 + i] if use_vff else 0.0\n            u_i, e_v",
        "ff = ref[3 + i]\n            u_i, e_v")),
    _m("controller-22", CT, "options: tilt limit passed in degrees",
       ("opts[OPT_MAX_TILT] = math.radians(self.max_tilt_deg)",
        "opts[OPT_MAX_TILT] = self.max_tilt_deg")),
    # issue 12's reading options (inner unit, rates, torque and force scales)
    _m("controller-23", CT, "inner_rates option inverted (body rates by default)",
       ("if opts[OPT_BODY_RATES] > 0.5:", "if opts[OPT_BODY_RATES] < 0.5:")),
    _m("controller-24", CT, "inner_angle_unit ignored by the error",
       ("return e if c == 1.0 else c * e", "return e")),
    _m("controller-25", CT, "inner_torque_scale ignored",
       ("s = opts[OPT_TORQUE_SCALE + axis]\n    return u if s == 1.0 else s * u",
        "s = opts[OPT_TORQUE_SCALE + axis]\n    return u")),
    _m("controller-26", CT, "outer_force_scale read from the torque scales",
       ("s = opts[OPT_FORCE_SCALE + axis]", "s = opts[OPT_TORQUE_SCALE + axis]")),
    # ------------------------------------------------------------------ learn.py
    _m("learn-01", LN, "learning loop: body rates instead of Euler rates",
       ("rates = inner_measurements(roll, pitch, x[10], x[11], x[12], opts)",
        "rates = (x[10], x[11], x[12])")),
    _m("learn-02", LN, "outer z = r - y (performance sign)",
       ("out[OUT_Z + i] = -e if z_is_y_minus_r else e",
        "out[OUT_Z + i] = e if z_is_y_minus_r else -e")),
    _m("learn-03", LN, "outer integral integrates -e_v",
       ("        dx[INTEG + i] = e_v\n    fx", "        dx[INTEG + i] = -e_v\n    fx")),
    _m("learn-04", LN, "gravity feed-forward sign",
       ("fz = outer_force(out[OUT_U + 2], 2, opts) - mass * g * opts[OPT_GRAVITY_FF]",
        "fz = outer_force(out[OUT_U + 2], 2, opts) + mass * g * opts[OPT_GRAVITY_FF]")),
    _m("learn-05", LN, "angle error not wrapped",
       ("        e = inner_error(wanted[i] - angles[i], opts)\n        u, e_v",
        "        e = wanted[i] - angles[i]\n        u, e_v")),
    _m("learn-06", LN, "torque limit ignored",
       ("out[OUT_TORQUE + i] = max(-lim, min(lim, inner_torque(u, i, opts)))",
        "out[OUT_TORQUE + i] = inner_torque(u, i, opts)")),
    _m("learn-07", LN, "inner regressor's integral entry is e_v",
       ("out[OUT_PHI + 9 + 3 * i + 2] = x[INTEG + 3 + i]",
        "out[OUT_PHI + 9 + 3 * i + 2] = e_v")),
    _m("learn-08", LN, "RK4 stage 3 from x + h k2",
       ("xt[j] = x[j] + 0.5 * h * k2[j]", "xt[j] = x[j] + h * k2[j]")),
    _m("learn-09", LN, "RK4 update weights 1, 2, 1, 1",
       ("x[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])",
        "x[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + k3[j] + 2.0 * k4[j])")),
    _m("learn-10", LN, "Dormand-Prince a32 wrong",
       ("DP_A31, DP_A32 = 3.0 / 40.0, 9.0 / 40.0", "DP_A31, DP_A32 = 3.0 / 40.0, 9.0 / 4.0")),
    _m("learn-11", LN, "Dormand-Prince error estimate 10x too small",
       ("17253.0 / 339200.0, -22.0 / 525.0, 1.0 / 40.0",
        "17253.0 / 339200.0, -22.0 / 525.0, 1.0 / 400.0")),
    _m("learn-12", LN, "Dormand-Prince: no step cap",
       ("        h = min(h, h_max)\n", "        h = h\n")),
    _m("learn-13", LN, "divergence check ignores non-finite states",
       ("        if not math.isfinite(x[i]):\n            return STATUS_NONFINITE",
        "        if not math.isfinite(x[i]):\n            return STATUS_OK")),
    _m("learn-14", LN, "rms_last window 21 s instead of 20 s (issue 10)",
       ("sel = self.t >= self.t[-1] - window_s - 1e-9",
        "sel = self.t >= self.t[-1] - window_s - 1.0")),
    _m("learn-15", LN, "rms_last: plain sample mean on the non-uniform record (issue 10)",
       ("np.trapezoid(e ** 2, t) / span", "np.mean(e ** 2)")),
    _m("learn-16", LN, "rms_last: yaw error not wrapped",
       ("yaw_err = (self.euler[sel, 2] - self.euler_reference[sel, 2] + np.pi) % (2 * np.pi) "
        "- np.pi", "yaw_err = self.euler[sel, 2] - self.euler_reference[sel, 2]")),
    _m("learn-17", LN, "RMS_WINDOW_S = 21",
       ("RMS_WINDOW_S = 20.0", "RMS_WINDOW_S = 21.0")),
    _m("learn-18", LN, "final gains from the second-to-last sample",
       ("gains = hist[-1, HIST_OUT + OUT_THETA", "gains = hist[-2, HIST_OUT + OUT_THETA")),
    _m("learn-19", LN, "RK4 stage weights h/3",
       ("np.array([1.0, 2.0, 2.0, 1.0]) * h / 6.0", "np.array([1.0, 2.0, 2.0, 1.0]) * h / 3.0")),
    _m("learn-20", LN, "plant inertia in reverse order (Jzz for roll)",
       ("plant = np.array([v.mass_kg, *v.inertia_kg_m2, v.gravity_m_s2])",
        "plant = np.array([v.mass_kg, *v.inertia_kg_m2[::-1], v.gravity_m_s2])")),
    _m("learn-21", LN, "starts rolled 180 deg",
       ("x[6] = 1.0\n        else:", "x[7] = 1.0\n        else:")),
    _m("learn-22", LN, "inner z = r - y",
       ("out[OUT_Z + 3 + i] = -e if z_is_y_minus_r else e",
        "out[OUT_Z + 3 + i] = e if z_is_y_minus_r else -e")),
    _m("learn-23", LN, "reported gains halved (issue 10: still met the thresholds)",
       ("OUT_THETA + 18].reshape(6, 3).copy()\n        message",
        "OUT_THETA + 18].reshape(6, 3).copy() * 0.5\n        message")),
    # issue 12's setup options
    _m("learn-24", LN, "printed minimizer: its scale not applied",
       ("out[OUT_THETA + 3 * i + j] *= gain_scale", "out[OUT_THETA + 3 * i + j] *= 1.0")),
    _m("learn-25", LN, "yaw reference step applied from t = 0 whatever yaw_step_s",
       ("if opts[OPT_YAW_STEP] != 0.0 and t >= opts[OPT_YAW_STEP_T]:",
        "if opts[OPT_YAW_STEP] != 0.0:")),
    _m("learn-26", LN, "initial attitude ignored",
       ("x[6:10] = setup.initial_quaternion()", "x[6] = 1.0")),
    _m("learn-27", LN, "vehicle-plant runs at a tolerance 10x looser than measured",
       ("VEHICLE_TOLERANCE = (1e-6, 1e-8)", "VEHICLE_TOLERANCE = (1e-5, 1e-7)")),
    # ------------------------------------------------------------------ px4_mapping.py
    _m("px4_mapping-01", MP, "roll and pitch rows swapped (issue 10)",
       ('    ("MC_ROLL_P", "MC_ROLLRATE_P", "MC_ROLLRATE_I"),\n'
        '    ("MC_PITCH_P", "MC_PITCHRATE_P", "MC_PITCHRATE_I"),',
        '    ("MC_PITCH_P", "MC_PITCHRATE_P", "MC_PITCHRATE_I"),\n'
        '    ("MC_ROLL_P", "MC_ROLLRATE_P", "MC_ROLLRATE_I"),')),
    _m("px4_mapping-02", MP, "roll and pitch rate I swapped (issue 10)",
       ('("MC_ROLL_P", "MC_ROLLRATE_P", "MC_ROLLRATE_I")',
        '("MC_ROLL_P", "MC_ROLLRATE_P", "MC_PITCHRATE_I")'),
       ('("MC_PITCH_P", "MC_PITCHRATE_P", "MC_PITCHRATE_I")',
        '("MC_PITCH_P", "MC_PITCHRATE_P", "MC_ROLLRATE_I")')),
    _m("px4_mapping-03", MP, "x/y 'mean' returns x (issue 10)",
       ('{"mean": 0.5 * (x + y), "x": x', '{"mean": x, "x": x')),
    _m("px4_mapping-04", MP, "discarded x/y difference over the sum, not the mean",
       ("scale = 0.5 * (np.abs(x) + np.abs(y))", "scale = np.abs(x) + np.abs(y)")),
    _m("px4_mapping-05", MP, "matched: the smaller root",
       ("k = (s + math.sqrt(disc)) / (2.0 * kp2)", "k = (s - math.sqrt(disc)) / (2.0 * kp2)")),
    _m("px4_mapping-06", MP, "matched: discriminant without k_p1",
       ("disc = s * s - 4.0 * kp2 * ki * kp1", "disc = s * s - 4.0 * kp2 * ki")),
    _m("px4_mapping-07", MP, "matched: I = k_i (not k_i k_p1 / K)",
       ("return k, kp2, ki * kp1 / k", "return k, kp2, ki")),
    _m("px4_mapping-08", MP, "structure-aware K without / k_p2",
       ("return kp1 * (1.0 + kp2) / kp2, kp2, ki\n", "return kp1 * (1.0 + kp2), kp2, ki\n")),
    _m("px4_mapping-09", MP, "k_p2 = 0 not refused (<= -> <)",
       ("if kp2 <= 0.0:", "if kp2 < 0.0:")),
    _m("px4_mapping-10", MP, "z loop in per-kg units of 1 kg",
       ("return (m, m, *torque_per_unit(vehicle))", "return (m, 1.0, *torque_per_unit(vehicle))")),
    _m("px4_mapping-11", MP, "inner units roll <-> yaw",
       ("return (m, m, *torque_per_unit(vehicle))",
        "return (m, m, *torque_per_unit(vehicle)[::-1])")),
    _m("px4_mapping-12", MP, "D terms at their default instead of their minimum",
       ("raw[name] = PX4_PARAMETERS[name].minimum", "raw[name] = PX4_PARAMETERS[name].default")),
    _m("px4_mapping-13", MP, "clamp of P: K compensated the wrong way",
       ('move(k_name, v[k_name] * scale, f"to keep the stiffness {p_name} x {k_name}")\n'
        '            move(i_name, v[i_name] / scale',
        'move(k_name, v[k_name] / scale, f"to keep the stiffness {p_name} x {k_name}")\n'
        '            move(i_name, v[i_name] / scale')),
    _m("px4_mapping-14", MP, "clamp of P: I compensated the wrong way",
       ("move(i_name, v[i_name] / scale", "move(i_name, v[i_name] * scale")),
    _m("px4_mapping-15", MP, "clamp of K: P compensated the wrong way",
       ('move(p_name, v[p_name] * scale, f"to keep the stiffness {p_name} x {k_name}")',
        'move(p_name, v[p_name] / scale, f"to keep the stiffness {p_name} x {k_name}")')),
    _m("px4_mapping-16", MP, "clamp of K: I not compensated",
       ('move(i_name, v[i_name] * scale, f"to keep the integral {k_name} x {i_name}")',
        'move(i_name, v[i_name], f"to keep the integral {k_name} x {i_name}")')),
    _m("px4_mapping-17", MP, "clamped list inverted",
       ("clamped = tuple(n for n in values if values[n] != raw[n])",
        "clamped = tuple(n for n in values if values[n] == raw[n])")),
    _m("px4_mapping-18", MP, "px4_to_gains ignores MC_*RATE_K",
       ("        k_rate = values.get(names[1].removesuffix(\"_P\") + \"_K\", 1.0) \\\n"
        "            if names[1].startswith(\"MC_\") else 1.0\n"
        "        rows.append",
        "        k_rate = 1.0\n        rows.append")),
    _m("px4_mapping-19", MP, "structure-aware inverse without / (1 + P)",
       ("return k * p / (1.0 + p), p, i", "return k * p, p, i")),
    _m("px4_mapping-20", MP, ".params written at full precision (not PX4's float32)",
       ("lines.append(f\"1\\t1\\t{name}\\t{float(np.float32(values[name]))!r}\\t9\")",
        "lines.append(f\"1\\t1\\t{name}\\t{float(values[name])!r}\\t9\")")),
    _m("px4_mapping-21", MP, "K range clamp: out-of-range K left uncompensated",
       ("        k_new = pk.clamp(v[k_name])\n        if k_new != v[k_name] and k_new > 0.0:",
        "        k_new = pk.clamp(v[k_name])\n        if False:")),
    # ------------------------------------------------------------------ px4_autopilot.py
    _m("px4_autopilot-01", AP, "MC_YAWRATE_MAX left in degrees",
       ("for k in (K_TILT, K_RMAX_R, K_RMAX_P, K_RMAX_Y):",
        "for k in (K_TILT, K_RMAX_R, K_RMAX_P):")),
    _m("px4_autopilot-02", AP, "Hamilton product: x component of b (x) a",
       ("a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2", "a0 * b1 + a1 * b0 - a2 * b3 + a3 * b2")),
    _m("px4_autopilot-03", AP, "rotation -> quaternion: x of the conjugate (trace branch)",
       ("q = (0.25 * s, (r32 - r23) / s,", "q = (0.25 * s, (r23 - r32) / s,")),
    _m("px4_autopilot-04", AP, "body z axis: y component sign",
       ("2.0 * (q2 * q3 - q0 * q1)", "2.0 * (q2 * q3 + q0 * q1)")),
    _m("px4_autopilot-05", AP, "tilt limit leaves small tilts, clamps none (>= -> <=)",
       ("if d >= math.cos(max_tilt):", "if d <= math.cos(max_tilt):")),
    _m("px4_autopilot-06", AP, "tilt limit always levels",
       ("return s * rx / n, s * ry / n, c", "return 0.0, 0.0, 1.0")),
    _m("px4_autopilot-07", AP, "collective not divided by body_z.z",
       ("collective = (az * (hover / G) - hover) / bz", "collective = (az * (hover / G) - hover)")),
    _m("px4_autopilot-08", AP, "minimum thrust as a maximum",
       ("collective = min(collective, -prm[K_THR_MIN])",
        "collective = max(collective, -prm[K_THR_MIN])")),
    _m("px4_autopilot-09", AP, "y position P from MPC_Z_P",
       ("kp = (prm[K_XY_P], prm[K_XY_P], prm[K_Z_P])",
        "kp = (prm[K_XY_P], prm[K_Z_P], prm[K_Z_P])")),
    _m("px4_autopilot-10", AP, "y velocity I from the velocity P",
       ("kvi = (prm[K_XY_VI], prm[K_XY_VI], prm[K_Z_VI])",
        "kvi = (prm[K_XY_VI], prm[K_XY_VP], prm[K_Z_VI])")),
    _m("px4_autopilot-11", AP, "vertical velocity limits up/down swapped",
       ("vsz = min(max(vsz, -prm[K_Z_VUP]), prm[K_Z_VDN])",
        "vsz = min(max(vsz, -prm[K_Z_VDN]), prm[K_Z_VUP])")),
    _m("px4_autopilot-12", AP, "no horizontal velocity limit",
       ("if vxy > prm[K_XY_VMAX]:", "if vxy > 1e9 * prm[K_XY_VMAX]:")),
    _m("px4_autopilot-13", AP, "velocity D with the wrong sign (x)",
       ("ax = kvp[0] * ex + vel_int[0] - kvd[0] * vel_dot[0]",
        "ax = kvp[0] * ex + vel_int[0] + kvd[0] * vel_dot[0]")),
    _m("px4_autopilot-14", AP, "vertical anti-windup at maximum thrust inverted",
       ("(tz <= -thr_max and ez <= 0.0)", "(tz <= -thr_max and ez >= 0.0)")),
    _m("px4_autopilot-15", AP, "no horizontal tracking anti-windup",
       ("arw = 2.0 / kvp[0]", "arw = 0.0")),
    _m("px4_autopilot-16", AP, "y integrator fed the x error",
       ("vel_int[1] += ey * kvi[1] * dt", "vel_int[1] += ex * kvi[1] * dt")),
    _m("px4_autopilot-17", AP, "vertical integrator limit 2 g",
       ("vel_int[2] = min(abs(vel_int[2]), G)", "vel_int[2] = min(abs(vel_int[2]), 2.0 * G)")),
    _m("px4_autopilot-18", AP, "yaw direction of the attitude setpoint flipped",
       ("ycx, ycy = -math.sin(yaw_sp), math.cos(yaw_sp)",
        "ycx, ycy = math.sin(yaw_sp), math.cos(yaw_sp)")),
    _m("px4_autopilot-19", AP, "MC_YAW_P not divided by MC_YAW_WEIGHT",
       ("k_yaw = prm[K_YAW_P] / yaw_w if yaw_w > 1e-4 else prm[K_YAW_P]", "k_yaw = prm[K_YAW_P]")),
    _m("px4_autopilot-20", AP, "roll rate setpoint from MC_PITCH_P",
       ("rx = min(max(prm[K_ROLL_P] * ex,", "rx = min(max(prm[K_PITCH_P] * ex,")),
    _m("px4_autopilot-21", AP, "pitch rate limit MC_ROLLRATE_MAX",
       ("ry = min(max(prm[K_PITCH_P] * ey, -prm[K_RMAX_P]), prm[K_RMAX_P])",
        "ry = min(max(prm[K_PITCH_P] * ey, -prm[K_RMAX_R]), prm[K_RMAX_R])")),
    _m("px4_autopilot-22", AP, "rate D with the wrong sign",
       ("out = p * e + rate_int[i] - d * rate_dot[i]",
        "out = p * e + rate_int[i] + d * rate_dot[i]")),
    _m("px4_autopilot-23", AP, "negative saturation stops the wrong direction",
       ("    if sat_neg[i] > 0.5:\n        e = max(e, 0.0)",
        "    if sat_neg[i] > 0.5:\n        e = min(e, 0.0)")),
    _m("px4_autopilot-24", AP, "pitch rate loop runs the roll axis",
       ("_rate_axis(1, rate_sp, rate, rate_dot, prm, rate_int, sat_pos, sat_neg, dt),",
        "_rate_axis(0, rate_sp, rate, rate_dot, prm, rate_int, sat_pos, sat_neg, dt),")),
    _m("px4_autopilot-25", AP, "allocation: thrust shift by the max, not the min",
       ("shift = -min(hi - 1.0, lo)", "shift = -max(hi - 1.0, lo)")),
    _m("px4_autopilot-26", AP, "D-term low-pass removed",
       ("a_rate = 1.0 - math.exp(-2.0 * math.pi * RATE_DOT_CUTOFF_HZ * dt)", "a_rate = 1.0")),
    _m("px4_autopilot-27", AP, "velocity-derivative low-pass 50 Hz instead of 5",
       ("VEL_DOT_CUTOFF_HZ = 5.0", "VEL_DOT_CUTOFF_HZ = 50.0")),
    _m("px4_autopilot-28", AP, "primed thrust 0 instead of the hover thrust",
       ("mem[S_THRUST] = prm[K_HOVER]\n        mem[S_PRIMED]",
        "mem[S_THRUST] = 0.0\n        mem[S_PRIMED]"),
       equivalent="the position loop runs at tick 0 (0 % pos_every == 0) and overwrites it "
                  "before the allocation reads it"),
    _m("px4_autopilot-29", AP, "rate integrator without dt",
       ("new = rate_int[i] + factor * ig * e * dt", "new = rate_int[i] + factor * ig * e")),
    # ------------------------------------------------------------------ target_plant.py
    _m("target_plant-01", TP, "ESC command linear in speed (no sqrt)",
       ("return max(p[P_WMAX] * math.sqrt(u), p[P_WMIN])", "return max(p[P_WMAX] * u, p[P_WMIN])")),
    _m("target_plant-02", TP, "linear model: no upper limit on the command",
       ("return min(max(u, p[P_WMIN]), p[P_WMAX])", "return max(u, p[P_WMIN])"),
       equivalent="every caller clips u to [0, 1] and P_WMAX is 1 for the linear model"),
    _m("target_plant-03", TP, "roll torque sign",
       ("tx -= rotor_xy[i, 1] * f", "tx += rotor_xy[i, 1] * f")),
    _m("target_plant-04", TP, "pitch torque from the y arm",
       ("ty += rotor_xy[i, 0] * f", "ty += rotor_xy[i, 1] * f")),
    _m("target_plant-05", TP, "reaction torque sign",
       ("tz += rotor_dir[i] * p[P_CM] * f", "tz -= rotor_dir[i] * p[P_CM] * f")),
    _m("target_plant-06", TP, "motor time constants up/down swapped",
       ("tau = p[P_TUP] if w_cmd[i] > w else p[P_TDOWN]",
        "tau = p[P_TDOWN] if w_cmd[i] > w else p[P_TUP]")),
    _m("target_plant-07", TP, "motor lag multiplies by tau",
       ("dx[ROTORS + i] = (w_cmd[i] - w) / tau", "dx[ROTORS + i] = (w_cmd[i] - w) * tau")),
    _m("target_plant-08", TP, "angular damping accelerates roll",
       ("tx -= p[P_DANG] * x[10]", "tx += p[P_DANG] * x[10]")),
    _m("target_plant-09", TP, "air velocity = ground + wind",
       ("an, ae, ad = x[3] - wind[0], x[4] - wind[1], x[5] - wind[2]",
        "an, ae, ad = x[3] + wind[0], x[4] + wind[1], x[5] + wind[2]")),
    _m("target_plant-10", TP, "air velocity into body axes with R instead of R'",
       ("bx = rot[0] * an + rot[3] * ae + rot[6] * ad\n"
        "    by = rot[1] * an + rot[4] * ae + rot[7] * ad\n"
        "    bz = rot[2] * an + rot[5] * ae + rot[8] * ad",
        "bx = rot[0] * an + rot[1] * ae + rot[2] * ad\n"
        "    by = rot[3] * an + rot[4] * ae + rot[5] * ad\n"
        "    bz = rot[6] * an + rot[7] * ae + rot[8] * ad")),
    _m("target_plant-11", TP, "quadratic drag loses its sign (bx^2)",
       ("fbx = -p[P_DLIN] * bx - p[P_DQUAD] * speed * bx",
        "fbx = -p[P_DLIN] * bx - p[P_DQUAD] * bx * bx")),
    _m("target_plant-12", TP, "drag back to the world with R' instead of R",
       ("fn = rot[0] * fbx + rot[1] * fby + rot[2] * fbz\n"
        "    fe = rot[3] * fbx + rot[4] * fby + rot[5] * fbz\n"
        "    fd = rot[6] * fbx + rot[7] * fby + rot[8] * fbz",
        "fn = rot[0] * fbx + rot[3] * fby + rot[6] * fbz\n"
        "    fe = rot[1] * fbx + rot[4] * fby + rot[7] * fbz\n"
        "    fd = rot[2] * fbx + rot[5] * fby + rot[8] * fbz")),
    _m("target_plant-13", TP, "RK4 stage 3 from x + h k2",
       ("        xt[j] = x[j] + 0.5 * h * k2[j]", "        xt[j] = x[j] + h * k2[j]")),
    _m("target_plant-14", TP, "rotor states not held below their maximum",
       ("x[ROTORS + i] = min(max(x[ROTORS + i], p[P_WMIN]), p[P_WMAX])",
        "x[ROTORS + i] = max(x[ROTORS + i], p[P_WMIN])")),
    _m("target_plant-15", TP, "hover state shares the weight over n + 1 rotors",
       ("w = r.state_for_thrust(vehicle.hover_thrust_n / r.count)",
        "w = r.state_for_thrust(vehicle.hover_thrust_n / (r.count + 1))")),
    _m("target_plant-16", TP, "linear and quadratic drag coefficients swapped",
       ("p[P_DLIN:P_DLIN + 3] = vehicle.drag.linear_n_per_m_s\n"
        "    p[P_DQUAD:P_DQUAD + 3] = vehicle.drag.quadratic_n_per_m2_s2",
        "p[P_DLIN:P_DLIN + 3] = vehicle.drag.quadratic_n_per_m2_s2\n"
        "    p[P_DQUAD:P_DQUAD + 3] = vehicle.drag.linear_n_per_m_s")),
    _m("target_plant-17", TP, "yaw angular damping from the roll coefficient",
       ("tz -= p[P_DANG + 2] * x[12]", "tz -= p[P_DANG] * x[12]"),
       equivalent="every profile with angular damping (sih-quadx: SIH_KDW) has the same "
                  "coefficient on all three axes"),
    # ------------------------------------------------------------------ metrics.py
    _m("metrics-01", MT, "no cap on dropout intervals",
       ("dt = np.minimum(dt, GAP_FACTOR * float(np.median(positive)))", "dt = dt")),
    _m("metrics-02", MT, "first sample weighs half an interval",
       ("left = np.concatenate((dt[:1], dt))", "left = np.concatenate(([0.0], dt))")),
    _m("metrics-03", MT, "weight = interval to the left only",
       ("return 0.5 * (left + right)", "return left")),
    _m("metrics-04", MT, "RMS as the plain sample mean (issue 10)",
       ("rms = float(np.sqrt(np.sum(w * e * e) / np.sum(w)))",
        "rms = float(np.sqrt(np.mean(e * e)))")),
    _m("metrics-05", MT, "max of the signed error",
       ("return rms, float(a.max()),", "return rms, float(e.max()),")),
    _m("metrics-06", MT, "window start exclusive",
       ("sel &= (t >= window[0]) & (t <= window[1])", "sel &= (t > window[0]) & (t <= window[1])")),
    _m("metrics-07", MT, "horizontal = hypot(x, x)",
       ('columns["horizontal"] = np.hypot(columns["x"], columns["y"])',
        'columns["horizontal"] = np.hypot(columns["x"], columns["x"])')),
    _m("metrics-08", MT, "angles not wrapped",
       ("columns = {lab: (wrap_angle(e[:, j]) if lab in ANGULAR else e[:, j])",
        "columns = {lab: (e[:, j] if lab in ANGULAR else e[:, j])")),
    _m("metrics-09", MT, "roll and pitch not wrapped",
       ('ANGULAR = ("yaw", "roll", "pitch")', 'ANGULAR = ("yaw",)')),
    _m("metrics-10", MT, "weights recomputed after selection (neighbours stretched)",
       ("s = _stats(col[ok], w[ok])", "s = _stats(col[ok], sample_weights(t[ok]))")),
    _m("metrics-11", MT, "duration counts every sample",
       ('out["duration_s"] = float(w[scored].sum())', 'out["duration_s"] = float(w.sum())')),
    _m("metrics-12", MT, "percentile 90",
       ("PERCENTILE = 95.0", "PERCENTILE = 90.0")),
    _m("metrics-13", MT, "percentile: the first sample above the share",
       ('side="left"))', 'side="right"))'),
       equivalent="the share is scaled by (1 - 1e-12) first, so it never equals a "
                  "cumulative weight for a percentile above 0: left and right pick the "
                  "same sample"),
    _m("metrics-14", MT, "headline yaw error not wrapped",
       ("wrap_angle(log.yaw - log.yaw_setpoint)))", "(log.yaw - log.yaw_setpoint)))")),
    _m("metrics-15", MT, "scoring window start exclusive in in_scope",
       ("return (t >= w0) & (t <= w1)", "return (t > w0) & (t <= w1)")),
    _m("metrics-16", MT, "NaN samples scored",
       ("ok = sel & np.isfinite(col)", "ok = sel")),
    # ------------------------------------------------------------------ loop_margins.py
    _m("loop_margins-01", LM, "gyro low-pass damping 1 instead of 1/sqrt(2)",
       ("math.sqrt(2.0) * wc * s", "2.0 * wc * s")),
    _m("loop_margins-02", LM, "phase margin measured from +180 deg",
       ("pm, fc = math.degrees(ph) + 180.0, float(f)",
        "pm, fc = math.degrees(ph) - 180.0, float(f)")),
    _m("loop_margins-03", LM, "gain margin sign",
       ("gm, fp = -20.0 * math.log10(g), float(f)", "gm, fp = 20.0 * math.log10(g), float(f)")),
    # 04-08 in _axis_model, which axis_margins and attitude_gain_limits share
    _m("loop_margins-04", LM, "roll inertia on every axis",
       ("inertia = vehicle.inertia_kg_m2[i]\n    damping = vehicle.drag.angular_nm_per_rad_s[i] "
        "if", "inertia = vehicle.inertia_kg_m2[0]\n    damping = "
        "vehicle.drag.angular_nm_per_rad_s[i] if")),
    _m("loop_margins-05", LM, "roll torque per unit on every axis",
       (_LM_HEAD + "tau_unit = r.torque_per_unit_nm()[i]",
        _LM_HEAD + "tau_unit = r.torque_per_unit_nm()[0]")),
    _m("loop_margins-06", LM, "motor lag: the up constant only",
       (_LM_HEAD + "tau_unit = r.torque_per_unit_nm()[i]\n"
        "    t_motor = 0.5 * (r.time_constant_up_s + r.time_constant_down_s)",
        _LM_HEAD + "tau_unit = r.torque_per_unit_nm()[i]\n    t_motor = r.time_constant_up_s")),
    _m("loop_margins-07", LM, "rate loop without its half-sample hold delay",
       ("d_rate = d + 0.5 / environment.rate_loop_hz\n    d_att = d + 0.5 / "
        "environment.attitude_loop_hz" + _LM_TAIL,
        "d_rate = d\n    d_att = d + 0.5 / environment.attitude_loop_hz" + _LM_TAIL)),
    _m("loop_margins-08", LM, "attitude hold delay at the rate loop's rate",
       ("d_att = d + 0.5 / environment.attitude_loop_hz" + _LM_TAIL,
        "d_att = d + 0.5 / environment.rate_loop_hz" + _LM_TAIL)),
    _m("loop_margins-09", LM, "rate D term with the wrong sign",
       ("((rate_p + rate_i / s) + rate_d * s)", "((rate_p + rate_i / s) - rate_d * s)")),
    _m("loop_margins-10", LM, "closed rate loop with positive feedback",
       ("* plant) / (1.0 + rate_loop)", "* plant) / (1.0 - rate_loop)")),
    _m("loop_margins-11", LM, "phase margin step only on roll",
       ('    for axis in ("roll", "pitch"):\n        k_name',
        '    for axis in ("roll",):\n        k_name')),
    _m("loop_margins-12", LM, "bisection keeps the wrong half",
       ("lo, hi = (mid, hi) if pm >= min_phase_margin_deg else (lo, mid)",
        "lo, hi = (lo, mid) if pm >= min_phase_margin_deg else (mid, hi)")),
    _m("loop_margins-13", LM, "bisection to 5 % instead of 0.5 %",
       ("while hi - lo > 0.005 * hi:", "while hi - lo > 0.05 * hi:")),
    _m("loop_margins-14", LM, "ringing only below 20 deg",
       ("return not self.attitude_phase_margin_deg >= MIN_PHASE_MARGIN_DEG",
        "return not self.attitude_phase_margin_deg >= 20.0")),
    # ------------------------------------------------------------------ PX4 data tables, profiles
    _m("px4_data-01", PP, "20 of the 38 PX4 control defaults x 1.3 (issue 10)",
       *_scaled_defaults()),
    _m("px4_data-02", PP, "MC_PITCH_P default 4.0 (a newer release's, not v1.15's)",
       ('Px4Param("MC_PITCH_P", 6.5,', 'Px4Param("MC_PITCH_P", 4.0,')),
    _m("px4_data-03", PP, "MPC_THR_HOVER default 0.6",
       ('Px4Param("MPC_THR_HOVER", 0.5,', 'Px4Param("MPC_THR_HOVER", 0.6,')),
    _m("px4_data-04", PP, "MC_YAWRATE_MAX default 220",
       ('Px4Param("MC_YAWRATE_MAX", 200.0,', 'Px4Param("MC_YAWRATE_MAX", 220.0,')),
    _m("px4_data-05", X5, "x500 motor time constant down 0.025 -> 0.0025 s (issue 10)",
       ("time_constant_down_s = 0.025", "time_constant_down_s = 0.0025")),
    _m("px4_data-06", X5, "x500 motor time constant up 0.0125 -> 0.025 s",
       ("time_constant_up_s = 0.0125", "time_constant_up_s = 0.025")),
    _m("px4_data-07", X5, "x500 inertia roll/pitch 0.0217 -> 0.0271",
       ("inertia_kg_m2 = [0.0217, 0.0217, 0.040]", "inertia_kg_m2 = [0.0271, 0.0271, 0.040]")),
    _m("px4_data-08", X5, "x500 moment constant 0.016 -> 0.06 (Iris's)",
       ("moment_ratio_m = 0.016", "moment_ratio_m = 0.06")),
    _m("px4_data-09", X5, "x500 idle speed 150 -> 100 rad/s",
       ("speed_min_rad_s = 150.0", "speed_min_rad_s = 100.0")),
    # ------------------------------------------------------------------ aot.py (issue 16)
    _m("aot-01", AO, "an edited source does not make the extension stale",
       ("    if not changed:\n        return \"\"", "    if True:\n        return \"\"")),
    _m("aot-02", AO, "another manifest format is accepted",
       ("    if manifest.get(\"version\") != MANIFEST_VERSION:", "    if False:")),
    _m("aot-03", AO, "RCAC_COMPANION_JIT is ignored",
       ("    if os.environ.get(FORCE_JIT_ENV, \"\") not in (\"\", \"0\"):", "    if False:")),
    _m("aot-04", AO, "a call that does not fit the signature is not counted",
       ("            self.fallbacks += 1", "            pass")),
    _m("aot-05", AO, "the lazy njit loses its options (inline='always' and cache)",
       ("        self.targetoptions = dict(options)", "        self.targetoptions = {}")),
    _m("aot-06", AO, "the closure takes every imported file, not only the project's",
       ("path.relative_to(root).parts[0] in PACKAGES:", "True:")),
    _m("aot-07", AO, "the JIT cache's stamp leaves out the import closure (numba's own)",
       ("            return (super().get_source_stamp(), closure_digest(self._py_file))",
        "            return super().get_source_stamp()")),
    _m("aot-08", AO, "the import closure follows no import (the file alone)",
       ("        todo.extend(_IMPORTS[f] - seen)", "        pass")),
    # ------------------------------------------------------------------ ringing.py (issue 17)
    _m("ringing-01", RG, "tilt from roll alone (pitch dropped)",
       ("c = math.cos(roll_rad) * math.cos(pitch_rad)", "c = math.cos(roll_rad)")),
    _m("ringing-02", RG, "rate RMS about zero, not about the window's mean",
       ("r = rate_rad_s - float(np.mean(rate_rad_s))", "r = rate_rad_s")),
    _m("ringing-03", RG, "no Schmitt hysteresis: swings counted past 0, not +-h",
       ("w[:, 3 + i], 0.5 * rate_lim)", "w[:, 3 + i], 0.0 * rate_lim)")),
    _m("ringing-04", RG, "sustain from the first two half-cycles, not the last two",
       ("np.mean(peaks[-2:])", "np.mean(peaks[:2])")),
    _m("ringing-05", RG, "std limit not capped at the ceiling",
       ("min(max(lim.growth * b_std, lim.std_floor_deg), lim.std_ceiling_deg)",
        "max(lim.growth * b_std, lim.std_floor_deg)")),
    _m("ringing-06", RG, "partial windows judged (a transient's first seconds)",
       ("if span < FULL_WINDOW * lim.window_s:", "if span < 0.0:")),
    _m("ringing-07", RG, "mission tilt: vertical acceleration with the wrong sign (NED)",
       ("np.maximum(gravity_m_s2 - acc[:, 2], 1e-3)",
        "np.maximum(gravity_m_s2 + acc[:, 2], 1e-3)")),
    _m("ringing-08", RG, "mission refused only past the tilt limit itself (margin skipped)",
       ("need > limits.max_tilt_deg - TILT_MARGIN_DEG:", "need > limits.max_tilt_deg:")),
    # ------------------------------------------------------------------ attitude_flights.py
    _m("attitude_flights-01", AF, "a span starts one setpoint before its gap ends",
       ("starts = np.concatenate(([0], breaks + 1))", "starts = np.concatenate(([0], breaks))")),
    _m("attitude_flights-02", AF, "fit_percent: spread not taken about the mean",
       ("spread = np.linalg.norm(m[ok] - m[ok].mean())", "spread = np.linalg.norm(m[ok])")),
    _m("attitude_flights-03", AF, "fit_percent scores an unexcited signal (min_std ignored)",
       ("if spread <= 1e-12 or np.std(m[ok]) <= min_std:", "if spread <= 1e-12:")),
    _m("attitude_flights-04", AF, "pitch rate RMS from the roll column",
       ('"pitch_rate_rms": float(np.sqrt(np.mean(rates[:, 1] ** 2)))',
        '"pitch_rate_rms": float(np.sqrt(np.mean(rates[:, 0] ** 2)))')),
    _m("attitude_flights-05", AF, "angles interpolated without unwrapping (yaw across +-pi)",
       ("    if angular:\n        v = np.unwrap(v, axis=0)\n", "")),
    _m("attitude_flights-06", AF, "replay starts level (the flight's roll and pitch ignored)",
       ("    model.x[6:10] = euler321_to_quaternion(np.asarray(e0, dtype=float)[None, :])[0]\n",
        "")),
    _m("attitude_flights-07", AF, "replay starts without the flight's body rates",
       ("    model.x[10:13] = w0\n", "")),
    # ------------------------------------------------------------------ px4_ready.py (issue 19)
    _m("px4_ready-01", PR, "image bound (sqrt(1 + P) + 1)^2: I allowed past any law",
       ("g = math.sqrt(1.0 + p) - 1.0", "g = math.sqrt(1.0 + p) + 1.0")),
    _m("px4_ready-02", PR, "feasibility check ignores the phase-margin limit",
       ("    return k <= margin_limit(row, kmax, p, i)\n", "    return True\n")),
    _m("px4_ready-03", PR, "margin table read with physical P, I (unit not converted)",
       ("    pp = p / row[R_UNIT]\n    ii = i / row[R_UNIT]", "    pp = p\n    ii = i")),
    _m("px4_ready-04", PR, "margin limit without its 3 % safety",
       ("return MARGIN_SAFETY * math.exp(lk)", "return math.exp(lk)")),
    _m("px4_ready-05", PR, "forward mapping takes the smaller root K",
       ("k = (a + math.sqrt(disc)) / (2.0 * p) if disc",
        "k = (a - math.sqrt(disc)) / (2.0 * p) if disc")),
    _m("px4_ready-06", PR, "x/y shared minimizer from x alone (y's estimate ignored)",
       ("ay[r, c] * theta[off + 3 + c]", "ay[r, c] * theta[off + c]")),
    _m("px4_ready-07", PR, "inverse mapping's small root from b - root (hypothesis's cancellation)",
       ("x2 = i * k / ((1.0 + p) * x1) if x1 != 0.0 else (b - root) / (2.0 * (1.0 + p))",
        "x2 = (b - root) / (2.0 * (1.0 + p))")),
    # ------------------------------------------------------------------ learning_supervisor.py
    _m("learning_supervisor-01", SV, "gain bound the smaller of relative and absolute",
       ("self.bound = np.maximum(limits.gain_rel * a0, limits.gain_abs)",
        "self.bound = np.minimum(limits.gain_rel * a0, limits.gain_abs)")),
    _m("learning_supervisor-02", SV, "a P or damping gain reaching zero is not a sign change",
       ("self.sign_kept & (th * self.theta0 <= 0.0)", "self.sign_kept & (th * self.theta0 < 0.0)")),
    _m("learning_supervisor-03", SV, "k_p2's sign not kept (only k_p1's)",
       ("self.sign_kept = np.array([j < 2 and", "self.sign_kept = np.array([j < 1 and")),
    _m("learning_supervisor-04", SV, "gain rate from the start gains, not the previous tick",
       ("rate = np.abs(th - self._prev[1]) / dt", "rate = np.abs(th - self.theta0) / dt")),
    _m("learning_supervisor-05", SV, "watchdog gap from the first setpoint, not the previous",
       ("        self.last_setpoint_t = t_s\n",
        "        self.last_setpoint_t = self.last_setpoint_t if self.last_setpoint_t is not None "
        "else t_s\n")),
    _m("learning_supervisor-06", SV, "a non-finite estimate age passes the watchdog",
       ("if not math.isfinite(estimate_age_s) or estimate_age_s > lim.max_estimate_age_s:",
        "if estimate_age_s > lim.max_estimate_age_s:")),
    # ------------------------------------------------------------------ inflight_learning.py
    _m("inflight_learning-01", IL, "no anti-windup on x and y",
       ("        hold = [tilted and push[i] * f[i] > 0.0 for i in range(2)]",
        "        hold = [False, False]")),
    _m("inflight_learning-02", IL, "x and y integrals held even while they unwind",
       ("        hold = [tilted and push[i] * f[i] > 0.0 for i in range(2)]",
        "        hold = [tilted for i in range(2)]")),
    _m("inflight_learning-03", IL, "z held at the high thrust limit whichever way it pushes",
       ("        hold.append((high and push[2] < 0.0) or (low and push[2] > 0.0))",
        "        hold.append(high or (low and push[2] > 0.0))")),
    _m("inflight_learning-04", IL, "the Hold's hover thrust not corrected for tilt",
       ("    t = np.asarray(thrust, dtype=float) * np.asarray(cos_tilt, dtype=float)",
        "    t = np.asarray(thrust, dtype=float)")),
    _m("inflight_learning-05", IL, "the Hold's hover thrust not corrected for acceleration",
       ("    return float(np.mean(t)) / (1.0 + a_up / float(gravity_m_s2))",
        "    return float(np.mean(t))")),
    _m("inflight_learning-06", IL, "the thrust scale ignores the measured hover (always 0.5)",
       ("        thrust = self.hover * thrust_n / (self.mass * self.g)",
        "        thrust = 0.5 * thrust_n / (self.mass * self.g)")),
    _m("inflight_learning-07", IL, "--learn-hover parameter measures the Hold all the same",
       ("        if not self.config.measure_hover:\n            return\n",
        "        if False:\n            return\n")),
    _m("inflight_learning-08", IL, "the flight's prior centred on zero, not on the start gains",
       ('np.linalg.solve(np.diag(rt) + lp["info"], rt * self.theta0[i] - lp["beta"])',
        'np.linalg.solve(np.diag(rt) + lp["info"], -lp["beta"])')),
    _m("inflight_learning-10", IL, "the swing factor not applied to the gains",
       ("                theta[:2] *= self.swing.factor[:, None]\n", "")),
    _m("inflight_learning-11", IL, "the swing monitor armed in the transfer too",
       ("                                              self.phase == \"mission\"):",
        "                                              True):")),
    _m("inflight_learning-09", IL, "the retrospective cost without the applied input u_f",
       ("lp[\"beta\"] += w * (f0[:3] * (z[i] - f0[3]) + 4.0 * fm[:3] * (z[i] - fm[3])\n"
        "                               + f1[:3] * (z[i] - f1[3]))",
        "lp[\"beta\"] += w * (f0[:3] * z[i] + 4.0 * fm[:3] * z[i]\n"
        "                               + f1[:3] * z[i])")),
    # ------------------------------------------------------------------ identification/fits.py
    _m("fits-01", FT, "delay shift: interpolation weights swapped",
       ("out[a:b] = (1.0 - frac) * cur + frac * prev",
        "out[a:b] = frac * cur + (1.0 - frac) * prev")),
    _m("fits-02", FT, "delay shift one whole sample short",
       ("np.repeat(seg[:1], m + 1, axis=0)", "np.repeat(seg[:1], m, axis=0)")),
    _m("fits-03", FT, "rotation fit: the command not demeaned per block (trim torque kept)",
       ("out[..., 0] = ss - s1 * s1 / n", "out[..., 0] = ss")),
    _m("fits-04", FT, "rotation fit: the damping regressor enters as +w",
       ("out[..., 1] = -(sw - s1 * w1 / n)", "out[..., 1] = sw - s1 * w1 / n")),
    # ------------------------------------------------------------------ flight/swing_monitor.py
    _m("swing_monitor-01", SW, "biquad feedback with the wrong sign",
       ("z[0] = b1 * x - a1 * y + z[1]", "z[0] = b1 * x + a1 * y + z[1]")),
    _m("swing_monitor-02", SW, "one undamped half cycle is enough (not a full period)",
       ("all(h[k + 1] >= lim.undamped_ratio * h[k] for k in (0, 1))",
        "all(h[k + 1] >= lim.undamped_ratio * h[k] for k in (1,))")),
    _m("swing_monitor-03", SW, "half cycles begun before the mission count",
       ("            if self._began_armed[i]:", "            if True:")),
    _m("swing_monitor-04", SW, "the factor jumps to its target",
       ("self.factor += np.clip(self.target - self.factor, -step, step)",
        "self.factor = self.target.copy()")),
    _m("swing_monitor-05", SW, "no floor",
       ("self.target[i] = max(self.target[i] * lim.step, lim.floor)",
        "self.target[i] = self.target[i] * lim.step")),
    _m("swing_monitor-06", SW, "no hold between back-offs",
       ("and t_s - self._last_backoff[i] >= lim.hold_s", "")),
    _m("swing_monitor-07", SW, "a decaying swing counts as undamped (ratio test dropped)",
       ("peak > lim.amplitude_m and undamped", "peak > lim.amplitude_m")),
    _m("swing_monitor-08", SW, "a transient after a quiet spell counts (size of the two before)",
       ("min(h[:2]) > 0.5 * lim.amplitude_m\n                    and ", "")),
    _m("swing_monitor-09", SW, "missed ticks not filled in (one filter sample a tick)",
       ("n = max(min(int(round(max(dt_s, 0.0) * self.rate_hz)),", "n = max(min(1,")),
]


# --------------------------------------------------------------------------- the run
@dataclass
class Tree:
    """A private copy of the project for one worker."""

    root: Path
    tests: list[str] = field(default_factory=list)


def _copy_tree(src: Path, dst: Path, rev: str | None, overlay: list[str]) -> None:
    """``src`` at git revision ``rev`` (``git archive``, read-only), or its working tree when
    ``rev`` is None; then the working tree's files matching ``overlay`` (globs) on top."""
    if rev:
        dst.mkdir(parents=True)
        archive = subprocess.run(["git", "-C", str(src), "archive", "--format=tar", rev],
                                 check=True, capture_output=True).stdout
        with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
            tar.extractall(dst, filter="data")
    else:
        ignore = shutil.ignore_patterns(".git", "__pycache__", ".pytest_cache", ".hypothesis",
                                        ".ruff_cache", "*.egg-info", "logs", "*.nbi", "*.nbc",
                                        "_*_aot.*")
        shutil.copytree(src, dst, ignore=ignore)
    for pattern in overlay:
        for f in src.glob(pattern):
            (dst / f.relative_to(src)).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(f, dst / f.relative_to(src))
    (dst / "logs").mkdir(exist_ok=True)


def _pytest(tree: Path, files: list[str], timeout_s: float) -> tuple[str, str, float]:
    """('pass' | 'fail' | 'timeout', first failing test or '', seconds)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST")}
    env["PYTHONPATH"] = str(tree)
    env["RCAC_COMPANION_LOGS"] = str(tree / "logs")
    env["RCAC_COMPANION_JIT"] = "1"  # the mutated kernels, never precompiled ones (sim/aot.py)
    shutil.rmtree(tree / ".hypothesis", ignore_errors=True)
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-rfE", "-p", "no:cacheprovider",
           "-m", "not slow", *[f"tests/{f}" for f in files]]
    t0 = time.monotonic()
    try:
        res = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True,
                             timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return "timeout", "", time.monotonic() - t0
    dt = time.monotonic() - t0
    if res.returncode == 0:
        return "pass", "", dt
    m = re.search(r"^(?:FAILED|ERROR) (\S+)", res.stdout, re.M)
    return "fail", m.group(1) if m else f"pytest exit {res.returncode}", dt


def _stems(tree: Path, stems) -> list[Path]:
    return [p for pkg in ("rcac_companion", "sim") for p in (tree / pkg).rglob("*.nb[ic]")
            if p.parent.name == "__pycache__" and p.name.split(".", 1)[0] in stems]


def _apply(text: str, mutant: Mutant) -> str:
    for old, new in mutant.edits:
        n = text.count(old)
        if n != 1:
            raise ValueError(f"{mutant.ident}: original snippet found {n} times in "
                             f"{mutant.path}: {old[:60]!r}")
        text = text.replace(old, new)
    return text


def run_mutant(tree: Tree, mutant: Mutant, timeout_s: float, only_files=None) -> dict:
    path = tree.root / source_path(lambda p: (tree.root / p).exists(), mutant.path)
    original = path.read_bytes()
    stat = path.stat()
    module = MODULE_OF[mutant.path]
    stems = NUMBA_STEMS.get(module, ())
    cache = Path(tempfile.mkdtemp(prefix="nbcache-"))
    saved = _stems(tree.root, stems)
    kept = {}  # cache file -> its copy
    for i, p in enumerate(saved):
        kept[p] = cache / f"{i}_{p.name}"
        shutil.copy2(p, kept[p])
    try:
        path.write_text(_apply(original.decode(), mutant))
        for p in _stems(tree.root, stems):
            p.unlink()
        files = [f for f in (only_files or SUBSETS[module]) if f in tree.tests]
        outcome, killer, seconds = _pytest(tree.root, files, timeout_s)
    finally:
        path.write_bytes(original)
        os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns))
        for p in _stems(tree.root, stems):
            p.unlink()
        for p, copy in kept.items():
            shutil.copy2(copy, p)
        shutil.rmtree(cache, ignore_errors=True)
    status = "survived" if outcome == "pass" else "killed"
    return {"id": mutant.ident, "module": module, "description": mutant.description,
            "status": status, "how": outcome, "killed_by": killer,
            "equivalent": mutant.equivalent, "seconds": round(seconds, 1)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--source", default=str(ROOT), help="tree to copy (default: this one)")
    ap.add_argument("--rev", help="run on this git revision of --source (source and tests, "
                    "git archive); default: its working tree")
    ap.add_argument("--overlay", nargs="*", default=[], metavar="GLOB",
                    help="working-tree files put over the revision (e.g. 'tests/test_pinned_*.py')")
    ap.add_argument("--label", help="name of this run in the report (default: the revision)")
    ap.add_argument("--module", help="only this module's mutants (e.g. controller)")
    ap.add_argument("--only", help="comma-separated mutant ids")
    ap.add_argument("--files", help="comma-separated test files instead of the subsets")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--timeout", type=float, default=600.0, help="per mutant [s]")
    ap.add_argument("--shared", action="store_true", help="put ../shared beside the copies")
    ap.add_argument("--out", help="results JSON")
    ap.add_argument("--assume-killed", metavar="JSON",
                    help="take the mutants killed in this earlier run (with a subset of "
                         "today's tests) as killed without running them again")
    ap.add_argument("--list", action="store_true")
    ap.add_argument("--check", action="store_true", help="only check every mutant applies")
    ap.add_argument("--report", nargs="+", metavar="JSON",
                    help="markdown table from results (before [after])")
    args = ap.parse_args(argv)

    if args.report:
        print(report([json.loads(Path(p).read_text()) for p in args.report]))
        return 0
    mutants = MUTANTS
    if args.module:
        mutants = [m for m in mutants if MODULE_OF[m.path] == args.module]
    if args.only:
        wanted = set(args.only.split(","))
        mutants = [m for m in mutants if m.ident in wanted]
    src = Path(args.source)
    for m in mutants:  # every original matches exactly once
        if args.rev:
            in_rev = source_path(lambda p: subprocess.run(
                ["git", "-C", str(src), "cat-file", "-e", f"{args.rev}:{p}"],
                capture_output=True).returncode == 0, m.path)
            text = subprocess.run(["git", "-C", str(src), "show", f"{args.rev}:{in_rev}"],
                                  check=True, capture_output=True, text=True).stdout
        else:
            text = (src / m.path).read_text()
        mutated = _apply(text, m)
        if m.path.endswith(".py"):  # a mutant that does not compile would count as killed
            try:
                compile(mutated, m.path, "exec")
            except SyntaxError as exc:
                raise SystemExit(f"{m.ident}: the mutated {m.path} does not compile: "
                                 f"{exc}") from None
    if args.list or args.check:
        for m in mutants:
            eq = f"  [equivalent: {m.equivalent}]" if m.equivalent else ""
            print(f"{m.ident:20s} {m.path:36s} {m.description}{eq}")
        print(f"{len(mutants)} mutants apply cleanly")
        return 0

    only = args.files.split(",") if args.files else None
    base = Path(tempfile.mkdtemp(prefix="rcac-mutation-"))
    try:
        return _run(args, mutants, src, only, base)
    finally:
        shutil.rmtree(base, ignore_errors=True)


def _run(args, mutants: list[Mutant], src: Path, only, base: Path) -> int:
    """Warm one copy per worker, then every mutant; results to ``args.out``."""
    if args.shared:
        os.symlink(src.parent / "shared", base / "shared")
    trees: queue.Queue[Tree] = queue.Queue()
    t_start = time.monotonic()
    for w in range(max(1, args.workers)):
        root = base / f"w{w}"
        _copy_tree(src, root, args.rev, args.overlay)
        tree = Tree(root, sorted(p.name for p in (root / "tests").glob("test_*.py")))
        files = sorted({f for m in mutants for f in (only or SUBSETS[MODULE_OF[m.path]])
                        if f in tree.tests})
        outcome, killer, seconds = _pytest(root, files, 3 * args.timeout)  # warm the caches
        print(f"worker {w}: unmutated subset {outcome} in {seconds:.0f} s {killer}", flush=True)
        if outcome != "pass":
            print("the unmutated tests must pass first", file=sys.stderr)
            return 1
        trees.put(tree)

    def one(m: Mutant) -> dict:
        tree = trees.get()
        try:
            return run_mutant(tree, m, args.timeout, only)
        finally:
            trees.put(tree)

    results, carried = [], {}
    if args.assume_killed:
        carried = {r["id"]: dict(r, how="carried", seconds=0.0) for r in json.loads(
            Path(args.assume_killed).read_text())["results"] if r["status"] == "killed"}
        results = [carried[m.ident] for m in mutants if m.ident in carried]
        mutants = [m for m in mutants if m.ident not in carried]
    with concurrent.futures.ThreadPoolExecutor(max(1, args.workers)) as pool:
        for r in pool.map(one, mutants):
            results.append(r)
            print(f"{r['id']:20s} {r['status']:8s} {r['seconds']:6.1f} s  {r['killed_by']}",
                  flush=True)
    label = args.label or (args.rev or "working tree") + (" + overlay" if args.overlay else "")
    doc = {"label": label, "rev": args.rev, "overlay": args.overlay, "source": str(src),
           "shared": args.shared, "seconds": round(time.monotonic() - t_start),
           "workers": args.workers, "results": results}
    if args.out:
        Path(args.out).write_text(json.dumps(doc, indent=1))
    print(report([doc]))
    return 0


def report(docs: list[dict]) -> str:
    """Per module: mutants, equivalent, non-equivalent killed per results file, survivors."""
    known = {m.ident: m.equivalent for m in MUTANTS}  # today's verdicts on equivalence
    docs = [dict(d, results=[dict(r, equivalent=known.get(r["id"], r["equivalent"]))
                             for r in d["results"]]) for d in docs]
    modules = list(dict.fromkeys(r["module"] for d in docs for r in d["results"]))
    head = "| module | mutants | equivalent | " + " | ".join(
        f"killed ({d['label']})" for d in docs) + " | survivors (last) |"
    lines = [head, "|" + "---|" * (4 + len(docs))]
    for mod in modules:
        cells, survivors = [], []
        rows = None
        for d in docs:
            rs = [r for r in d["results"] if r["module"] == mod]
            by_id = {r["id"]: r for r in rs}
            rows = rows or by_id
            rows.update(by_id)
            live = [r for r in rs if not r["equivalent"]]
            killed = sum(r["status"] == "killed" for r in live)
            cells.append(f"{killed}/{len(live)} ({100 * killed / len(live):.0f}%)" if live
                         else "not run")
            survivors = [r["id"] for r in live if r["status"] == "survived"]
        eq = sum(1 for r in rows.values() if r["equivalent"])
        lines.append(f"| {mod} | {len(rows)} | {eq} | " + " | ".join(cells)
                     + f" | {', '.join(survivors) or '-'} |")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
