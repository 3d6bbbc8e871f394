"""K link shards on this machine: the fleet's endpoints split into K slices, one process each.

    async with LocalShards(["udp://127.0.0.1:14540-14549"], shards=2) as shards:
        runner = MissionRunner(mission, shards.links, options)   # the shards' links
        await runner.run()

The controller's Zenoh session listens on a free loopback TCP port; each shard
(``gcs-swarm shard``, a child process) connects to it, peer to peer, under a fleet name of its own
(two ground stations on one host never mix). :attr:`LocalShards.procs` are the processes (a test
kills one); they are stopped (SIGTERM, then kill) when the block ends.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import secrets
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from ..errors import LinkError
from ..link.endpoints import parse_endpoints
from .hub import RemoteLink, ShardHub
from .transport import ZenohTransport, free_tcp_port

__all__ = ["LocalShards", "split_endpoints"]


def split_endpoints(endpoints: Sequence[str], shards: int) -> list[list[str]]:
    """The endpoints (ranges expanded) in ``shards`` contiguous slices, sizes differing by at
    most one; :class:`LinkError` when there are fewer endpoints than shards."""
    flat = [str(ep) for ep in parse_endpoints(list(endpoints))]
    if shards < 1:
        raise LinkError(f"--shards must be at least 1, got {shards}")
    if len(flat) < shards:
        raise LinkError(f"--shards {shards}: only {len(flat)} endpoint(s) to share out ({', '.join(flat)}); "
                        "a shard owns whole links (one shared udpin port is one link)")
    q, r = divmod(len(flat), shards)
    out, at = [], 0
    for k in range(shards):
        n = q + (1 if k < r else 0)
        out.append(flat[at:at + n])
        at += n
    return out


def _child_env() -> dict[str, str]:
    """Our environment, with this gcs_swarm first on the path: a shard runs the same code."""
    root = str(Path(__file__).resolve().parents[2])
    path = os.environ.get("PYTHONPATH", "")
    return dict(os.environ, PYTHONPATH=root + (os.pathsep + path if path else ""))


class LocalShards:
    """K ``gcs-swarm shard`` child processes over ``endpoints`` and the hub that reaches them."""

    def __init__(self, endpoints: Sequence[str], *, shards: int, ready_timeout_s: float = 30.0,
                 on_lost: Callable[[int, list[str]], None] | None = None) -> None:
        self.slices = split_endpoints(endpoints, shards)
        self.fleet = f"local-{secrets.token_hex(4)}"
        self.ready_timeout_s = ready_timeout_s
        self.on_lost = on_lost
        self.procs: list[asyncio.subprocess.Process] = []
        self.links: list[RemoteLink] = []
        self.transport: ZenohTransport | None = None
        self.hub: ShardHub | None = None
        self._errs: list[Any] = []

    async def __aenter__(self) -> LocalShards:
        port = free_tcp_port()
        endpoint = f"tcp/127.0.0.1:{port}"
        self.transport = ZenohTransport(listen=[endpoint])
        try:
            self.hub = ShardHub(self.transport, fleet=self.fleet, shards=len(self.slices), on_lost=self.on_lost)
            await self.hub.__aenter__()
            for k, eps in enumerate(self.slices):
                argv = [sys.executable, "-m", "gcs_swarm.cli", "shard", "--id", str(k), "--fleet", self.fleet,
                        "--zenoh", endpoint, "--quiet", *[a for ep in eps for a in ("--connect", ep)]]
                err = tempfile.TemporaryFile()  # noqa: SIM115 (closed in _stop, after the process)
                self._errs.append(err)
                self.procs.append(await asyncio.create_subprocess_exec(
                    *argv, stdin=asyncio.subprocess.DEVNULL, stdout=asyncio.subprocess.DEVNULL, stderr=err,
                    env=_child_env()))
            self.links = await self._wait_ready()
        except BaseException:
            await self._stop()
            raise
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self._stop()

    async def _wait_ready(self) -> list[RemoteLink]:
        """The hub's links once every shard said hello; :class:`LinkError` with its last words
        as soon as a shard process exits instead."""
        assert self.hub is not None
        ready = asyncio.ensure_future(self.hub.wait_shards(self.ready_timeout_s))
        try:
            while True:
                done, _ = await asyncio.wait({ready}, timeout=0.1)
                if done:
                    return ready.result()
                for k, proc in enumerate(self.procs):
                    if proc.returncode is not None:
                        raise LinkError(f"shard {k} ({', '.join(self.slices[k])}) exited with status "
                                        f"{proc.returncode} before it was ready: {self.stderr(k) or '(no output)'}")
        finally:
            ready.cancel()

    def stderr(self, k: int) -> str:
        """The last lines shard ``k`` wrote to stderr."""
        err = self._errs[k]
        err.seek(0)
        lines = err.read().decode(errors="replace").strip().splitlines()
        return " | ".join(lines[-5:])

    async def _stop(self) -> None:
        for proc in self.procs:
            if proc.returncode is None:
                with contextlib.suppress(ProcessLookupError):
                    proc.terminate()
        for proc in self.procs:
            try:
                await asyncio.wait_for(proc.wait(), 5.0)
            except TimeoutError:
                with contextlib.suppress(ProcessLookupError):
                    proc.kill()
                await proc.wait()
        if self.hub is not None:
            await self.hub.__aexit__(None, None, None)
        if self.transport is not None:
            self.transport.close()
            self.transport = None
        for err in self._errs:
            err.close()
