"""A real ``shaker daemon`` for the tests: simulated backend with the synthetic layer, its unix
socket and a loopback TCP listener, in a temporary data dir.

The binary is $SHAKER_BIN, else the workspace's target/debug/shaker (``cargo build --bin
shaker``).
"""

import os
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def shaker_bin() -> Path:
    p = Path(os.environ.get("SHAKER_BIN", REPO / "target" / "debug" / "shaker"))
    if not p.exists():
        pytest.exit(f"{p} does not exist: `cargo build --bin shaker` (or set SHAKER_BIN)", 2)
    return p


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Daemon:
    """One daemon process on a data dir; ``restart`` keeps the dir (queue, history, tokens)."""

    def __init__(self, root: Path, extra: str = "", socket_extra: str = ""):
        self.root = root
        self.port = free_port()
        self.config = root / "shaker.toml"
        self.config.write_text(
            'data_dir = "data"\n'
            "[backend]\n"
            'kind = "sim"\n'
            'layer = "synthetic"\n'
            "[socket]\n"
            f'tcp = "127.0.0.1:{self.port}"\n'
            # The refusal tests make a handful of refusals; none of them should wait.
            "refusal_burst = 50\n" + socket_extra +
            "[safety]\n"
            "allow_fault_injection = true\n"
            "[recorder]\n"
            # Every accelerometer block recorded, so the tests can demodulate each one.
            "accel_every = 1\n" + extra
        )
        self.proc = None
        self.start()

    @property
    def socket(self) -> Path:
        return self.root / "data" / "shaker.sock"

    @property
    def tcp(self) -> str:
        return f"127.0.0.1:{self.port}"

    def token(self, name: str) -> str:
        for line in (self.root / "data" / "tokens").read_text().splitlines():
            f = line.split()
            if len(f) == 3 and f[0] == name:
                return f[2]
        raise KeyError(name)

    def start(self) -> None:
        log = open(self.root / "daemon.log", "ab")
        self.proc = subprocess.Popen(
            [str(shaker_bin()), "daemon", "--config", str(self.config)],
            stdout=subprocess.DEVNULL, stderr=log,
        )
        log.close()
        t0 = time.monotonic()
        while True:
            if self.proc.poll() is not None:
                raise RuntimeError(f"the daemon exited at start:\n{self.log()}")
            try:
                with socket.socket(socket.AF_UNIX) as s:
                    s.connect(str(self.socket))
                with socket.create_connection(("127.0.0.1", self.port), timeout=1):
                    pass
                return
            except OSError:
                pass
            if time.monotonic() - t0 > 20:
                raise RuntimeError(f"the daemon did not listen within 20 s:\n{self.log()}")
            time.sleep(0.02)

    def stop(self) -> None:
        if self.proc is None:
            return
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.proc = None

    def restart(self) -> None:
        self.stop()
        self.start()

    def log(self) -> str:
        p = self.root / "daemon.log"
        return p.read_text(errors="replace") if p.exists() else ""


@pytest.fixture
def daemon(tmp_path):
    d = Daemon(tmp_path)
    yield d
    d.stop()


@pytest.fixture(scope="module")
def shared_daemon(tmp_path_factory):
    """One daemon for the tests of a module that only read or add to its state."""
    d = Daemon(tmp_path_factory.mktemp("daemon"))
    yield d
    d.stop()
