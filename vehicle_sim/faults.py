"""Fault injection as wrappers around a datagram link: loss, latency (with jitter, reordering), silence.

A :class:`Channel` moves one datagram towards a destination at a sim time. The real link at the
end of a chain sends on a socket (or hands the datagram to the autopilot); the wrappers in front
of it drop, delay or swallow datagrams, so the code that moves bytes has no fault ``if`` in it
(Skybrush's lossy channel, same idea). A vehicle has one chain per direction, and the fleet's
fault methods set both.

A chain with no fault active costs nothing: its :meth:`FaultChain.send` is then the end link's
own ``send`` (for a :class:`FunctionChannel`, the function itself), and only the wrappers whose
fault is active sit in front of it. Setting a fault on a wrapper (``loss.p``,
``delay.latency_s``, ``delay.jitter_s``, ``silence.silent``, ``silence.windows`` / ``add_window``)
rebuilds the chain at once.
"""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Callable, Hashable, Iterable

import numpy as np

__all__ = ["Channel", "DelayChannel", "FaultChain", "FunctionChannel", "LossyChannel", "SilenceChannel"]


class Channel:
    """Something that takes a datagram for ``addr`` at sim time ``now_s``."""

    def send(self, data: bytes, addr: Hashable, now_s: float) -> None:
        raise NotImplementedError

    def poll(self, now_s: float) -> None:
        """Release whatever is due at ``now_s`` (delays); the default has nothing to do."""


class FunctionChannel(Channel):
    """The end of a chain: calls ``fn(data, addr, now_s)``."""

    def __init__(self, fn: Callable[[bytes, Hashable, float], None]) -> None:
        self._fn = fn
        # the function itself, so that a bypassed chain costs one call per datagram
        self.send = fn  # type: ignore[method-assign,assignment]

    def send(self, data: bytes, addr: Hashable, now_s: float) -> None:
        self._fn(data, addr, now_s)


class _Wrapper(Channel):
    def __init__(self, inner: Channel) -> None:
        self.inner = inner
        self.dropped = 0
        self.on_change: Callable[[], None] | None = None  # the chain rebuilds itself

    @property
    def active(self) -> bool:
        """Whether this wrapper can do anything to a datagram now (else it is bypassed)."""
        return True

    def _changed(self) -> None:
        if self.on_change is not None:
            self.on_change()

    def send(self, data: bytes, addr: Hashable, now_s: float) -> None:
        self.inner.send(data, addr, now_s)

    def poll(self, now_s: float) -> None:
        self.inner.poll(now_s)


class LossyChannel(_Wrapper):
    """Drops each datagram with probability ``p`` (0..1)."""

    def __init__(self, inner: Channel, p: float = 0.0, rng: np.random.Generator | None = None) -> None:
        super().__init__(inner)
        self._p = 0.0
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
        self._changed()

    @property
    def active(self) -> bool:
        return self._p > 0.0

    def send(self, data: bytes, addr: Hashable, now_s: float) -> None:
        if self._p > 0.0 and self._rng.random() < self._p:
            self.dropped += 1
            return
        self.inner.send(data, addr, now_s)


class DelayChannel(_Wrapper):
    """Delivers each datagram ``latency_s`` sim seconds late, plus up to ``jitter_s`` more.

    Without jitter the order is kept. With it, each datagram draws its own extra delay,
    uniform in [0, ``jitter_s``) from ``rng`` (seeded: the same seed, the same deliveries), so
    datagrams closer together than the jitter arrive out of order, as over a real network with
    several paths (issue 11's 0-0.3 s random latency).

    ``on_pending`` is called when the queue becomes non-empty, so the owner polls only links
    that hold something.
    """

    def __init__(self, inner: Channel, latency_s: float = 0.0,
                 on_pending: Callable[[DelayChannel], None] | None = None, *, jitter_s: float = 0.0,
                 rng: np.random.Generator | None = None) -> None:
        super().__init__(inner)
        self._latency = 0.0
        self._jitter = 0.0
        self._queue: list[tuple[float, int, bytes, Hashable]] = []
        self._rng = rng or np.random.default_rng()
        self.latency_s = latency_s
        self.jitter_s = jitter_s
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
        self._changed()

    @property
    def jitter_s(self) -> float:
        """Most extra delay [sim s] a datagram may draw (0: none, the order kept)."""
        return self._jitter

    @jitter_s.setter
    def jitter_s(self, value: float) -> None:
        if not (value >= 0.0 and value < float("inf")):
            raise ValueError(f"latency jitter must be a finite number >= 0 s, got {value!r}")
        self._jitter = float(value)
        self._changed()

    @property
    def active(self) -> bool:
        # a queue still draining after the latency went to 0 must still be delivered by poll()
        return self._latency > 0.0 or self._jitter > 0.0 or bool(self._queue)

    @property
    def pending(self) -> int:
        """Datagrams waiting."""
        return len(self._queue)

    def send(self, data: bytes, addr: Hashable, now_s: float) -> None:
        if self._latency <= 0.0 and self._jitter <= 0.0 and not self._queue:
            self.inner.send(data, addr, now_s)
            return
        was_empty = not self._queue
        due = now_s + self._latency
        if self._jitter > 0.0:
            due += self._jitter * self._rng.random()
        heapq.heappush(self._queue, (due, next(self._count), data, addr))
        if was_empty and self.on_pending is not None:
            self.on_pending(self)

    def poll(self, now_s: float) -> None:
        q = self._queue
        while q and q[0][0] <= now_s:
            t, _, data, addr = heapq.heappop(q)
            self.inner.send(data, addr, t)
            if not q and self._latency <= 0.0 and self._jitter <= 0.0:
                self._changed()  # drained: the chain may bypass this link again
        self.inner.poll(now_s)


class SilenceChannel(_Wrapper):
    """Swallows every datagram while silent: always (``silent = True``) or in sim-time windows."""

    def __init__(self, inner: Channel) -> None:
        super().__init__(inner)
        self._silent = False
        self._windows: tuple[tuple[float, float], ...] = ()

    @property
    def silent(self) -> bool:
        """Silent whatever the time."""
        return self._silent

    @silent.setter
    def silent(self, value: bool) -> None:
        self._silent = bool(value)
        self._changed()

    @property
    def windows(self) -> tuple[tuple[float, float], ...]:
        """Sim-time windows [start, end) of silence; set a new sequence, or :meth:`add_window`
        (a tuple, so that no edit can bypass the chain's rebuild)."""
        return self._windows

    @windows.setter
    def windows(self, value: Iterable[tuple[float, float]]) -> None:
        self._windows = tuple((float(a), float(b)) for a, b in value)
        self._changed()

    def add_window(self, start_s: float, end_s: float) -> None:
        """Be silent in sim time [``start_s``, ``end_s``) too."""
        self.windows = (*self._windows, (start_s, end_s))

    @property
    def active(self) -> bool:
        return self._silent or bool(self._windows)

    def is_silent(self, now_s: float) -> bool:
        """Whether the link is silent at ``now_s``."""
        return self._silent or any(a <= now_s < b for a, b in self._windows)

    def send(self, data: bytes, addr: Hashable, now_s: float) -> None:
        if self._silent or (self._windows and self.is_silent(now_s)):
            self.dropped += 1
            return
        self.inner.send(data, addr, now_s)


class FaultChain:
    """silence -> loss -> delay -> ``end``: one direction of one vehicle's link.

    Only the wrappers whose fault is active are linked in; with none, :attr:`entry` is ``end``
    and :meth:`send` is ``end.send`` itself (:attr:`bypassed`).
    """

    def __init__(self, end: Channel, *, rng: np.random.Generator | None = None,
                 on_pending: Callable[[DelayChannel], None] | None = None) -> None:
        self.end = end
        self.delay = DelayChannel(end, on_pending=on_pending, rng=rng)
        self.loss = LossyChannel(self.delay, rng=rng)
        self.silence = SilenceChannel(self.loss)
        self.entry: Channel = end
        self.bypassed = True
        self.send: Callable[[bytes, Hashable, float], None] = end.send
        for w in (self.delay, self.loss, self.silence):
            w.on_change = self._rebuild
        self._rebuild()

    def _rebuild(self) -> None:
        nxt: Channel = self.end
        for w in (self.delay, self.loss, self.silence):  # from the end towards the entry
            w.inner = nxt if w is not self.delay else self.end
            if w.active:
                nxt = w
        self.entry = nxt
        self.bypassed = nxt is self.end
        self.send = nxt.send

    @property
    def dropped(self) -> int:
        """Datagrams lost to faults in this direction."""
        return self.silence.dropped + self.loss.dropped
