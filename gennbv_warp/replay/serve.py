"""Serve a recording to a browser: rerun's web viewer and its gRPC server, both bound to 127.0.0.1.

For machines without a display, where ``rerun FILE`` cannot open a window. rerun's Python ``serve_grpc`` /
``serve_web_viewer`` listen on every interface, so this runs rerun's own command line, which takes ``--bind``.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
from urllib.parse import quote

HOST = "127.0.0.1"
WEB_PORT = 9090  # rerun's defaults
GRPC_PORT = 9876


class ServeError(ValueError):
    """rerun's server cannot serve: a port taken, or it exited with an error. A ValueError, so that a command line
    reports it as one line (exit code 2)."""


def check_ports(web_port: int = WEB_PORT, grpc_port: int = GRPC_PORT) -> None:
    """``ServeError`` naming the first of the two ports that cannot be bound on 127.0.0.1 (with SO_REUSEADDR: a
    closed connection's TIME_WAIT does not make a port taken)."""
    for port, what in ((web_port, "the web viewer's"), (grpc_port, "the gRPC server's")):
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind((HOST, port))
            except OSError as err:
                raise ServeError(f"port {port} ({what}) on {HOST} is taken ({err.strerror}): stop what listens "
                                 f"there, or serve the recording on free ports yourself: rerun --serve-web --bind "
                                 f"{HOST} --web-viewer-port N --port M FILE") from None


def viewer_url(web_port: int = WEB_PORT, grpc_port: int = GRPC_PORT) -> str:
    """The page of the web viewer, pointed at the gRPC server that holds the recording."""
    return f"http://{HOST}:{web_port}/?url={quote(f'rerun+http://{HOST}:{grpc_port}/proxy', safe='')}"


def serve_command(path: str, web_port: int = WEB_PORT, grpc_port: int = GRPC_PORT) -> list[str]:
    """``rerun --serve-web`` of the recording at ``path`` on 127.0.0.1."""
    return [sys.executable, "-m", "rerun", "--serve-web", "--bind", HOST, "--web-viewer-port", str(web_port),
            "--port", str(grpc_port), path]


def serve_web(path: str, web_port: int = WEB_PORT, grpc_port: int = GRPC_PORT) -> None:
    """Serve the recording at ``path`` in rerun's web viewer until Ctrl-C; prints the URL to open. ``ServeError``
    for a port that is taken, or rerun exiting with an error (it has printed why)."""
    if not os.path.isfile(path):
        raise ValueError(f"serve_web: no recording at {path}")
    check_ports(web_port, grpc_port)
    print(f"serving {path} at {viewer_url(web_port, grpc_port)} (Ctrl-C to stop; from another machine forward both "
          f"ports: ssh -L {web_port}:{HOST}:{web_port} -L {grpc_port}:{HOST}:{grpc_port})", flush=True)
    code = run_server(serve_command(path, web_port, grpc_port))
    if code not in (0, -2, 130):  # 0: a clean exit; -2, 130: stopped by Ctrl-C
        raise ServeError(f"rerun --serve-web {path} exited with code {code} (its error is printed above)")


def run_server(cmd: list[str], grace: float = 3.0) -> int:
    """Run ``cmd`` in a process group of its own until it exits, and return its exit code (130: stopped by Ctrl-C).
    ``python -m rerun`` is a wrapper that starts the rerun binary as its child, so killing the wrapper alone would
    leave the server running: however the wait ends (Ctrl-C, SIGTERM or SIGHUP sent to this process only, an error),
    the whole group is stopped (:func:`stop_group`). SIGTERM / SIGHUP then end this process too (exit 128 + signal)."""
    child = subprocess.Popen(cmd, start_new_session=True)
    previous = _exit_on_signals((signal.SIGTERM, signal.SIGHUP))
    try:
        return child.wait()
    except KeyboardInterrupt:
        return 130
    finally:
        stop_group(child, grace)
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def stop_group(child: subprocess.Popen, grace: float = 3.0) -> None:
    """Stop the process group that ``child`` leads: SIGINT (rerun shuts down), then, ``grace`` seconds later or once
    ``child`` has exited, SIGKILL to whatever of the group is left (the binary of a wrapper that died)."""
    if child.poll() is None:
        _signal_group(child.pid, signal.SIGINT)
        try:
            child.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            pass
    _signal_group(child.pid, signal.SIGKILL)
    child.wait()


def _signal_group(pgid: int, sig: int) -> None:
    try:
        os.killpg(pgid, sig)
    except (ProcessLookupError, PermissionError):  # the group has ended
        pass


def _exit_on_signals(signals) -> dict:
    """Make each of ``signals`` raise ``SystemExit(128 + signal)`` (so that ``finally`` blocks run, where by default
    the process would die at once); returns the handlers replaced. Nothing outside the main thread (Python only
    handles signals there)."""
    if threading.current_thread() is not threading.main_thread():
        return {}

    def leave(signum, frame):
        raise SystemExit(128 + signum)

    return {sig: signal.signal(sig, leave) for sig in signals}
