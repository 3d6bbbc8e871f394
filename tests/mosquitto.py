"""A real Mosquitto broker for tests and benchmarks, on a free port of 127.0.0.1.

    with Mosquitto(tmp_path) as broker:                  # writes tmp_path/mosquitto.conf, starts it
        broker.url                                       # 'mqtt://127.0.0.1:PORT'
        broker.kill(); broker.start()                    # a crash and a restart on the same port

Options: ``users={"name": "password"}`` writes a password file with ``mosquitto_passwd -b -c``
and turns anonymous access off; ``acl="..."`` writes an ACL file; ``tls=True`` makes a
self-signed certificate for 127.0.0.1/localhost with the openssl CLI (``broker.ca_file``).
:func:`require_mosquitto` skips the calling test when no broker binary can be found.
"""

from __future__ import annotations

import getpass
import os
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path

__all__ = ["Mosquitto", "find_mosquitto", "free_port", "require_mosquitto"]


def find_mosquitto() -> str | None:
    """Path of the ``mosquitto`` binary (PATH, then /usr/sbin), or None."""
    found = shutil.which("mosquitto")
    if found:
        return found
    for p in ("/usr/sbin/mosquitto", "/usr/local/sbin/mosquitto"):
        if os.access(p, os.X_OK):
            return p
    return None


def require_mosquitto() -> str:
    """The broker binary, or skip the test with the reason (scripts/test installs it)."""
    import pytest

    path = find_mosquitto()
    if path is None:
        pytest.skip("mosquitto not found on PATH or in /usr/sbin (scripts/test installs it with apt-get)")
    return path


def free_port() -> int:
    """A TCP port of 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Mosquitto:
    """One broker process with its config, password, ACL and certificate files in ``directory``."""

    def __init__(self, directory: Path, *, users: dict[str, str] | None = None, acl: str | None = None,
                 tls: bool = False, port: int | None = None, binary: str | None = None) -> None:
        self.binary = binary or find_mosquitto()
        if self.binary is None:
            raise FileNotFoundError("mosquitto not found on PATH or in /usr/sbin")
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.port = port or free_port()
        self.tls = tls
        self.log_file = self.directory / "mosquitto.log"
        self.ca_file: Path | None = None
        self.proc: subprocess.Popen[bytes] | None = None
        lines = [
            f"listener {self.port} 127.0.0.1",
            "persistence false",
            f"log_dest file {self.log_file}",
            "log_type error",
            "log_type warning",
            "log_type notice",
            "max_queued_messages 100000",
        ]
        if os.geteuid() == 0:
            # As root mosquitto drops to user "mosquitto", which cannot read the test's files.
            lines.append(f"user {getpass.getuser()}")
        if users:
            pw = self.directory / "passwd"
            for i, (name, password) in enumerate(users.items()):
                args = ["mosquitto_passwd", "-b", *(["-c"] if i == 0 else []), str(pw), name, password]
                subprocess.run(args, check=True, capture_output=True)
            lines += ["allow_anonymous false", f"password_file {pw}"]
        else:
            lines.append("allow_anonymous true")
        if acl is not None:
            acl_path = self.directory / "acl"
            acl_path.write_text(acl)
            lines.append(f"acl_file {acl_path}")
        if tls:
            key, cert = self.directory / "server.key", self.directory / "server.crt"
            subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2",
                            "-keyout", str(key), "-out", str(cert), "-subj", "/CN=localhost",
                            "-addext", "subjectAltName=IP:127.0.0.1,DNS:localhost"],
                           check=True, capture_output=True)
            self.ca_file = cert  # self-signed: the certificate is its own CA
            lines += [f"certfile {cert}", f"keyfile {key}"]
        self.conf = self.directory / "mosquitto.conf"
        self.conf.write_text("\n".join(lines) + "\n")

    @property
    def url(self) -> str:
        return f"{'mqtts' if self.tls else 'mqtt'}://127.0.0.1:{self.port}"

    def start(self, timeout_s: float = 10.0) -> None:
        """Start the broker and wait until its port accepts connections."""
        if self.proc is not None and self.proc.poll() is None:
            return
        self.proc = subprocess.Popen([self.binary, "-c", str(self.conf)], stdout=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                err = self.proc.stderr.read().decode(errors="replace") if self.proc.stderr else ""
                log = self.log_file.read_text() if self.log_file.exists() else ""
                raise RuntimeError(f"mosquitto exited with {self.proc.returncode}: {err}{log}")
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.2):
                    return
            except OSError:
                time.sleep(0.02)
        self.kill()
        raise TimeoutError(f"mosquitto did not open port {self.port} within {timeout_s} s")

    def kill(self) -> None:
        """Kill the broker at once (SIGKILL: no goodbye to its clients), and reap it."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(timeout=10)
        if self.proc is not None and self.proc.stderr is not None:
            self.proc.stderr.close()
        self.proc = None

    def __enter__(self) -> Mosquitto:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.kill()
