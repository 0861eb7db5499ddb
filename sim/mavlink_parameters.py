"""The MAVLink parameter protocol as PX4 v1.15 serves it, over the simulated vehicle's table.

Source: PX4 ``src/modules/mavlink/mavlink_parameters.cpp`` (MavlinkParametersManager), checked
against the recorded PX4 v1.15.2 SITL session (``../shared/data/px4-sitl/``).

- **Table**: the PX4 parameters of :mod:`sim.px4_parameters` with the airframe's values; index
  = position in the list sorted by name (C ``strcmp`` order, as PX4's compiled table),
  ``param_count`` = table size. REAL32 values are stored as float32 (what is read back is the
  float32 nearest to what was sent); INT32 values travel **byte-wise** in the float field of
  PARAM_VALUE / PARAM_SET (PX4's MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE).
- **PARAM_REQUEST_LIST**: ``_HASH_CHECK`` (UINT32, index -1 = 65535 on the wire, a CRC32 of
  names and values) first, then every parameter in index order, at most 20 per call of
  :meth:`ParameterServer.pending` (PX4 sends up to 20 per MAVLink loop iteration on UDP).
- **PARAM_REQUEST_READ** by name (index -1) or index: one PARAM_VALUE; an unknown name or an
  index out of range gets no answer at all; ``_HASH_CHECK`` by name gets the hash.
- **PARAM_SET**: an unknown name or a type that is not the parameter's gets no answer (PX4
  only logs to its console); otherwise the value is stored and echoed. Like PX4, a NaN or
  infinite REAL32 is stored and echoed as it is (PX4 does not check; the simulated cascade
  keeps flying with the last finite value, see :class:`sim.mavlink_vehicle.SimulatedVehicle`).
- Fault injection: parameters named in ``refuse`` are not changed by PARAM_SET; the old
  value is echoed, so a client sees its write not take.
"""

from __future__ import annotations

import math
import struct
import zlib

import numpy as np
from pymavlink.dialects.v20 import development as mavlink

from sim.px4_parameters import PX4_PARAMETERS

REAL32, INT32, UINT32 = (mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_INT32,
                         mavlink.MAV_PARAM_TYPE_UINT32)
HASH_CHECK = "_HASH_CHECK"
LIST_BURST = 20


def encode_int32(value: int) -> float:
    """An INT32 as PX4 sends it: its four bytes read as a float32."""
    return struct.unpack("<f", struct.pack("<i", int(value)))[0]


def decode_int32(field: float) -> int:
    """The INT32 carried byte-wise in a float field."""
    return struct.unpack("<i", struct.pack("<f", field))[0]


def encode_uint32(value: int) -> float:
    return struct.unpack("<f", struct.pack("<I", int(value) & 0xFFFFFFFF))[0]


def param_id(raw) -> str:
    """A PARAM_* message's id as text (pymavlink gives str or bytes; NUL padded)."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.split("\x00", 1)[0]


class ParameterTable:
    """Name -> value of the vehicle's PX4 parameters, in PX4's index order.

    Args:
        overrides: airframe values over the PX4 defaults (name -> value).
        extra: parameters outside the PX4 table, name -> (value, "REAL32" | "INT32"): the
            airframe's control allocation (CA_*), which the vehicle reports but the
            simulated cascade takes from the profile.
    """

    def __init__(self, overrides: dict[str, float] | None = None,
                 extra: dict[str, tuple[float, str]] | None = None) -> None:
        values = {name: p.default for name, p in PX4_PARAMETERS.items()}
        kinds = {name: p.mav_type for name, p in PX4_PARAMETERS.items()}
        for name, value in (overrides or {}).items():
            if name not in values:
                raise ValueError(f"unknown PX4 parameter {name!r}")
            values[name] = value
        for name, (value, kind) in (extra or {}).items():
            values[name], kinds[name] = value, kind
        self.names = sorted(values, key=lambda n: n.encode("ascii"))
        self.index = {n: i for i, n in enumerate(self.names)}
        self.types = {n: INT32 if kinds[n] == "INT32" else REAL32 for n in self.names}
        self.values: dict[str, float | int] = {n: self._store(n, values[n]) for n in self.names}

    def _store(self, name: str, value: float) -> float | int:
        if self.types[name] == INT32:
            return int(value)
        return float(np.float32(value))

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, name: str) -> float | int:
        return self.values[name]

    def set(self, name: str, value: float) -> None:
        self.values[name] = self._store(name, value)

    def as_dict(self) -> dict[str, float]:
        return {n: float(v) for n, v in self.values.items()}

    def wire_value(self, name: str) -> float:
        """The float field of a PARAM_VALUE for ``name`` (INT32 byte-wise)."""
        v = self.values[name]
        return encode_int32(v) if self.types[name] == INT32 else v

    def hash(self) -> int:
        """CRC32 over names and values: changes whenever a value changes (PX4's _HASH_CHECK
        lets a ground station keep a cached copy)."""
        crc = 0
        for n in self.names:
            crc = zlib.crc32(n.encode("ascii"), crc)
            crc = zlib.crc32(struct.pack("<f", self.wire_value(n)), crc)
        return crc


class ParameterServer:
    """Answers the parameter protocol for one vehicle over its table.

    Args:
        table: the parameters.
        refuse: names whose PARAM_SET is refused (fault injection).
        on_change: called with ``(name, value)`` after a value changed.
    """

    def __init__(self, table: ParameterTable, refuse: tuple[str, ...] = (),
                 on_change=None) -> None:
        self.table = table
        self.refuse = set(refuse)
        self.on_change = on_change
        self._lists: dict[str, list[str]] = {}  # per link: names still to send
        self.sets_refused = 0

    def value_message(self, name: str):
        t = self.table
        if name == HASH_CHECK:
            return mavlink.MAVLink_param_value_message(HASH_CHECK.encode(),
                                                       encode_uint32(t.hash()), UINT32, len(t),
                                                       65535)
        return mavlink.MAVLink_param_value_message(name.encode(), t.wire_value(name),
                                                   t.types[name], len(t), t.index[name])

    def request_list(self, link: str) -> None:
        """Start (or restart) sending the whole list on ``link``."""
        self._lists[link] = [HASH_CHECK, *self.table.names]

    def pending(self, link: str) -> list:
        """The next burst of PARAM_VALUE messages of a running list on ``link``."""
        queue = self._lists.get(link)
        if not queue:
            return []
        burst, self._lists[link] = queue[:LIST_BURST], queue[LIST_BURST:]
        return [self.value_message(n) for n in burst]

    def request_read(self, msg) -> list:
        name = param_id(msg.param_id)
        if msg.param_index >= 0:
            if msg.param_index >= len(self.table):
                return []
            return [self.value_message(self.table.names[msg.param_index])]
        if name == HASH_CHECK or name in self.table.index:
            return [self.value_message(name)]
        return []

    def set(self, msg) -> list:
        """Handle a PARAM_SET; returns the PARAM_VALUE to echo (none if PX4 would not)."""
        name = param_id(msg.param_id)
        if name == HASH_CHECK:
            for link in self._lists:
                self._lists[link] = []  # PX4: setting the hash stops a running list
            return []
        t = self.table
        if name not in t.index or msg.param_type != t.types[name]:
            return []
        value = decode_int32(msg.param_value) if t.types[name] == INT32 else msg.param_value
        if name in self.refuse:
            self.sets_refused += 1
            return [self.value_message(name)]
        old = t[name]
        t.set(name, value)
        changed = t[name] != old and not (isinstance(old, float) and math.isnan(old)
                                          and math.isnan(t[name]))
        if changed and self.on_change is not None:
            self.on_change(name, t[name])
        return [self.value_message(name)]
