"""Faults by wrapping a link, not by ``if`` inside one: :class:`LossyLink` loses and delays."""

from __future__ import annotations

import asyncio
import contextlib
import random

from .interface import Link, Peer

__all__ = ["LossyLink"]


class LossyLink(Link):
    """Wrap a link to lose and delay traffic, for tests (both directions, seeded).

    Parameters
    ----------
    inner : Link
        The real link.
    loss : float
        Probability [0, 1] that a frame (either direction) is dropped.
    latency_s : float
        Added one-way delay [s].
    seed : int
        Seed of the loss pattern, so a failing test fails the same way again.
    """

    def __init__(self, inner: Link, *, loss: float = 0.0, latency_s: float = 0.0, seed: int = 0) -> None:
        if not 0.0 <= loss <= 1.0:
            raise ValueError(f"LossyLink: loss must be within [0, 1], got {loss}")
        if latency_s < 0:
            raise ValueError(f"LossyLink: latency_s must be >= 0, got {latency_s}")
        super().__init__(inner.name)
        self.inner = inner
        self.datagrams = inner.datagrams
        self.loss = loss
        self.latency_s = latency_s
        self.lost_tx = 0
        self.lost_rx = 0
        self._rng = random.Random(seed)
        self._pump: asyncio.Task[None] | None = None

    async def open(self) -> None:
        if self._pump is not None:
            return
        await self.inner.open()
        self._pump = asyncio.create_task(self._pump_rx(), name=f"lossy-link {self.name}")

    async def _pump_rx(self) -> None:
        loop = asyncio.get_running_loop()
        async for data, peer in self.inner:
            if self._rng.random() < self.loss:
                self.lost_rx += 1
                continue
            if self.latency_s > 0:
                loop.call_later(self.latency_s, self._received, data, peer)
            else:
                self._received(data, peer)

    def send(self, data: bytes, peer: Peer | None = None) -> None:
        if self._rng.random() < self.loss:
            self.lost_tx += 1
            return
        if self.latency_s > 0:
            asyncio.get_running_loop().call_later(self.latency_s, self.inner.send, data, peer)
        else:
            self.inner.send(data, peer)

    @property
    def peers(self) -> list[Peer]:
        return self.inner.peers

    async def close(self) -> None:
        await self.inner.close()
        if self._pump is not None:
            self._pump.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._pump
        await super().close()
