"""Serve a recording to a browser: rerun's web viewer (shipped inside rerun-sdk) on 127.0.0.1.

Two local servers run in this process: the recording's relay (gRPC, a free port, opened by the
:class:`~simify.view.recorder.Recorder`) and the web viewer's page (HTTP, ``port``), which
connects to the relay. Both listen on 127.0.0.1 only.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from simify.view.errors import ViewError
from simify.view.recorder import Recorder

HOST = "127.0.0.1"


def viewer_url(port: int, relay_uri: str) -> str:
    """The page that shows the recording."""
    return f"http://{HOST}:{port}/?url={relay_uri}"


def check_port(port: int) -> int:
    """``port`` if it is free on 127.0.0.1 (0: a free one), checked before anything is recorded.

    Raises:
        ViewError: The port is out of range or taken.
    """
    import socket

    from simify.view.canvas import free_port

    if not 0 <= int(port) <= 65535:
        raise ViewError(f"--port {port}", "not a port (0 to 65535)")
    if port == 0:
        return free_port()
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        # as a server binds: a port left in TIME_WAIT by the last viewer is free, a listening
        # one is not
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind((HOST, int(port)))
        except OSError as exc:
            raise ViewError(
                f"port {port}", f"taken ({exc.strerror}); pass another --port"
            ) from None
    return int(port)


def serve(recorder: Recorder, port: int, *, open_browser: bool) -> str:
    """Start the web viewer on ``port`` for the recorder's relay; return its URL.

    Raises:
        ViewError: The recorder has no relay, or the port is taken.
    """
    relay = recorder.canvas.relay_uri
    if relay is None:
        raise ViewError("--port", "the recording has no relay to serve (made without one)")
    try:
        recorder.canvas.rr.serve_web_viewer(
            bind_ip=HOST, web_port=int(port), open_browser=open_browser, connect_to=relay
        )
    except RuntimeError as exc:
        raise ViewError(
            f"port {port}", f"cannot serve the viewer there ({exc}); pass --port"
        ) from None
    return viewer_url(port, relay)


def wait(stop: Callable[[], bool] = lambda: False, poll_s: float = 0.5) -> None:
    """Keep the servers up until Ctrl-C (or until ``stop()`` is true)."""
    try:
        while not stop():
            time.sleep(poll_s)
    except KeyboardInterrupt:
        pass
