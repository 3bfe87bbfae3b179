"""The Rerun web viewer on 127.0.0.1: ``rerun --serve-web --bind 127.0.0.1`` in its own process group.

The SDK's ``rr.serve_grpc`` / ``rr.serve_web_viewer`` listen on every interface with no bind option, so pixviz
runs the ``rerun`` binary instead. The ``rerun`` script in a venv is a Python wrapper that starts the real
binary as a child, and stopping the wrapper would leave the child running: this module starts the binary
itself (from the ``rerun_cli`` package) in a new session and stops the whole process group.

Usage::

    with WebViewer(["RUN.rrd"]) as viewer:      # serve a recording
        print(viewer.url)
    with WebViewer() as viewer:                 # a live server that the SDK streams into
        rec.connect_grpc(viewer.grpc_url)
"""

from __future__ import annotations

import atexit
import logging
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import threading
import time
import urllib.parse
from pathlib import Path

import rerun_cli

from pixviz.util.errors import PixvizError

_logger = logging.getLogger(__name__)

HOST = "127.0.0.1"
DEFAULT_GRPC_PORT = 9876
DEFAULT_WEB_PORT = 9090
_analytics_done = False


def rerun_binary() -> str:
    """The real ``rerun`` executable (not the Python wrapper): ``$RERUN_CLI_PATH``, the one bundled in the
    ``rerun_cli`` package, else ``rerun`` on the PATH."""
    env = os.environ.get("RERUN_CLI_PATH")
    if env:
        return env
    try:
        exe = Path(rerun_cli.__file__).with_name("rerun")
        if exe.is_file() and os.access(exe, os.X_OK):
            return str(exe)
    except ImportError:
        pass
    found = shutil.which("rerun")
    if not found:
        raise PixvizError("the rerun command-line viewer is not installed (pip install rerun-sdk)")
    return found


def disable_analytics(binary: str | None = None) -> None:
    """``rerun analytics disable`` (once per process): the viewer then never tries to phone home."""
    global _analytics_done
    if _analytics_done:
        return
    _analytics_done = True
    try:
        subprocess.run([binary or rerun_binary(), "analytics", "disable"], capture_output=True, timeout=30, check=False)
    except (OSError, subprocess.SubprocessError) as e:
        _logger.warning("rerun analytics disable failed: %s", e)


def free_port(host: str = HOST) -> int:
    """A port that is free on ``host`` now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def port_is_free(port: int, host: str = HOST) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
        return True


def _accepts(port: int, host: str = HOST) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.5)
        return s.connect_ex((host, port)) == 0


class WebViewer:
    """A Rerun web viewer (HTTP) and its gRPC proxy, both bound to 127.0.0.1.

    Args:
        paths: Recordings (``.rrd``) and blueprints (``.rbl``) to serve; none: a live server for the SDK.
        grpc_port: Port of the gRPC proxy (0: a free one).
        web_port: Port of the web viewer page (0: a free one).
        memory_limit: The server's buffer for late-arriving viewers (``--server-memory-limit``).
        startup_timeout: Seconds to wait for both ports.
    """

    def __init__(self, paths: list[str | Path] | None = None, *, grpc_port: int = 0, web_port: int = 0,
                 memory_limit: str = "1GiB", startup_timeout: float = 60.0) -> None:
        self.paths = [Path(p) for p in (paths or [])]
        for p in self.paths:
            if not p.is_file():
                raise PixvizError("recording not found", path=p)
        self.grpc_port = grpc_port or free_port()
        self.web_port = web_port or free_port()
        for port in (self.grpc_port, self.web_port):
            if not port_is_free(port):
                raise PixvizError(f"port {port} on {HOST} is in use (choose another with --rerun-port/--web-port)")
        self.memory_limit = memory_limit
        self.startup_timeout = startup_timeout
        self.proc: subprocess.Popen | None = None
        self._log = None

    # --- addresses --------------------------------------------------------------------------------------------
    @property
    def grpc_url(self) -> str:
        """Where the SDK connects (``rec.connect_grpc(url)``)."""
        return f"rerun+http://{HOST}:{self.grpc_port}/proxy"

    @property
    def url(self) -> str:
        """The page to open in a browser."""
        return f"http://{HOST}:{self.web_port}/?url={urllib.parse.quote(self.grpc_url, safe='')}"

    # --- life cycle -------------------------------------------------------------------------------------------
    def start(self) -> WebViewer:
        if self.proc is not None:
            return self
        binary = rerun_binary()
        disable_analytics(binary)
        cmd = [binary, "--serve-web", "--bind", HOST, "--port", str(self.grpc_port),
               "--web-viewer-port", str(self.web_port), "--server-memory-limit", self.memory_limit,
               *map(str, self.paths)]
        self._log = tempfile.TemporaryFile()
        self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=self._log, stderr=subprocess.STDOUT,
                                     start_new_session=True)
        atexit.register(self.stop)
        deadline = time.monotonic() + self.startup_timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                tail = self.log_tail()
                self.stop()
                raise PixvizError(f"the rerun web viewer exited at start (code {self.proc.returncode}): {tail}")
            if _accepts(self.grpc_port) and _accepts(self.web_port):
                _logger.info("rerun web viewer at %s", self.url)
                return self
            time.sleep(0.2)
        self.stop()
        raise PixvizError(f"the rerun web viewer did not open ports {self.grpc_port}/{self.web_port} "
                          f"within {self.startup_timeout:.0f} s")

    def log_tail(self, n: int = 2000) -> str:
        if self._log is None:
            return ""
        self._log.flush()
        self._log.seek(0)
        return self._log.read().decode(errors="replace")[-n:]

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout: float = 10.0) -> None:
        """Stop the whole process group (SIGTERM, then SIGKILL); idempotent."""
        proc, self.proc = self.proc, None
        if proc is None:
            return
        atexit.unregister(self.stop)
        try:
            pgid = os.getpgid(proc.pid)
        except ProcessLookupError:
            pgid = None
        if pgid is not None:
            for sig, wait in ((signal.SIGTERM, timeout), (signal.SIGKILL, 5.0)):
                try:
                    os.killpg(pgid, sig)
                except ProcessLookupError:
                    break
                try:
                    proc.wait(timeout=wait)
                except subprocess.TimeoutExpired:
                    continue
                # the leader is gone; make sure no child of the group is left
                try:
                    os.killpg(pgid, 0)
                except ProcessLookupError:
                    break
                time.sleep(0.2)
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)
        if self._log is not None:
            self._log.close()
            self._log = None

    def __enter__(self) -> WebViewer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def serve_until_interrupted(paths: list[str | Path], *, grpc_port: int = 0, web_port: int = 0) -> None:
    """Serve recordings until Ctrl-C or SIGTERM (what ``pixviz record --serve`` does); the server stops with it."""
    def _interrupt(signum, frame):
        raise KeyboardInterrupt

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _interrupt)
    with WebViewer(paths, grpc_port=grpc_port, web_port=web_port) as viewer:
        print(f"rerun web viewer: {viewer.url}  (Ctrl-C to stop)", flush=True)
        try:
            while viewer.running:
                time.sleep(0.5)
        except KeyboardInterrupt:
            pass
