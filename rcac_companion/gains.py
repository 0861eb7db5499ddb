"""The gains file: 18 P-PI gains in SI units with their provenance (TOML).

    format = "rcac-companion/gains/1"
    units = "SI"

    [gains]                     # [k_p1, k_p2, k_i] per loop
    x = [0.80, 1.53, -0.005]
    ...
    [gain_units]                # what each number means (informational)
    [provenance]                # mission, duration, step, hyperparameters and their reading,
                                # vehicle, controller options, software version, time
    [final_errors]              # RMS over the last 20 s of the learning run

A file is validated on load: the format tag, ``units = "SI"``, all six loops with three
finite numbers each, each within the sane bound below, nothing else in ``[gains]``. Anything
else is a :class:`GainsFileError` naming the file and the key. Values in ``[provenance]`` are
kept as read.

Sane bound: every gain, in SI units, has ``|k| <= MAX_ABS_GAIN = 1e4`` (outer loops: k_p1
[1/s], k_p2 [N/(m/s)], k_i [N/m]; inner loops: k_p1 [1/s], k_p2 [N m/(rad/s)], k_i
[N m/rad]). The learned gains measured (both missions, presets default and paper) are at
most 4.5 in magnitude; the largest PX4 range in these units on the 2.06-kg x500 ends at about
120 (MPC_XY_VEL_I_ACC 60 (m/s^2)/m). 1e4 leaves two orders of magnitude of headroom over that
and refuses, before any work, what no multirotor loop can use (an outer k_p2 of 1e4 N/(m/s)
on 2 kg is a 5000-rad/s velocity loop) and what overflows downstream (1e300 gave ``nan`` and
``inf`` PX4 parameters). :class:`GainSet` checks the same bound, so a learning run whose
gains leave it writes no file.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rcac_companion.errors import GainsFileError
from sim.toml_fields import REQUIRED, Fields, read_toml

LOOPS: tuple[str, ...] = ("x", "y", "z", "roll", "pitch", "yaw")
"""The six loops in the order used everywhere (gains files, arrays, plots)."""
OUTER_LOOPS = LOOPS[:3]
INNER_LOOPS = LOOPS[3:]
GAIN_NAMES: tuple[str, ...] = ("k_p1", "k_p2", "k_i")

FORMAT = "rcac-companion/gains/1"
MAX_ABS_GAIN = 1e4
"""Largest |gain| accepted, in SI units (see the module docstring)."""
GAIN_NAMES = ("k_p1", "k_p2", "k_i")
GAIN_UNITS = {
    "outer": {
        "k_p1": "1/s inside e_v; N/m in the direct term k_p1 e",
        "k_p2": "N/(m/s)",
        "k_i": "N/m (on int e_v, in N/(m s) x s)",
    },
    "inner": {
        "k_p1": "1/s inside e_v; N m/rad in the direct term k_p1 e",
        "k_p2": "N m/(rad/s)",
        "k_i": "N m/rad (on int e_v)",
    },
}


@dataclass(frozen=True)
class GainSet:
    """18 gains, rows x, y, z, roll, pitch, yaw; columns [k_p1, k_p2, k_i]; SI units.

    Attributes:
        values: (6, 3) array.
        provenance: where they came from (free-form plain data).
        final_errors: RMS errors of the run that produced them (plain data).
    """

    values: np.ndarray
    provenance: dict = field(default_factory=dict)
    final_errors: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        v = np.asarray(self.values, dtype=float)
        if v.shape != (6, 3):
            raise GainsFileError(f"gains must be 6 loops x 3 gains, got shape {v.shape}")
        bad = [f"{LOOPS[i]}[{j}]" for i, j in zip(*np.nonzero(~np.isfinite(v)))]
        if bad:
            raise GainsFileError(f"gains must be finite; non-finite: {', '.join(bad)}")
        big = _out_of_bounds(v)
        if big:
            raise GainsFileError(f"gains must lie within |k| <= {MAX_ABS_GAIN:g} (SI units); "
                                 f"{big}")
        object.__setattr__(self, "values", v)

    def as_dict(self) -> dict[str, list[float]]:
        return {loop: [float(g) for g in self.values[i]] for i, loop in enumerate(LOOPS)}


def save_gains(gains: GainSet, path: Path) -> Path:
    """Write a gains file atomically (a partial file is never left behind)."""
    import tomli_w  # here: the install compiles the kernels that import this module without it

    lines = [
        "# rcac-companion gains file: 18 P-PI gains [k_p1, k_p2, k_i] per loop, SI units.",
        f'format = "{FORMAT}"',
        'units = "SI"',
        "",
        "[gains]  # [k_p1, k_p2, k_i]",
    ]
    for loop, row in gains.as_dict().items():
        lines.append(f"{loop:<5} = [{', '.join(repr(v) for v in row)}]")
    rest = {
        "gain_units": GAIN_UNITS,
        "provenance": _tomlable(gains.provenance),
        "final_errors": _tomlable(gains.final_errors),
    }
    text = "\n".join(lines) + "\n\n" + tomli_w.dumps(rest)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp's 0600 would hide the file from other users
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def load_gains(path: Path) -> GainSet:
    """Read and validate a gains file; raises :class:`GainsFileError`."""
    path = Path(path)
    top = Fields(read_toml(path, GainsFileError), str(path), GainsFileError)
    fmt = top.string("format", REQUIRED)
    if fmt != FORMAT:
        raise GainsFileError(f"{path}: format {fmt!r} is not {FORMAT!r}")
    units = top.string("units", REQUIRED)
    if units != "SI":
        raise GainsFileError(f"{path}: units {units!r}: gains must be in SI units ('SI')")
    g = top.table_of("gains", REQUIRED)
    rows = [g.numbers(loop, REQUIRED, length=3) for loop in LOOPS]
    g.finish()
    big = _out_of_bounds(np.array(rows))
    if big:
        raise GainsFileError(f"{path}: [gains]: {big}: outside the sane bound |k| <= "
                             f"{MAX_ABS_GAIN:g} in SI units (rcac_companion/gains.py)")
    top.raw("gain_units")
    provenance = top.raw("provenance", {})
    final_errors = top.raw("final_errors", {})
    top.finish()
    return GainSet(np.array(rows), provenance, final_errors)


def _out_of_bounds(values: np.ndarray) -> str:
    """The gains beyond :data:`MAX_ABS_GAIN`, as ``"x k_p1 = 1e+300, ..."`` ('' if none)."""
    return ", ".join(f"{LOOPS[i]} {GAIN_NAMES[j]} = {values[i, j]:.6g}"
                     for i, j in zip(*np.nonzero(np.abs(values) > MAX_ABS_GAIN)))


def _tomlable(value):
    """Plain data TOML can hold: None dropped, numpy scalars and arrays converted."""
    if isinstance(value, dict):
        return {str(k): _tomlable(v) for k, v in value.items() if v is not None}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_tomlable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value
