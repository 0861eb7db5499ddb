"""A small ULog writer: PX4's log file format, as pyulog and PX4's own tools read it.

Format (PX4 ``docs/en/dev_log/ulog_file_format.md``; the layout PX4 v1.15's logger writes, see
the real SITL log ``../shared/data/px4-sitl/offboard-attitude/session.ulg.gz``): all numbers
little-endian.

- **Header** (16 bytes): ``ULog`` 0x01 0x12 0x35, version 1, the logger's start time
  (uint64, microseconds of the vehicle's clock).
- Then messages, each ``uint16 size, uint8 type`` and ``size`` bytes of body:

  ===  =====================  ===========================================================
  B    flag bits              compat[8], incompat[8], appended offsets[3] (uint64): all 0
  I    information            ``uint8 key_len, key ("char[7] sys_name"), value``
  F    format                 ``name:type field;type[n] field;...`` (the first field is
                              ``uint64_t timestamp``; ``_padding0`` fields as PX4 pads)
  P    parameter              as I, key ``int32_t NAME`` or ``float NAME``: before the first
                              A (the values at the log's start), or later (a change)
  A    subscription           ``uint8 multi_id, uint16 msg_id, name``: opens the data section
  D    data                   ``uint16 msg_id`` then the fields packed as the format says,
                              without a padding field at the end (PX4 leaves it out)
  L    logged string          ``uint8 level ('0'..'7'), uint64 timestamp, text``
  S    sync                   the 8 magic bytes 2F 73 13 20 25 0C BB 12
  O    dropout                ``uint16 duration_ms``
  ===  =====================  ===========================================================

Definitions (B, I, F, P) come first: :class:`ULogWriter` takes them all when it is made
and writes them at once; subscriptions, data, parameter changes, strings and syncs follow in
the order they are written. Field types: the ULog basic types (``int8_t`` .. ``uint64_t``,
``float``, ``double``, ``bool``, ``char``); nested message types are not supported.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

MAGIC = b"ULog\x01\x12\x35"
VERSION = 1
SYNC_MAGIC = bytes((0x2F, 0x73, 0x13, 0x20, 0x25, 0x0C, 0xBB, 0x12))
TYPE_CODES = {"int8_t": "b", "uint8_t": "B", "int16_t": "h", "uint16_t": "H", "int32_t": "i",
              "uint32_t": "I", "int64_t": "q", "uint64_t": "Q", "float": "f", "double": "d",
              "bool": "?", "char": "c"}
LOG_LEVELS = {"emerg": 0, "alert": 1, "crit": 2, "err": 3, "warning": 4, "notice": 5,
              "info": 6, "debug": 7}


def message(kind: bytes, body: bytes) -> bytes:
    """One ULog message: its header (size, type) and body."""
    if len(body) > 0xFFFF:
        raise ValueError(f"ULog message {kind!r} of {len(body)} bytes is over 65535")
    return struct.pack("<HB", len(body), kind[0]) + body


def _key_value(key: str, value: bytes) -> bytes:
    k = key.encode("ascii")
    return struct.pack("<B", len(k)) + k + value


@dataclass(frozen=True)
class Field:
    """One field of a format: ``ftype`` (a ULog basic type), ``name``, ``count`` (1: a
    scalar, >1: an array ``type[count]``)."""

    ftype: str
    name: str
    count: int = 1

    def spec(self) -> str:
        return f"{self.ftype}[{self.count}] {self.name}" if self.count > 1 else \
            f"{self.ftype} {self.name}"


def parse_format(text: str) -> list[Field]:
    """Fields of a format body ``type name;type[n] name;...`` (as in an F message)."""
    fields = []
    for item in text.strip().strip(";").split(";"):
        item = item.strip()
        if not item:
            continue
        ftype, name = item.rsplit(" ", 1)
        count = 1
        if "[" in ftype:
            ftype, n = ftype[:-1].split("[")
            count = int(n)
        if ftype not in TYPE_CODES:
            raise ValueError(f"ULog field {item!r}: type {ftype!r} is not a basic type")
        fields.append(Field(ftype, name, count))
    return fields


class Format:
    """A message format and its packing.

    Args:
        name: the topic name (``sensor_combined``).
        fields: :class:`Field` list or a format body string; the first must be
            ``uint64_t timestamp``.

    :meth:`pack` takes the values of the non-padding fields in order, arrays flattened
    (``names`` lists them, ``[i]`` for array elements as pyulog names them); padding is zero.
    """

    def __init__(self, name: str, fields: Sequence[Field] | str) -> None:
        self.name = name
        self.fields = parse_format(fields) if isinstance(fields, str) else list(fields)
        if not self.fields or self.fields[0] != Field("uint64_t", "timestamp"):
            raise ValueError(f"ULog format {name!r}: the first field must be uint64_t timestamp")
        codes, self.names = "", []
        last = len(self.fields) - 1
        for i, f in enumerate(self.fields):
            if f.name.startswith("_padding"):
                if i < last:  # PX4 leaves out a padding at the end (pyulog expects that)
                    codes += f"{f.count}x"
                continue
            code = TYPE_CODES[f.ftype]
            if f.ftype == "char" and f.count > 1:
                codes += f"{f.count}s"
                self.names.append(f.name)
                continue
            codes += code * f.count
            self.names.extend([f.name] if f.count == 1 else
                              [f"{f.name}[{i}]" for i in range(f.count)])
        self.struct = struct.Struct("<" + codes)
        self.size = self.struct.size
        # a whole D message: header (size, 'D'), msg_id, then the fields
        self.data_struct = struct.Struct("<HBH" + codes)
        if self.size + 2 > 0xFFFF:
            raise ValueError(f"ULog format {name!r}: {self.size} bytes is too large")

    def definition(self) -> bytes:
        """The F message."""
        return message(b"F", (self.name + ":" + "".join(f.spec() + ";" for f in self.fields))
                       .encode("ascii"))

    def pack(self, values: Sequence) -> bytes:
        return self.struct.pack(*values)


def _parameter(name: str, value: int | float) -> bytes:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TypeError(f"parameter {name}: {value!r} is neither an int nor a float")
    if isinstance(value, int):
        return _key_value(f"int32_t {name}", struct.pack("<i", value))
    return _key_value(f"float {name}", struct.pack("<f", value))


def _info(key: str, value) -> bytes:
    """An I message: str -> ``char[n]``, int -> ``uint32_t`` (``int32_t`` if negative),
    float -> ``float``, or (type, value) for another type."""
    if isinstance(value, tuple):
        ftype, v = value
        return _key_value(f"{ftype} {key}", struct.pack("<" + TYPE_CODES[ftype], v))
    if isinstance(value, str):
        raw = value.encode("utf-8")
        return _key_value(f"char[{len(raw)}] {key}", raw)
    if isinstance(value, bool):
        return _key_value(f"bool {key}", struct.pack("<?", value))
    if isinstance(value, int):
        kind = "int32_t" if value < 0 else "uint32_t"
        return _key_value(f"{kind} {key}", struct.pack("<" + TYPE_CODES[kind], value))
    return _key_value(f"float {key}", struct.pack("<f", float(value)))


class ULogWriter:
    """Writes one ULog, streaming, to a binary file object or a path.

    Args:
        out: a path (opened, and closed by :meth:`close`) or a writable binary file.
        start_us: the logger's start time [us] (the header's timestamp).
        formats: the message formats (:class:`Format`, or name -> fields / format body).
        info: I messages, key -> value (see :func:`_info`: str, int, float or (type, value)).
        parameters: P messages, name -> int (``int32_t``) or float (``float``).

    Then :meth:`add_logged` for each topic instance before its first :meth:`data`.
    """

    def __init__(self, out: BinaryIO | Path | str, start_us: int,
                 formats: Iterable[Format] | dict[str, Sequence[Field] | str],
                 info: dict[str, object] | None = None,
                 parameters: dict[str, int | float] | None = None) -> None:
        if isinstance(formats, dict):
            formats = [Format(n, f) for n, f in formats.items()]
        self.formats = {f.name: f for f in formats}
        self._own = not hasattr(out, "write")
        self.file: BinaryIO = open(out, "wb") if self._own else out  # noqa: SIM115
        self.bytes_written = 0
        self._ids: dict[tuple[str, int], int] = {}
        self._id_format: dict[int, Format] = {}
        head = [MAGIC + struct.pack("<BQ", VERSION, int(start_us)),
                message(b"B", bytes(16) + struct.pack("<3Q", 0, 0, 0))]
        head += [message(b"I", _info(k, v)) for k, v in (info or {}).items()]
        head += [f.definition() for f in self.formats.values()]
        head += [message(b"P", _parameter(n, v)) for n, v in (parameters or {}).items()]
        self._write(b"".join(head))

    def _write(self, raw: bytes) -> None:
        self.file.write(raw)
        self.bytes_written += len(raw)

    def add_logged(self, name: str, multi_id: int = 0) -> int:
        """Subscribe instance ``multi_id`` of topic ``name`` (an A message); returns its
        msg_id for :meth:`data`. Adding the same instance again returns the same id."""
        key = (name, multi_id)
        if key in self._ids:
            return self._ids[key]
        if name not in self.formats:
            raise KeyError(f"ULog: no format for topic {name!r}")
        msg_id = len(self._ids)
        self._ids[key] = msg_id
        self._id_format[msg_id] = self.formats[name]
        self._write(message(b"A", struct.pack("<BH", multi_id, msg_id) + name.encode("ascii")))
        return msg_id

    def data(self, msg_id: int, values: Sequence) -> None:
        """A D message: ``values`` in the format's field order (timestamp [us] first)."""
        fmt = self._id_format[msg_id]
        raw = fmt.data_struct.pack(fmt.size + 2, 0x44, msg_id, *values)  # 0x44: 'D'
        self.file.write(raw)
        self.bytes_written += len(raw)

    def data_raw(self, msg_id: int, packed: bytes) -> None:
        """A D message whose fields are already packed (``Format.pack``)."""
        self._write(message(b"D", struct.pack("<H", msg_id) + packed))

    def parameter(self, name: str, value: int | float) -> None:
        """A parameter change in the data section (a P message)."""
        self._write(message(b"P", _parameter(name, value)))

    def logging(self, t_us: int, text: str, level: str | int = "info") -> None:
        """An L message (a console line, as PX4's ``PX4_INFO`` etc. log them)."""
        lvl = LOG_LEVELS[level] if isinstance(level, str) else int(level)
        self._write(message(b"L", struct.pack("<BQ", ord("0") + lvl, int(t_us))
                            + text.encode("utf-8")))

    def sync(self) -> None:
        """An S message (lets a reader find its way again after damage)."""
        self._write(message(b"S", SYNC_MAGIC))

    def dropout(self, duration_ms: int) -> None:
        self._write(message(b"O", struct.pack("<H", int(duration_ms))))

    def flush(self) -> None:
        self.file.flush()

    def close(self) -> None:
        if self._own:
            self.file.close()
        else:
            self.file.flush()
