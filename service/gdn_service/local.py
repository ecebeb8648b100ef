"""The service as a uvicorn subprocess on a free loopback port: for `gdn pick`, `gdn bench` and
the tests, which all talk to it over real HTTP. Standard library only (no HTTP client needed)."""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path
from types import TracebackType


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _status(url: str, timeout: float) -> int | None:
    """The HTTP status of GET url, or None when nothing answers."""
    try:
        with urllib.request.urlopen(url, timeout=timeout) as response:
            return response.status
    except urllib.error.HTTPError as error:
        return error.code
    except (urllib.error.URLError, OSError):
        return None


class LocalServer:
    """`uvicorn --factory gdn_service.main:app` on 127.0.0.1 with GDN_* settings in `env`.

    `capture` keeps the server's output (shown when it dies before listening); otherwise it
    goes to `log` when given (a file: a long run logs more than a pipe holds), else to this
    process's stdout. `serve_cli` runs `gdn serve` instead, the shipped entry point with its
    graceful-shutdown handling (it logs every request). `grpc`: the gRPC API too, on another
    free port (`grpc_target`, `grpc_url`); without it GDN_GRPC_PORT is 0 (no gRPC server) unless
    `env` says otherwise. Use as a context manager, or call `stop`.
    """

    def __init__(
        self,
        model_dir: Path | str | None = None,
        workers: int = 1,
        env: dict[str, str] | None = None,
        capture: bool = False,
        cwd: Path | str | None = None,
        serve_cli: bool = False,
        log: Path | str | None = None,
        grpc: bool = False,
    ):
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.grpc_port = free_port() if grpc else None
        self.grpc_target = f"127.0.0.1:{self.grpc_port}" if grpc else None
        self.grpc_url = f"grpc://{self.grpc_target}" if grpc else None
        environ = {**os.environ, "GDN_GRPC_PORT": str(self.grpc_port or 0), **(env or {})}
        if model_dir is not None:
            environ["GDN_MODEL_DIR"] = str(Path(model_dir).resolve())
        self.started = time.perf_counter()
        self.ready_s: float | None = None  # start → first 200 of /readyz
        if serve_cli:
            environ.update(GDN_HOST="127.0.0.1", GDN_PORT=str(self.port), GDN_WORKERS=str(workers))
            command = [sys.executable, "-m", "gdn_cli.main", "serve"]
        else:
            command = [sys.executable, "-m", "uvicorn", "--factory", "gdn_service.main:app",
                       "--host", "127.0.0.1", "--port", str(self.port), "--workers", str(workers),
                       "--log-level", "warning"]  # fmt: skip
        self.log = Path(log) if log is not None else None
        # the child keeps its own descriptor of the log
        with open(log, "wb") if log is not None else contextlib.nullcontext() as output:
            self.proc = subprocess.Popen(
                command,
                env=environ,
                cwd=cwd,
                stdout=subprocess.PIPE if capture else output,
                stderr=subprocess.STDOUT if capture or output else None,
            )

    def _check_alive(self) -> None:
        if self.proc.poll() is not None:
            if self.proc.stdout:
                output = self.proc.stdout.read().decode()[-2000:]
            else:
                output = self.log.read_text()[-2000:] if self.log else ""
            raise RuntimeError(f"the service exited with {self.proc.returncode}: {output}")

    def wait_listening(self, timeout: float = 30.0) -> None:
        """Until /healthz answers."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self._check_alive()
            if _status(self.url + "/healthz", 1.0) is not None:
                return
            time.sleep(0.05)
        raise TimeoutError(f"the service did not listen within {timeout} s")

    def wait_ready(self, timeout: float = 60.0, streak: int = 1) -> list[int]:
        """Poll /readyz until `streak` answers in a row are 200; returns every status seen.

        Each poll is a new connection, which the kernel hands to any worker: a streak of many
        means every worker is up.
        """
        seen: list[int] = []
        run = 0
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self._check_alive()
            status = _status(self.url + "/readyz", 5.0)
            if status is not None:
                seen.append(status)
            if status == 200 and self.ready_s is None:
                self.ready_s = time.perf_counter() - self.started
            run = run + 1 if status == 200 else 0
            if run >= streak:
                return seen
            time.sleep(0.02)
        raise TimeoutError(f"the service was not ready within {timeout} s: {seen[-5:]}")

    def stop(self, timeout: float = 15.0) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()

    def __enter__(self) -> LocalServer:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()
