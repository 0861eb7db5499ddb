"""Where a Rerun stream goes: the ``--rerun`` spec, its four sinks, and rerun-sdk itself.

A spec (:func:`parse_rerun_spec`) is one of

    spawn            start a local viewer (rerun's default port 9876) and stream to it
    serve[:PORT]     serve the stream over gRPC (default port 9876) for a viewer elsewhere,
                     e.g. a ground station: ``rerun --connect rerun+http://HOST:PORT/proxy``
    connect:URL      stream to a running viewer, e.g. connect:rerun+http://127.0.0.1:9876/proxy
    save:FILE.rrd    write a recording file (no viewer; ``rerun FILE.rrd`` opens it later)

rerun-sdk (>= 0.41, the optional ``rerun`` extra) is imported only by :func:`import_rerun`.
A viewer that is not reachable is probed (TCP, 0.3 s) before rerun's gRPC client is started
(:func:`start_sink`), because that client blocks for 5 s when it cannot connect and again
for 5 s at shutdown.
"""

from __future__ import annotations

import enum
import importlib
import socket
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit

from rcac_companion.errors import RcacError

DEFAULT_PORT = 9876  # Rerun's default gRPC port (viewer and server)
SPEC_CHOICES = "spawn, serve, serve:PORT, connect:URL or save:FILE.rrd"
INSTALL_HINT = "the Rerun view needs rerun-sdk: pip install 'rcac-companion[rerun]'"
PROBE_TIMEOUT_S = 0.3


class RerunSpecError(RcacError, ValueError):
    """A ``--rerun`` spec is not one of the sink forms, or names a bad port, URL or file."""


class RerunUnavailableError(RcacError):
    """rerun-sdk (the ``rerun`` extra) is not installed or too old."""


class SinkKind(enum.Enum):
    """Where a Rerun stream goes."""

    SPAWN = "spawn"
    SERVE = "serve"
    CONNECT = "connect"
    SAVE = "save"


@dataclass(frozen=True)
class RerunSink:
    """A parsed ``--rerun`` spec.

    Attributes:
        kind: the sink.
        port: TCP port of ``serve`` (and of the viewer ``spawn`` starts).
        url: the viewer's URL for ``connect`` (``rerun+http://HOST:PORT/proxy``).
        path: the ``.rrd`` file of ``save``.
    """

    kind: SinkKind
    port: int | None = None
    url: str | None = None
    path: Path | None = None

    @property
    def target(self) -> str:
        """Where the stream goes, for messages (a viewer URL or a file)."""
        if self.kind is SinkKind.SAVE:
            return str(self.path)
        if self.kind is SinkKind.CONNECT:
            return str(self.url)
        return f"rerun+http://127.0.0.1:{self.port}/proxy"

    def probe_address(self) -> tuple[str, int] | None:
        """(host, port) to probe before connecting, or None for sinks that need no viewer."""
        if self.kind is SinkKind.SPAWN:
            return ("127.0.0.1", int(self.port or DEFAULT_PORT))
        if self.kind is SinkKind.CONNECT:
            parts = urlsplit(str(self.url))
            default = DEFAULT_PORT if parts.scheme == "rerun+http" else 443
            return (str(parts.hostname), parts.port or default)
        return None


def parse_rerun_spec(spec: str) -> RerunSink:
    """Parse ``spawn | serve | serve:PORT | connect:URL | save:FILE.rrd``.

    ``connect`` alone means the local viewer, ``rerun+http://127.0.0.1:9876/proxy``. A URL
    has the scheme rerun+http, rerun+https or rerun, a host and the path /proxy. A save file
    ends in .rrd and its folder exists.

    Raises:
        RerunSpecError: anything else, with a message naming the choices.
    """
    text = str(spec).strip()
    kind_text, sep, arg = text.partition(":")
    choices = f"expected {SPEC_CHOICES}"
    try:
        kind = SinkKind(kind_text.lower())
    except ValueError:
        raise RerunSpecError(f"--rerun {text!r}: {choices}") from None
    if kind is SinkKind.SPAWN:
        if sep:
            raise RerunSpecError(f"--rerun {text!r}: spawn takes no argument; {choices}")
        return RerunSink(kind, port=DEFAULT_PORT)
    if kind is SinkKind.SERVE:
        return RerunSink(kind, port=_port(arg, text) if sep else DEFAULT_PORT)
    if kind is SinkKind.CONNECT:
        url = arg.strip() if sep else f"rerun+http://127.0.0.1:{DEFAULT_PORT}/proxy"
        return RerunSink(kind, url=_viewer_url(url, text))
    if not arg.strip():
        raise RerunSpecError(f"--rerun {text!r}: save needs a file, save:FILE.rrd")
    path = Path(arg.strip()).expanduser()
    if path.suffix != ".rrd":
        raise RerunSpecError(f"--rerun {text!r}: the file must end in .rrd ({path.name})")
    if not path.parent.is_dir():
        raise RerunSpecError(f"--rerun {text!r}: folder {path.parent} does not exist")
    if path.is_dir():
        raise RerunSpecError(f"--rerun {text!r}: {path} is a folder")
    return RerunSink(kind, path=path)


def _port(text: str, spec: str) -> int:
    try:
        port = int(text)
    except ValueError:
        port = -1
    if not 1 <= port <= 65535:
        raise RerunSpecError(f"--rerun {spec!r}: port {text!r} is not an integer in 1..65535")
    return port


def _viewer_url(url: str, spec: str) -> str:
    parts = urlsplit(url)
    if parts.scheme not in ("rerun+http", "rerun+https", "rerun"):
        raise RerunSpecError(f"--rerun {spec!r}: the URL must start with rerun+http://, "
                             "rerun+https:// or rerun://, e.g. "
                             f"connect:rerun+http://127.0.0.1:{DEFAULT_PORT}/proxy")
    try:
        port = parts.port
    except ValueError:
        port = -1
    if not parts.hostname or (port is not None and not 1 <= port <= 65535):
        raise RerunSpecError(f"--rerun {spec!r}: the URL needs a host and a port in 1..65535")
    if parts.path != "/proxy":
        raise RerunSpecError(f"--rerun {spec!r}: the URL's path must be /proxy")
    return url


def import_rerun():
    """The ``rerun`` module, or :class:`RerunUnavailableError` with the install hint."""
    try:
        rr = importlib.import_module("rerun")
    except ImportError:
        raise RerunUnavailableError(INSTALL_HINT) from None
    if not hasattr(rr, "Scalars") or not hasattr(rr, "TransformAxes3D"):
        version = getattr(rr, "__version__", "?")
        raise RerunUnavailableError(f"rerun-sdk {version} is too old; {INSTALL_HINT}")
    return rr


def viewer_reachable(address: tuple[str, int]) -> bool:
    try:
        with socket.create_connection(address, timeout=PROBE_TIMEOUT_S):
            return True
    except OSError:
        return False


def start_sink(rec, rr, sink: RerunSink, blueprint, *, probe: bool) -> tuple[bool, str]:
    """Attach ``sink`` to ``rec``; returns (ready, target). ``probe``: for viewer sinks,
    first check that the viewer's port answers (rerun's client blocks 5 s when it does not)."""
    if sink.kind is SinkKind.SAVE:
        rec.save(sink.path, default_blueprint=blueprint)
        return True, str(sink.path)
    if sink.kind is SinkKind.SERVE:
        url = rec.serve_grpc(grpc_port=sink.port, default_blueprint=blueprint,
                             server_memory_limit="512MiB")
        return True, url or sink.target
    address = sink.probe_address()
    if probe and address is not None and not viewer_reachable(address):
        return False, sink.target
    url = sink.target if sink.kind is SinkKind.SPAWN else str(sink.url)
    rec.connect_grpc(url, default_blueprint=blueprint)
    return True, url


def spawn_viewer(rr, rec, sink: RerunSink) -> None:
    """Start a local viewer (the binary shipped in the rerun-sdk wheel when found)."""
    executable = None
    try:
        cli = importlib.import_module("rerun_cli")
        candidate = Path(cli.__file__).with_name("rerun")
        executable = str(candidate) if candidate.exists() else None
    except ImportError:
        pass
    rr.spawn(port=int(sink.port or DEFAULT_PORT), connect=False, recording=rec,
             executable_path=executable, hide_welcome_screen=True)
