"""The gains file: round trip, validation on load."""

import numpy as np
import pytest

from rcac_companion.errors import GainsFileError
from rcac_companion.gains import GainSet, load_gains, save_gains


def sample():
    return GainSet(np.arange(18, dtype=float).reshape(6, 3) / 7.0,
                   {"mission": {"name": "helix"}, "duration_s": 100.0, "skip": None},
                   {"rms_last_20s": {"x": 0.01}})


def test_round_trip_is_exact(tmp_path):
    path = save_gains(sample(), tmp_path / "sub" / "g.toml")
    back = load_gains(path)
    np.testing.assert_array_equal(back.values, sample().values)
    assert back.provenance == {"mission": {"name": "helix"}, "duration_s": 100.0}
    assert back.final_errors["rms_last_20s"]["x"] == 0.01
    assert not list((tmp_path / "sub").glob(".*tmp"))  # atomic write leaves nothing behind
    import os
    import stat

    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask  # not mkstemp's 0600


def test_non_finite_gains_are_refused_when_built():
    v = np.zeros((6, 3))
    v[2, 1] = np.nan
    with pytest.raises(GainsFileError, match=r"non-finite: z\[1\]"):
        GainSet(v)


@pytest.mark.parametrize("edit, match", [
    (lambda s: s.replace("x     = [", "x = [inf, ", 1), "expected 3 numbers"),
    (lambda s: s.replace('units = "SI"', 'units = "PX4"'), "gains must be in SI units"),
    (lambda s: s.replace('format = "rcac-companion/gains/1"', 'format = "other"'), "format"),
    (lambda s: "\n".join(ln for ln in s.splitlines() if not ln.startswith("yaw ")),
     "missing key 'yaw'"),
    (lambda s: s.replace("[gains]", "[gains]\nthrottle = [1.0, 2.0, 3.0]"), "unknown key"),
    (lambda s: s.replace("[gains]", "[gains", 1), "not valid TOML"),
])
def test_malformed_gains_files_are_refused(tmp_path, edit, match):
    path = save_gains(sample(), tmp_path / "g.toml")
    path.write_text(edit(path.read_text()))
    with pytest.raises(GainsFileError, match=match):
        load_gains(path)


def test_nan_literal_is_refused(tmp_path):
    path = save_gains(sample(), tmp_path / "g.toml")
    text = path.read_text()
    start = text.index("\nx ")
    end = text.index("\n", start + 1)
    path.write_text(text[:start] + "\nx = [nan, 1.0, 2.0]" + text[end:])
    with pytest.raises(GainsFileError, match="x: expected finite numbers, found nan"):
        load_gains(path)
