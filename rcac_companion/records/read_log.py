"""Read any flight log: an MCAP recording, a PX4 ULog (also gzipped) or a ``.npz`` ULog
extract, told apart by their first bytes, into a :class:`FlightLog`.

The one entry point above the readers (:mod:`~rcac_companion.records.mcap_reader`,
:mod:`~rcac_companion.records.ulog_reader`, :mod:`~rcac_companion.records.ulog_extract`),
kept out of :mod:`~rcac_companion.records.flight_log` so that the readers import the log
type and nothing imports back.
"""

from __future__ import annotations

from pathlib import Path

from rcac_companion.records.flight_log import MCAP_MAGIC, ULOG_MAGIC, FlightLog, FlightLogError


def read_flight_log(path: Path) -> FlightLog:
    """Read an MCAP recording or a PX4 ULog (told apart by their first bytes).

    Raises:
        FlightLogError: one line, for a missing, unreadable, empty or unknown file.
    """
    path = Path(path)
    head = _read_head(path)
    if head.startswith(MCAP_MAGIC):
        from rcac_companion.records.mcap_reader import read_mcap as reader
    elif head.startswith(ULOG_MAGIC):
        from rcac_companion.records.ulog_reader import read_ulog as reader
    elif head.startswith(b"PK\x03\x04") and path.suffix == ".npz":
        from rcac_companion.records.ulog_extract import read_extract as reader
    elif head.startswith(b"\x1f\x8b"):
        return _read_gzipped(path)
    else:
        raise _unknown_format(path, head)
    try:
        return reader(path)
    except FlightLogError:
        raise
    except (TypeError, ValueError, KeyError, IndexError, AttributeError) as exc:
        # content of a valid container that this reader does not understand
        raise FlightLogError(f"{path}: unexpected content ({type(exc).__name__}: "
                             f"{str(exc)[:120]})") from None


def _read_gzipped(path: Path) -> FlightLog:
    """A gzip-compressed log (``flight.ulg.gz``): unpacked to a temporary file and read."""
    import gzip
    import shutil
    import tempfile

    inner = path.name[:-3] if path.name.endswith(".gz") else path.name + ".log"
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / inner
        try:
            with gzip.open(path, "rb") as src, open(out, "wb") as dst:
                shutil.copyfileobj(src, dst)
        except (OSError, EOFError) as exc:
            raise FlightLogError(f"{path}: damaged gzip file ({exc})") from None
        log = read_flight_log(out)
    log.source = path
    return log


def _unknown_format(path: Path, head: bytes) -> FlightLogError:
    if not head:
        return FlightLogError(f"{path}: empty file")
    if head.startswith(ULOG_MAGIC[:4]):
        return FlightLogError(f"{path}: ULog header damaged (not a ULog version this reader "
                              "knows)")
    return FlightLogError(f"{path}: neither an MCAP recording nor a PX4 ULog (unknown first "
                          "bytes)")


def _read_head(path: Path) -> bytes:
    if path.is_dir():
        raise FlightLogError(f"{path}: is a folder, not a flight log")
    try:
        with path.open("rb") as f:
            return f.read(8)
    except FileNotFoundError:
        raise FlightLogError(f"{path}: no such file") from None
    except PermissionError:
        raise FlightLogError(f"{path}: permission denied") from None
    except OSError as exc:
        raise FlightLogError(f"{path}: cannot be read ({exc.strerror or exc})") from None
