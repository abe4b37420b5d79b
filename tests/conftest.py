"""Shared helpers: free loopback ports, graph files, launcher processes, client sessions."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
FIXTURE_NODES = REPO / "tests" / "fixtures" / "nodes"


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def write_graph(path: Path, nodes: list[dict[str, Any]], port: int, prefix: str = "t",
                **extra: Any) -> Path:
    doc = {"name": path.stem, "prefix": prefix,
           "zenoh": {"listen": [f"tcp/127.0.0.1:{port}"]}, "recording": {"enabled": False},
           "nodes": nodes}
    doc.update(extra)
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def launcher_cmd(*args: str) -> list[str]:
    return [sys.executable, str(REPO / "launcher.py"), *args]


def run_launcher(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(launcher_cmd(*args), capture_output=True, text=True, timeout=timeout,
                          cwd=REPO, stdin=subprocess.DEVNULL)


class LauncherProc:
    """A launcher running in the background; lines of its output are collected."""

    def __init__(self, *args: str) -> None:
        self.p = subprocess.Popen(launcher_cmd(*args), cwd=REPO, stdin=subprocess.DEVNULL,
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                  start_new_session=True)
        self.lines: list[str] = []

    def wait_for(self, text: str, timeout: float = 60) -> str:
        """Read output until a line contains ``text`` (bounded by ``timeout``)."""
        import selectors

        assert self.p.stdout is not None
        sel = selectors.DefaultSelector()
        sel.register(self.p.stdout, selectors.EVENT_READ)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if not sel.select(timeout=max(0.0, deadline - time.monotonic())):
                continue
            line = self.p.stdout.readline()
            if not line:
                break
            self.lines.append(line.rstrip())
            if text in line:
                return line
        raise AssertionError(f"no line with {text!r} within {timeout} s; output:\n"
                             + "\n".join(self.lines[-40:]))

    def wait(self, timeout: float = 60) -> int:
        """Wait for the launcher to exit by itself (e.g. after ``--duration``)."""
        out, _ = self.p.communicate(timeout=timeout)
        self.lines.extend((out or "").splitlines())
        return self.p.returncode

    def stop(self, sig: int = signal.SIGINT, timeout: float = 30) -> int:
        if self.p.poll() is None:
            os.kill(self.p.pid, sig)
        try:
            out, _ = self.p.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(self.p.pid, signal.SIGKILL)
            out, _ = self.p.communicate()
        self.lines.extend((out or "").splitlines())
        return self.p.returncode

    @property
    def output(self) -> str:
        return "\n".join(self.lines)


@pytest.fixture
def launcher_proc() -> Iterator[list[LauncherProc]]:
    started: list[LauncherProc] = []
    yield started
    for lp in started:
        if lp.p.poll() is None:
            lp.stop(signal.SIGKILL, timeout=10)


@pytest.fixture
def port() -> int:
    return free_port()


@pytest.fixture(scope="module")
def cam() -> Any:
    """The simulated webcam's calibration (``duav/data/camera_sim.yaml``)."""
    from duav.vision.camera import CameraModel

    return CameraModel.load()


@pytest.fixture(scope="module")
def marker() -> Any:
    """The thesis marker (``duav/data/marker.yaml``)."""
    from duav.vision.marker import load_marker

    return load_marker()


@pytest.fixture(autouse=True, scope="session")
def security_dir(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """Credentials of graphs with security on: a private directory per test session
    (inherited by launchers started from tests), never the user's ~/.config/duav."""
    from duav.security.credentials import ENV_DIR

    d = tmp_path_factory.mktemp("duav-security")
    old = os.environ.get(ENV_DIR)
    os.environ[ENV_DIR] = str(d)
    yield d
    if old is None:
        os.environ.pop(ENV_DIR, None)
    else:
        os.environ[ENV_DIR] = old


def client_session(port: int, user: str | None = None) -> Any:
    """A client on loopback; ``user``: authenticate as that user of the test credentials
    (graphs with security on, e.g. graph.yaml)."""
    from duav.runtime.zsession import open_session
    from duav.security.credentials import load_users, security_dir
    from duav.security.launch import client_config

    password = load_users(security_dir())[user] if user else None
    return open_session("client", connect=[f"tcp/127.0.0.1:{port}"],
                        extra=client_config(user, password) if user else None)


def wait_until(pred: Any, timeout: float, what: str) -> None:
    """Poll ``pred`` until true, bounded (for state only observable by polling, e.g. pids)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")
