"""Shared fixtures. Learning runs are deterministic, so expensive ones are cached per session."""

from __future__ import annotations

import functools
from pathlib import Path

import pytest

SHARED_ULOG = Path(__file__).resolve().parents[2] / "shared" / "data" / "ulog"


@functools.cache
def learning_run(mission: str, preset: str = "default", duration_s: float = 100.0,
                 integrator: str = "dopri5", record_stages: bool = False):
    """A cached learning run (the same inputs always give the same run)."""
    from rcac_companion.learning.hyperparameters import load_hyperparameters
    from rcac_companion.learning.learn import ClosedLoop, simulate
    from rcac_companion.missions import load_mission
    from sim.vehicles import PAPER

    loop = ClosedLoop(load_mission(mission), load_hyperparameters(preset), PAPER)
    return simulate(loop, duration_s, integrator=integrator, record_stages=record_stages)


@pytest.fixture
def logs_tmp(tmp_path, monkeypatch):
    """Point the default logs folder at a temporary directory."""
    monkeypatch.setenv("RCAC_COMPANION_LOGS", str(tmp_path / "logs"))
    return tmp_path / "logs"


def pytest_collection_modifyitems(config, items):
    """Slow tests first, in their order: with several workers (pytest-xdist) the long ones
    start at once and the short ones fill the time around them, instead of a long test
    starting last and holding the suite up alone (a stable sort: the rest keep their order)."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)
