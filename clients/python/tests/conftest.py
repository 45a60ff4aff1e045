"""A real `bevtrack serve` on free loopback ports, and synthetic frames of a moving car.

The binary is `$BEVTRACK_BIN` (scripts/test.sh sets it), else `target/debug/bevtrack` of the
repository. The servers run the classical tracker (Kalman sampler + Chamfer scorer), which needs
no models and is quick in a debug build; what the tests check (the client against the server's
other transport, sync against async, errors, resume) does not depend on the tracker.
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import signal
import socket
import ssl
import struct
import subprocess
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[3]
TRACKER_FLAGS = ["--search", "kalman", "--candidates", "32", "--scorer", "chamfer"]
# A stream a test left open would hold the drain at teardown for the default 10 s.
SERVE_FLAGS = ["--shutdown-grace-ms", "2000"]
KEY = "alpha-key-0123456789abcdef"
LIMITED_KEY = "limited-key-0123456789abcdef"
INIT_BOX = (10.0, 2.0, -0.9, 4.0, 1.6, 1.5, 0.05)


def bevtrack_bin() -> Path:
    path = Path(os.environ.get("BEVTRACK_BIN", REPO / "target" / "debug" / "bevtrack"))
    if not path.is_file():
        pytest.fail(
            f"no bevtrack binary at {path}: run `cargo build` or set BEVTRACK_BIN", pytrace=False
        )
    return path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Server:
    """A `bevtrack serve` child; `grpc` is its gRPC `host:port`, `http` its HTTP base URL."""

    args: list[str]
    #: The CA file the HTTP readiness probe trusts when the server serves TLS.
    cafile: Path | None = None
    grpc: str = ""
    http: str = ""
    process: subprocess.Popen[bytes] | None = None
    log: list[str] = field(default_factory=list)

    def start(self) -> Server:
        grpc_port, http_port = free_port(), free_port()
        self.grpc = f"127.0.0.1:{grpc_port}"
        scheme = "https" if self.cafile else "http"
        self.http = f"{scheme}://127.0.0.1:{http_port}"
        cmd = [str(bevtrack_bin()), "serve", "--grpc-addr", self.grpc, "--http-addr"]
        cmd += [f"127.0.0.1:{http_port}", *TRACKER_FLAGS, *SERVE_FLAGS, *self.args]
        env = {**os.environ, "BEVTRACK_LOG": "warn"}
        self.process = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL)
        self._wait_ready(time.monotonic() + 120)
        return self

    def _wait_ready(self, deadline: float) -> None:
        assert self.process is not None
        context = ssl.create_default_context(cafile=self.cafile) if self.cafile else None
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                pytest.fail(f"bevtrack serve exited with {self.process.returncode} at start")
            try:
                with urllib.request.urlopen(f"{self.http}/readyz", timeout=1, context=context) as r:
                    if r.status == 200:
                        return
            except (urllib.error.URLError, ConnectionError, TimeoutError):
                pass
            time.sleep(0.1)
        pytest.fail(f"bevtrack serve on {self.grpc} not ready after 120 s")

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()

    def rest(self, method: str, path: str, body: object, key: str | None = None) -> dict:
        """One JSON call to the HTTP API; returns the decoded answer (raises on an error)."""
        request = urllib.request.Request(
            f"{self.http}{path}", data=json.dumps(body).encode(), method=method
        )
        request.add_header("content-type", "application/json")
        if key is not None:
            request.add_header("authorization", f"Bearer {key}")
        with urllib.request.urlopen(request, timeout=30) as r:
            return json.loads(r.read())


def packed_json(points: np.ndarray) -> dict:
    """Points as the REST API's packed form (base64 of the same little-endian f32 rows)."""
    return {
        "data": base64.b64encode(points.tobytes()).decode(),
        "num_points": points.shape[0],
        "point_dim": points.shape[1],
    }


def car_frames(n: int, seed: int = 7) -> list[np.ndarray]:
    """`n` scans (N, 4) float32: a car-sized box surface driving along +x, plus clutter."""
    rng = np.random.default_rng(seed)
    x0, y0, z0, length, width, height, yaw = INIT_BOX
    frames = []
    for i in range(n):
        local = rng.uniform(-0.5, 0.5, (600, 3)) * (length, width, height)
        face = rng.integers(0, 3, 600)
        local[np.arange(600), face] = np.sign(local[np.arange(600), face]) * (
            np.array([length, width, height])[face] / 2
        )
        c, s = np.cos(yaw), np.sin(yaw)
        car = local @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])
        car += (x0 + 0.6 * i, y0 + 0.05 * i, z0)
        clutter = rng.uniform((-20, -20, -2.0), (40, 20, 1.0), (1500, 3))
        xyz = np.concatenate([car, clutter])
        intensity = rng.uniform(0, 1, (len(xyz), 1))
        frames.append(np.ascontiguousarray(np.hstack([xyz, intensity]), dtype=np.float32))
    return frames


@pytest.fixture(scope="session")
def server() -> Iterator[Server]:
    s = Server([]).start()
    yield s
    s.stop()


@pytest.fixture(scope="session")
def keyed_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """Two tenants: `alpha`, and `limited` with one session at most; small messages only."""
    keys = tmp_path_factory.mktemp("keys") / "keys.txt"
    keys.write_text(f"alpha {KEY}\nlimited {LIMITED_KEY} sessions=1\n")
    s = Server(["--api-keys-file", str(keys), "--max-message-bytes", "200000"]).start()
    yield s
    s.stop()


@pytest.fixture(scope="session")
def frames() -> list[np.ndarray]:
    return car_frames(8)


class DroppingProxy:
    """A TCP relay in front of a server whose `drop()` resets every connection through it, as a
    network failure would (the peers see a reset, not a gRPC cancel or end of stream)."""

    def __init__(self, upstream: str) -> None:
        host, port = upstream.rsplit(":", 1)
        self._upstream = (host, int(port))
        self._listener = socket.create_server(("127.0.0.1", 0))
        self.addr = f"127.0.0.1:{self._listener.getsockname()[1]}"
        self._sockets: list[socket.socket] = []
        self._lock = threading.Lock()
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                client, _ = self._listener.accept()
            except OSError:
                return
            server = socket.create_connection(self._upstream)
            with self._lock:
                self._sockets += [client, server]
            for a, b in ((client, server), (server, client)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    @staticmethod
    def _pump(src: socket.socket, dst: socket.socket) -> None:
        try:
            while data := src.recv(65536):
                dst.sendall(data)
        except OSError:
            pass

    def drop(self) -> None:
        with self._lock:
            sockets, self._sockets = self._sockets, []
        for s in sockets:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            s.close()

    def close(self) -> None:
        self._listener.close()
        self.drop()


@pytest.fixture
def proxy(server: Server) -> Iterator[DroppingProxy]:
    p = DroppingProxy(server.grpc)
    yield p
    p.close()


@pytest.fixture(scope="session")
def strict_server() -> Iterator[Server]:
    """One worker, and frames expire 100 ms after they arrive: a frame queued behind a slow one
    (an exhaustive search of 4,096 candidates takes 0.25 s even in a release build) expires."""
    s = Server(["--frame-timeout-ms", "100", "--workers", "1"]).start()
    yield s
    s.stop()


@pytest.fixture(scope="session")
def tls_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Server, bytes]]:
    """A server on TLS with a self-signed certificate for 127.0.0.1, and that certificate."""
    openssl = shutil.which("openssl")
    if openssl is None:
        pytest.skip("openssl is not installed: cannot make a test certificate")
    d = tmp_path_factory.mktemp("tls")
    cert, key = d / "cert.pem", d / "key.pem"
    subprocess.run(
        [
            openssl,
            "req",
            "-x509",
            "-newkey",
            "rsa:2048",
            "-nodes",
            "-days",
            "2",
            "-subj",
            "/CN=127.0.0.1",
            "-addext",
            "subjectAltName=IP:127.0.0.1",
            "-keyout",
            key,
            "-out",
            cert,
        ],
        check=True,
        capture_output=True,
    )
    s = Server(["--tls-cert", str(cert), "--tls-key", str(key)], cafile=cert).start()
    yield s, cert.read_bytes()
    s.stop()
