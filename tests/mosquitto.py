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

import asyncio
import getpass
import json
import os
import shutil
import signal
import socket
import ssl
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["OPERATOR_ACL", "Mosquitto", "Subscriber", "find_mosquitto", "free_port", "require_mosquitto"]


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



# The ACL of the stories with rights: the ground station reads and writes its prefix, an operator
# may also command the swarm, a viewer only watches. ``{prefix}`` is the test's topic prefix.
OPERATOR_ACL = """
user gcs
topic readwrite {prefix}#

user operator
topic write {prefix}cmd
topic read {prefix}#

user viewer
topic read {prefix}#
"""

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


@dataclass(frozen=True)
class Received:
    topic: str
    payload: bytes
    retain: bool
    t_s: float

    def json(self) -> Any:
        return json.loads(self.payload)


class Subscriber:
    """A paho-mqtt client on its own thread that records what it receives.

    Connecting and subscribing block until the broker confirmed them, so a test knows the
    subscription is in place before anything it wants to see is published (and the event
    loop, blocked meanwhile, cannot race it).
    """

    def __init__(self, port: int, topics: str | list[str], *, username: str | None = None,
                 password: str | None = None, ca_file: Path | None = None, client_id: str = "") -> None:
        import paho.mqtt.client as mqtt

        self.messages: list[Received] = []
        self._lock = threading.Lock()
        self._subscribed = threading.Event()
        c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=client_id)
        if username is not None:
            c.username_pw_set(username, password)
        if ca_file is not None:
            c.tls_set_context(ssl.create_default_context(cafile=str(ca_file)))
        c.on_message = self._on_message
        c.on_subscribe = lambda *a: self._subscribed.set()
        c.connect("127.0.0.1", port, keepalive=30)
        c.loop_start()
        self.client = c
        for t in [topics] if isinstance(topics, str) else topics:
            self._subscribed.clear()
            c.subscribe(t, qos=1)
            if not self._subscribed.wait(5):
                raise TimeoutError(f"no SUBACK for {t!r}")

    def _on_message(self, client: Any, userdata: Any, msg: Any) -> None:
        with self._lock:
            self.messages.append(Received(msg.topic, bytes(msg.payload), bool(msg.retain), time.monotonic()))

    def on(self, topic: str) -> list[Received]:
        """Messages received on ``topic`` so far (exact topic name)."""
        with self._lock:
            return [m for m in self.messages if m.topic == topic]

    def publish(self, topic: str, payload: bytes | str, qos: int = 1) -> None:
        """Publish and wait for the broker's PUBACK (QoS 1)."""
        info = self.client.publish(topic, payload, qos=qos)
        info.wait_for_publish(5)

    async def wait_for(self, check: Callable[[], Any], timeout_s: float = 5.0, what: str = "") -> Any:
        """Poll ``check()`` until it is truthy; return it, or fail naming ``what``."""
        deadline = time.monotonic() + timeout_s
        while True:
            got = check()
            if got:
                return got
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout_s} s waiting for {what or check}")
            await asyncio.sleep(0.01)

    def close(self) -> None:
        self.client.disconnect()
        self.client.loop_stop()

    def __enter__(self) -> Subscriber:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
