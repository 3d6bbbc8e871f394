"""Shared test helpers: a pymavlink ground-station client over loopback UDP."""

from __future__ import annotations

import asyncio
import os
import socket
import time
from collections.abc import Callable

import pytest
from hypothesis import settings as hypothesis_settings
from pymavlink.dialects.v20 import ardupilotmega as mav

# CI replays the same examples on every run (a red CI must be reproducible); locally hypothesis
# explores new ones and keeps failures in .hypothesis/.
hypothesis_settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    hypothesis_settings.load_profile("ci")


class MavClient:
    """A minimal pymavlink ground station (sysid 255, compid 190) on a loopback UDP socket.

    ``target`` is the (host, port) it sends to; ``bind`` the local address (port 0: free).
    """

    def __init__(self, target: tuple[str, int] | None = None, bind: tuple[str, int] = ("127.0.0.1", 0)) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(bind)
        self.sock.setblocking(False)
        self.addr = self.sock.getsockname()
        self.target = target
        self.mav = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        self._parser = mav.MAVLink(None)
        self._parser.robust_parsing = True
        self.received: list[mav.MAVLink_message] = []
        self.sources: set[tuple[str, int]] = set()

    def send(self, msg: mav.MAVLink_message) -> None:
        self.send_raw(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256

    def send_raw(self, data: bytes) -> None:
        assert self.target is not None
        self.sock.sendto(data, self.target)

    def poll(self) -> list[mav.MAVLink_message]:
        out = []
        while True:
            try:
                data, src = self.sock.recvfrom(65535)
            except BlockingIOError:
                break
            self.sources.add(src)
            for m in self._parser.parse_buffer(data) or []:
                if m.get_type() not in ("BAD_DATA",):
                    out.append(m)
        self.received.extend(out)
        return out

    async def wait_for(self, pred: Callable[[mav.MAVLink_message], bool], timeout_s: float = 5.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for m in self.poll():
                if pred(m):
                    return m
            await asyncio.sleep(0.002)
        raise TimeoutError("no matching message")

    async def command(self, sysid: int, command: int, *params: float, timeout_s: float = 5.0):
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.mav.command_long_encode(sysid, 1, command, 0, *p))
        return await self.wait_for(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command
                                   and m.get_srcSystem() == sysid, timeout_s)

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def mav_client():
    """Factory of :class:`MavClient`; every client is closed after the test."""
    made: list[MavClient] = []

    def make(target: tuple[str, int] | None = None, **kw) -> MavClient:
        c = MavClient(target, **kw)
        made.append(c)
        return c

    yield make
    for c in made:
        c.close()


def pytest_sessionfinish(session):
    """On a pytest-xdist worker: hand this worker's host-speed measurements to the controller,
    which prints them (pytest_terminal_summary)."""
    import hostspeed

    out = getattr(session.config, "workeroutput", None)
    if out is not None:
        out["hostspeed"] = [list(m) for m in hostspeed.measurements]


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error):
    """On the controller of a pytest-xdist run: a worker's host-speed measurements."""
    import hostspeed

    hostspeed.measurements.extend(tuple(m) for m in getattr(node, "workeroutput", {}).get("hostspeed", []))


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    """How fast the host was when the live flights started, and the speed-ups they flew at
    (tests/hostspeed.py): a slow host shows here, not as a mystery in the deadlines."""
    import hostspeed

    got = hostspeed.measurements
    if not got:
        return
    speeds = sorted(s for _, s, _ in got)
    slowed = [(n, s, g) for n, s, g in got if g < n]
    terminalreporter.write_line(
        f"host speed against the reference machine at {len(got)} live flight(s): min {speeds[0]:.2f}, "
        f"median {speeds[len(speeds) // 2]:.2f}; {len(slowed)} flown below their nominal speed-up"
        + (": " + ", ".join(f"{n:g}->{g:g}" for n, _, g in slowed[:12]) if slowed else ""))
