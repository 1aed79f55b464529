"""A local ``poleimage serve`` in a child process, for the end-to-end evaluation, the benchmarks and the fault
tests: its own data folder and database (SQLite there unless a URL is given), one key of each role, and
``kill()`` / ``start()`` to crash it and bring it back on the same database."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from types import TracebackType

import httpx

from poleimage.errors import PoleImageError

ROLES = ("robot", "operator", "admin")


class LocalServer:
    """``with LocalServer(folder) as srv:`` starts the server; ``srv.url``, ``srv.keys[role]``."""

    def __init__(
        self,
        data_dir: str | Path,
        database_url: str = "",
        workers: int = 1,
        env: dict[str, str] | None = None,
        start_timeout_s: float = 90.0,
    ) -> None:
        self.data_dir = Path(data_dir)
        self.env = {
            **os.environ,
            "POLEIMAGE_DATA_DIR": str(self.data_dir),
            "POLEIMAGE_DATABASE_URL": database_url,
            **(env or {}),
        }
        self.workers = workers
        self.start_timeout_s = start_timeout_s
        self.keys: dict[str, str] = {}
        self.proc: subprocess.Popen[bytes] | None = None
        self.url = ""
        self.port = 0
        self._log = self.data_dir / "server.log"
        self._exe = [sys.executable, "-m", "app.cli"]

    def _cli(self, *args: str) -> str:
        res = subprocess.run(
            [*self._exe, *args],
            env=self.env,
            capture_output=True,
            text=True,
            check=False,
        )
        if res.returncode != 0:
            raise PoleImageError(f"poleimage {' '.join(args[:2])} failed: {res.stderr.strip()[-2000:]}")
        return res.stdout.strip()

    def create_keys(self) -> dict[str, str]:
        """One key of each role, named local-<role>: one ``poleimage keys create`` for all three (each
        process imports the service and migrates the database: seconds)."""
        args = [a for role in ROLES for a in ("--name", f"local-{role}", "--role", role)]
        printed = self._cli("keys", "create", *args).splitlines()  # one key a line, in the order given
        if len(printed) < len(ROLES):
            raise PoleImageError(f"poleimage keys create printed {len(printed)} lines, not {len(ROLES)} keys")
        self.keys.update(zip(ROLES, printed[-len(ROLES) :], strict=True))
        return self.keys

    def start(self) -> None:
        """Start (or restart: on the same port) the server; wait until /readyz answers 200."""
        self.data_dir.mkdir(parents=True, exist_ok=True)
        if not self.port:  # a restart keeps the port: clients carry on with the same URL
            with socket.socket() as sock:
                sock.bind(("127.0.0.1", 0))
                self.port = sock.getsockname()[1]
        port = self.port
        log = self._log.open("ab")
        self.proc = subprocess.Popen(
            [
                *self._exe,
                "serve",
                "--port",
                str(port),
                "--workers",
                str(self.workers),
            ],
            env=self.env,
            stdout=log,
            stderr=log,
            start_new_session=True,  # its own process group: kill() takes the uvicorn workers with it
        )
        log.close()
        self.url = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + self.start_timeout_s
        while True:
            try:
                if httpx.get(f"{self.url}/readyz", timeout=2.0).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.kill()
                raise PoleImageError(f"the local server did not start: {self.log_tail()}")
            time.sleep(0.2)

    def log_tail(self, chars: int = 2000) -> str:
        try:
            return self._log.read_text(errors="replace")[-chars:]
        except OSError:
            return ""

    def kill(self) -> None:
        """SIGKILL the server and its workers: no shutdown code runs, as in a power cut of the process."""
        if self.proc is None:
            return
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait()
        self.proc = None

    def stop(self) -> None:
        if self.proc is None:
            return
        try:
            os.killpg(self.proc.pid, signal.SIGTERM)
            self.proc.wait(timeout=20)
        except ProcessLookupError:
            pass
        except subprocess.TimeoutExpired:
            self.kill()
        self.proc = None

    def __enter__(self) -> LocalServer:
        if not self.keys:
            self.create_keys()
        self.start()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()
