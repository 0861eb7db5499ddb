"""Where the application keeps its files when the user does not say.

Everything goes under the logs folder: ``$RCAC_COMPANION_LOGS`` if set, else ``./logs`` of the
current directory (the project's ``logs/`` when run from a checkout). ``learn`` writes the
gains there and every later command reads them from there by default.
"""

from __future__ import annotations

import os
from pathlib import Path

LOGS_ENV = "RCAC_COMPANION_LOGS"


def logs_dir() -> Path:
    """The logs folder (not created here)."""
    return Path(os.environ.get(LOGS_ENV, "logs"))


def default_gains_path() -> Path:
    """The gains file that ``learn`` writes and later commands read by default."""
    return logs_dir() / "gains.toml"


def default_learning_plots_dir(mission_name: str) -> Path:
    """Where ``learn`` puts its figures for a mission."""
    return logs_dir() / "plots" / f"learn-{mission_name}"
