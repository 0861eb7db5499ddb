"""PX4 ULog topics saved as numpy arrays (``.npz`` extracts), read like the ULog they came from.

Format (as in ``../shared/data/px4-sitl/flights/NAME.npz``): one array per ``topic/field``
with the ULog's field names (``vehicle_local_position/x``, ``trajectory_setpoint/position[0]``,
...) and ``topic/timestamp_us`` (PX4 boot time [us]); the parameters beside it in
``NAME.params.json`` as ``{"initial": {NAME: value}, "changed": [[t_us, NAME, value], ...]}``.

:class:`UlogExtract` answers the part of pyulog's ``ULog`` interface that
:mod:`rcac_companion.records.ulog_reader` uses, so an extract becomes the same
:class:`~rcac_companion.records.flight_log.FlightLog` as the whole log would (no logged
messages, no version information: an extract has none).
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from rcac_companion.records.flight_log import FlightLog, FlightLogError


class UlogExtract:
    """An ``.npz`` extract with pyulog's ``ULog`` reading interface (the subset used here)."""

    def __init__(self, path: Path) -> None:
        try:
            with np.load(path, allow_pickle=False) as npz:
                arrays = {k: npz[k] for k in npz.files}
        except (OSError, ValueError) as exc:
            raise FlightLogError(f"{path}: not a readable .npz extract ({exc})") from None
        self.topics: dict[str, dict[str, np.ndarray]] = {}
        for key, value in arrays.items():
            topic, _, field = key.partition("/")
            if field:
                name = "timestamp" if field == "timestamp_us" else field
                self.topics.setdefault(topic, {})[name] = value
        stamps = [d["timestamp"][0] for d in self.topics.values()
                  if "timestamp" in d and len(d["timestamp"])]
        if not stamps:
            raise FlightLogError(f"{path}: no topic/timestamp_us arrays: not a ULog extract")
        self.start_timestamp = int(min(stamps))
        self.initial_parameters, self.changed_parameters = _parameters(path)
        self.msg_info_dict: dict = {}
        self.logged_messages: list = []
        self.dropouts: list = []
        self.has_data_appended = False
        self.file_corruption = False

    def get_dataset(self, name: str):
        if name not in self.topics:
            raise IndexError(name)  # as pyulog does for a topic not in the log
        return SimpleNamespace(data=self.topics[name])


def _parameters(path: Path) -> tuple[dict, list]:
    side = path.with_name(path.stem + ".params.json")
    if not side.is_file():
        return {}, []
    try:
        doc = json.loads(side.read_text(encoding="utf-8"))
        initial = {str(k): float(v) for k, v in doc.get("initial", {}).items()}
        changed = [(int(t), str(n), float(v)) for t, n, v in doc.get("changed", [])]
    except (OSError, UnicodeDecodeError, ValueError, TypeError, AttributeError) as exc:
        raise FlightLogError(f"{side}: not a readable parameter file ({exc})") from None
    return initial, changed


def read_extract(path: Path) -> FlightLog:
    """Read a ``.npz`` ULog extract (and its ``.params.json``) into a FlightLog."""
    from rcac_companion.records.ulog_reader import flight_log_from

    path = Path(path)
    return flight_log_from(path, UlogExtract(path), [], kind="ulog-extract")
