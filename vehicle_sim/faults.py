"""Fault injection as wrappers around a datagram link: loss, latency, silence.

A :class:`Link` moves one datagram towards a destination at a sim time. The real link at the
end of a chain sends on a socket (or hands the datagram to the autopilot); the wrappers in front
of it drop, delay or swallow datagrams, so the code that moves bytes has no fault ``if`` in it
(Skybrush's lossy channel, same idea). A vehicle has one chain per direction, and the fleet's
fault methods set both.
"""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Callable, Hashable

import numpy as np

__all__ = ["DelayLink", "FaultChain", "FunctionLink", "Link", "LossyLink", "SilenceLink"]


class Link:
    """Something that takes a datagram for ``addr`` at sim time ``now_s``."""

    def send(self, data: bytes, addr: Hashable, now_s: float) -> None:
        raise NotImplementedError

    def poll(self, now_s: float) -> None:
        """Release whatever is due at ``now_s`` (delays); the default has nothing to do."""


class FunctionLink(Link):
    """The end of a chain: calls ``fn(data, addr, now_s)``."""

    def __init__(self, fn: Callable[[bytes, Hashable, float], None]) -> None:
        self._fn = fn

    def send(self, data: bytes, addr: Hashable, now_s: float) -> None:
        self._fn(data, addr, now_s)


class _Wrapper(Link):
    def __init__(self, inner: Link) -> None:
        self.inner = inner
        self.dropped = 0

    def send(self, data: bytes, addr: Hashable, now_s: float) -> None:
        self.inner.send(data, addr, now_s)

    def poll(self, now_s: float) -> None:
        self.inner.poll(now_s)


class LossyLink(_Wrapper):
    """Drops each datagram with probability ``p`` (0..1)."""

    def __init__(self, inner: Link, p: float = 0.0, rng: np.random.Generator | None = None) -> None:
        super().__init__(inner)
        self.p = p
        self._rng = rng or np.random.default_rng()

    @property
    def p(self) -> float:
        return self._p

    @p.setter
    def p(self, value: float) -> None:
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"packet loss must be within 0..1, got {value!r}")
        self._p = float(value)

    def send(self, data: bytes, addr: Hashable, now_s: float) -> None:
        if self._p > 0.0 and self._rng.random() < self._p:
            self.dropped += 1
            return
        self.inner.send(data, addr, now_s)


class DelayLink(_Wrapper):
    """Delivers each datagram ``latency_s`` sim seconds late (order kept).

    ``on_pending`` is called when the queue becomes non-empty, so the owner polls only links
    that hold something.
    """

    def __init__(self, inner: Link, latency_s: float = 0.0,
                 on_pending: Callable[[DelayLink], None] | None = None) -> None:
        super().__init__(inner)
        self.latency_s = latency_s
        self._queue: list[tuple[float, int, bytes, Hashable]] = []
        self._count = itertools.count()
        self.on_pending = on_pending

    @property
    def latency_s(self) -> float:
        return self._latency

    @latency_s.setter
    def latency_s(self, value: float) -> None:
        if not value >= 0.0:
            raise ValueError(f"latency must be >= 0 s, got {value!r}")
        self._latency = float(value)

    @property
    def pending(self) -> int:
        """Datagrams waiting."""
        return len(self._queue)

    def send(self, data: bytes, addr: Hashable, now_s: float) -> None:
        if self._latency <= 0.0 and not self._queue:
            self.inner.send(data, addr, now_s)
            return
        was_empty = not self._queue
        heapq.heappush(self._queue, (now_s + self._latency, next(self._count), data, addr))
        if was_empty and self.on_pending is not None:
            self.on_pending(self)

    def poll(self, now_s: float) -> None:
        q = self._queue
        while q and q[0][0] <= now_s:
            t, _, data, addr = heapq.heappop(q)
            self.inner.send(data, addr, t)
        self.inner.poll(now_s)


class SilenceLink(_Wrapper):
    """Swallows every datagram while silent: always (``silent = True``) or in sim-time windows."""

    def __init__(self, inner: Link) -> None:
        super().__init__(inner)
        self.silent = False
        self.windows: list[tuple[float, float]] = []

    def is_silent(self, now_s: float) -> bool:
        """Whether the link is silent at ``now_s``."""
        return self.silent or any(a <= now_s < b for a, b in self.windows)

    def send(self, data: bytes, addr: Hashable, now_s: float) -> None:
        if self.silent or (self.windows and self.is_silent(now_s)):
            self.dropped += 1
            return
        self.inner.send(data, addr, now_s)


class FaultChain:
    """silence -> loss -> delay -> ``end``: one direction of one vehicle's link."""

    def __init__(self, end: Link, *, rng: np.random.Generator | None = None,
                 on_pending: Callable[[DelayLink], None] | None = None) -> None:
        self.delay = DelayLink(end, on_pending=on_pending)
        self.loss = LossyLink(self.delay, rng=rng)
        self.silence = SilenceLink(self.loss)
        self.entry: Link = self.silence

    def send(self, data: bytes, addr: Hashable, now_s: float) -> None:
        self.entry.send(data, addr, now_s)

    @property
    def dropped(self) -> int:
        """Datagrams lost to faults in this direction."""
        return self.silence.dropped + self.loss.dropped
